"""Each method's own step-timing limit for a sweep table, recomputed from the sweep's spec.

    python docs/experiments/timing_limits.py DIR      (a sweep's folder: sweep.csv and sweep.json)

Re-simulates the unpushed reference run of the sweep's spec (from its sweep.json; every direction shares
that run), takes the capture point and feet
at the push, and prints per method how its maxima compare with `flexjax.search.capture_limits` for
variable timing (the table's `capture_limit_mps`, checked) and for fixed timing (every step t_step):
the numbers of the sweep's `timing_limit_mps` column, for a table that lacks it or to check one that
has it. Writes DIR/timing_limits.csv.
"""

import argparse
import csv
import dataclasses
import json
import os

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from flexjax.search import batch_setup, capture_limits  # noqa: E402
from flexjax.sweep_spec import SweepSpec  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dir")
    a = ap.parse_args()
    rows = list(csv.DictReader(open(os.path.join(a.dir, "sweep.csv"))))
    with open(os.path.join(a.dir, "sweep.json")) as f:
        fields = json.load(f)["spec"]
    spec = SweepSpec(**{k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()})
    spec = dataclasses.replace(spec, directions_deg=(90.0,))
    out = []
    for method in sorted({r["method"] for r in rows}):
        mine = [r for r in rows if r["method"] == method]
        dirs = np.array([float(r["direction_deg"]) for r in mine])
        config, params, crit = spec.config(method), spec.params(), spec.criteria()
        bt = batch_setup([90.0], params, config, spec.init(config), crit)
        at = bt.at_push.repeat_first(len(dirs))
        pr = jax.tree_util.tree_map(lambda x: np.repeat(np.asarray(x)[:1], len(dirs), 0), bt.params)
        lim = {t: capture_limits(dirs, at, pr, config.T, t) for t in ("variable", "fixed")}
        table_lim = np.array([float(r["capture_limit_mps"]) for r in mine])
        mx = np.array([float(r["max_push_mps"]) for r in mine])
        print(f"{method}: capture limit as in the table to {np.max(np.abs(lim['variable'] - table_lim)):.1e} m/s")
        frac = mx / lim["fixed"]
        above = dirs[mx > lim["fixed"] + 1e-9]
        print(f"  max push / fixed timing's limit: max {frac.max():.4f} (at {dirs[frac.argmax()]:g} deg); "
              f"{above.size} directions above it" + (f", {above.min():g}-{above.max():g} deg" if above.size else ""))
        for i, d in enumerate(dirs):
            out.append({"method": method, "direction_deg": d, "max_push_mps": mx[i],
                        "capture_limit_mps": lim["variable"][i], "fixed_timing_limit_mps": lim["fixed"][i],
                        "fraction_of_fixed_timing_limit": frac[i]})
    path = os.path.join(a.dir, "timing_limits.csv")
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(out[0]))
        w.writeheader()
        w.writerows(out)
    print("wrote", path)


if __name__ == "__main__":
    main()
