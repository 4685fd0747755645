"""Nominal walking of each step-timing mode (`tuning.report.nominal_walking`: velocity tracking error over the
second half of an 8 s walk from standing, and the mean step duration, at v_ref = 0.2, 0.4, 0.6 m/s), with the
"search" weights (a6 = 30; a6 changes only the searched timing's plans). Writes a CSV.

    python docs/experiments/nominal_walking.py --out walking.csv [--sizes herdt fine]
"""

from __future__ import annotations

import argparse
import csv

import jax

jax.config.update("jax_enable_x64", True)

import flexjax as fj  # noqa: E402
from flexjax import scenarios  # noqa: E402
from tuning.report import nominal_walking  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--sizes", nargs="+", default=["herdt", "fine"])
    a = ap.parse_args()
    params = fj.Params.with_weights("search")
    rows = []
    for size in a.sizes:
        for mode in ("variable", "fixed", "search", "exact"):
            config = scenarios.SIZES[size](timing=mode, ds_form="hull")
            for r in nominal_walking(config, params):
                rows.append({"size": size, "mode": mode, **r})
                print(rows[-1], flush=True)
    with open(a.out, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()} for r in rows)


if __name__ == "__main__":
    main()
