"""The biped's sweep beside the LIP's: per method and direction the maximum recoverable push of each, their
ratio and the capture limit, from two `flexjax sweep` outputs with the same options but `--plant`.

The two plants walk differently before the push, so each sweep's row starts from its own state, with its own
capture limit. The third column removes that difference: the LIP's maximum push from the robot's own state at the
push (`flexjax.search.on_plant`: the robot's planner state, feet and measured CoM state at the push sample, the
unpushed LIP continued from there as the reference), searched here with the MJX sweep's options. Its capture limit
is the robot's.

    python docs/experiments/mjx_vs_lip.py --mjx DIR --lip DIR --out DIR    # writes table.csv and polar.png
"""

from __future__ import annotations

import argparse
import csv
import json
import os

import numpy as np

import csv_rows


def rows_of(path):
    with open(os.path.join(path, "sweep.csv")) as f:
        return {(r["method"], float(r["direction_deg"])): r for r in csv.DictReader(f)}


def lip_from_robot_states(mjx_dir):
    """{(method, direction): LIP max push from the robot's state at the push [m/s]} and the same rows' (capture
    limit, own timing's limit) [m/s], for the MJX sweep in mjx_dir (its sweep.json's spec)."""
    import jax

    with open(os.path.join(mjx_dir, "sweep.json")) as f:
        spec_d = json.load(f)["spec"]
    jax.config.update("jax_enable_x64", spec_d.get("dtype", "float64") == "float64")
    from flexjax import search
    from flexjax.plants import LIPPlant
    from flexjax.sweep_spec import SweepSpec

    spec = SweepSpec(**spec_d)
    out, limit = {}, {}
    for m in spec.methods:
        cfg = spec.config(m)
        robot = search.batch_setup(spec.row_directions(), spec.params(), cfg, spec.init(cfg), spec.criteria(),
                                   keep_reference_runs=True, plant=spec.plant_model())
        lip = search.on_plant(robot, LIPPlant())
        r = search.search_batch(lip, spec.resolution_mps, spec.v_max_mps, spec.refine_width, spec.slots, None)
        for i, d in enumerate(robot.dirs):
            out[(m, float(d))] = float(r.max_push_mps[i])
            limit[(m, float(d))] = float(r.capture_limit_mps[i]), float(r.timing_limit_mps[i])
    return out, limit


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--mjx", required=True)
    ap.add_argument("--lip", required=True)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    mjx, lip = rows_of(a.mjx), rows_of(a.lip)
    if set(mjx) != set(lip):
        raise SystemExit("the two sweeps have different methods or directions")
    os.makedirs(a.out, exist_ok=True)
    same, same_limit = lip_from_robot_states(a.mjx)
    table = []
    for key in sorted(mjx):
        r, l = mjx[key], lip[key]
        vr, vl = float(r["max_push_mps"]), float(l["max_push_mps"])
        table.append({"method": key[0], "direction_deg": key[1], "robot_max_push_mps": vr, "lip_max_push_mps": vl,
                      "ratio": vr / vl if vl > 0 else float("nan"), "lip_from_robot_state_mps": same[key],
                      "ratio_same_state": vr / same[key] if same[key] > 0 else float("nan"),
                      "capture_limit_mps": float(r["capture_limit_mps"]), "timing_limit_mps": float(r["timing_limit_mps"]),
                      # the LIP's rows start from the robot's states: the same limits (to the stored digits)
                      "limits_agree": (abs(same_limit[key][0] - float(r["capture_limit_mps"])) < 1e-5
                                       and abs(same_limit[key][1] - float(r["timing_limit_mps"])) < 1e-5),
                      "robot_reference_ok": r["reference_ok"], "robot_saturated": r["saturated"]})
    csv_rows.write(os.path.join(a.out, "table.csv"), table)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(subplot_kw={"projection": "polar"}, figsize=(6, 4.5))
    for method, colour in (("variable", "tab:blue"), ("fixed", "tab:green")):
        rows = [t for t in table if t["method"] == method]
        if not rows:
            continue
        th = np.deg2rad([t["direction_deg"] for t in rows])
        ax.plot(th, [t["lip_max_push_mps"] for t in rows], "--o", color=colour, ms=3, label=f"LIP, {method}")
        ax.plot(th, [t["robot_max_push_mps"] for t in rows], "-o", color=colour, ms=4, label=f"robot, {method}")
        ax.plot(th, [t["lip_from_robot_state_mps"] for t in rows], ":s", color=colour, ms=3,
                label=f"LIP from the robot's state, {method}")
    th = np.deg2rad([t["direction_deg"] for t in table if t["method"] == table[0]["method"]])
    ax.plot(th, [t["capture_limit_mps"] for t in table if t["method"] == table[0]["method"]], ":", color="k",
            label="capture limit")
    ax.set_thetamin(0)
    ax.set_thetamax(180)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    ax.set_title("maximum recoverable push [m/s]: MJX biped and LIP", fontsize=9)
    fig.savefig(os.path.join(a.out, "polar.png"), dpi=130, bbox_inches="tight")
    for t in table:
        print(t)


if __name__ == "__main__":
    main()
