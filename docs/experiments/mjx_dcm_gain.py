"""The walking controller's DCM feedback gain k_dcm (`sims.plant.BipedPlant.k_dcm`) against the robot's maximum
recoverable push and the LIP's from the robot's own states (`flexjax.search.on_plant`), fixed timing, with the MJX
sweep's other options (its sweep.json's spec), in the directions given.

    python docs/experiments/mjx_dcm_gain.py --sweep docs/results/mjx_sweep/mjx --gains 0.5,1,2,3 \
        --directions 0,90,180 --out DIR    # -> DIR/table.csv, DIR/table.png
"""

from __future__ import annotations

import argparse
import json
import os

import jax

import csv_rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sweep", required=True)
    ap.add_argument("--gains", required=True)
    ap.add_argument("--directions", required=True)
    ap.add_argument("--method", default="fixed")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    with open(os.path.join(a.sweep, "sweep.json")) as f:
        spec_d = json.load(f)["spec"]
    jax.config.update("jax_enable_x64", spec_d.get("dtype", "float64") == "float64")
    from flexjax import search
    from flexjax.plants import LIPPlant
    from flexjax.sweep_spec import SweepSpec
    from sims.plant import BipedPlant

    spec = SweepSpec(**{**spec_d, "directions_deg": [float(d) for d in a.directions.split(",")],
                        "methods": [a.method]})
    cfg = spec.config(a.method)
    rows = []
    for k in (float(g) for g in a.gains.split(",")):
        robot = search.batch_setup(spec.row_directions(), spec.params(), cfg, spec.init(cfg), spec.criteria(),
                                   keep_reference_runs=True, plant=BipedPlant(k_dcm=k))
        r = search.search_batch(robot, spec.resolution_mps, spec.v_max_mps, spec.refine_width, spec.slots, None)
        lip = search.search_batch(search.on_plant(robot, LIPPlant()), spec.resolution_mps, spec.v_max_mps,
                                  spec.refine_width, spec.slots, None)
        for i, d in enumerate(robot.dirs):
            rows.append({"k_dcm": k, "method": a.method, "direction_deg": float(d),
                         "robot_max_push_mps": float(r.max_push_mps[i]),
                         "lip_from_robot_state_mps": float(lip.max_push_mps[i]),
                         "ratio": float(r.max_push_mps[i] / lip.max_push_mps[i]) if lip.max_push_mps[i] > 0 else float("nan"),
                         "timing_limit_mps": round(float(r.timing_limit_mps[i]), 4),
                         "robot_reference_ok": bool(r.reference_ok[i])})
            print(rows[-1], flush=True)
        csv_rows.write(os.path.join(a.out, "table.csv"), rows)  # after every gain: a stopped scan keeps what it finished
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for d in sorted({row["direction_deg"] for row in rows}):
        sel = [row for row in rows if row["direction_deg"] == d]
        ax.plot([row["k_dcm"] for row in sel], [row["ratio"] for row in sel], "o-", label=f"{d:g} deg")
    ax.axhline(0.8, color="k", ls=":", lw=0.8)
    ax.set_xlabel("k_dcm"); ax.set_ylabel("robot / LIP from the robot's state")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(a.out, "table.png"), dpi=110)


if __name__ == "__main__":
    main()
