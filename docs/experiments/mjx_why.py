"""Why the biped recovers less than the LIP from its own state: what the LIP leaves out, measured on the robot.

For each case (method, direction, push) the robot's pushed walk (`sims.walk.simulate`, the MJX sweep's spec) is
measured over the window after the push, up to its fall:

* lip_error_*: the LIP's own error, as a CoP offset [m]. Over one sample of T the exact LIP under a constant CoP p
  takes the capture point from xi_k to p + a (xi_k - p), a = exp(omega T). The robot's measured xi_k, xi_k+1 and
  mean measured CoP p_k give the CoP p'_k = (xi_k+1 - a xi_k) / (1 - a) the LIP would have needed; p'_k - p_k is
  everything the LIP omits (height changes, angular momentum, the swing leg), in the units of the CoP box
  (Table 2: 0.06 m ahead and behind, 0.04 m to the sides).
* cmp_offset_*: the part of it due to the centroidal angular momentum L: |(-dL_y/dt, dL_x/dt)| / (m g) [m].
* cop_tracking_*: the measured CoP against the CoP the planner applied (the controller's error) [m].
* com_height_range_m: the CoM's height range (the LIP's is zero). trunk_tilt_max_deg: the trunk's largest roll or
  pitch.
* landing_error_max_m: the swing leg's error, the largest distance between where a foot landed and the foothold the
  plan of the sample before had for it. min_step_s: the shortest step finished in the window (swing-leg speed).
* torque_saturated: the fraction of samples with some joint servo at 99 % of its torque limit, and which joints.

    python docs/experiments/mjx_why.py --sweep docs/results/mjx_sweep/mjx --out DIR \
        --cases fixed:0:0,fixed:0:0.32,variable:90:0.44,variable:90:0.46    # -> DIR/why.csv, DIR/why.png
"""

from __future__ import annotations

import argparse
import json
import os

import jax
import numpy as np

import csv_rows


def measures(tr, body, i0: int, i_end: int, omega: float, T: float, mass: float, torque_limit, joint_names):
    """The measures above over samples i0 .. i_end (cut at the fall), from a `Trajectory` and `BodyRecord` (numpy)."""
    fall = np.nonzero(tr.fallen)[0]
    last = min(i_end, int(fall[0]) - 1 if fall.size else i_end)
    k = np.arange(i0, last)  # samples k whose next sample k + 1 is measured too
    a = np.exp(omega * T)
    xi = tr.capture_point
    p = body.cop[k]
    p_needed = (xi[k + 1] - a * xi[k]) / (1 - a)
    err = np.linalg.norm(p_needed - p, axis=1)
    L = body.angular_momentum
    dL = (L[k] - L[k - 1]) / T  # the record is at each sample's end: L[k] - L[k - 1] is sample k's change
    cmp = np.linalg.norm(np.stack([-dL[:, 1], dL[:, 0]], axis=1), axis=1) / (mass * 9.81)
    track = np.linalg.norm(p - tr.cop[k], axis=1)
    sat = np.abs(body.actuator_force[k]) >= 0.99 * torque_limit
    # landings in the window: the step count rises from sample j - 1 to j, and the new stance foot is where it landed
    j = np.arange(i0 + 1, last + 1)
    j = j[tr.step_index[j] > tr.step_index[j - 1]]
    landing = np.linalg.norm(tr.stance[j] - tr.footholds[j - 1, 0], axis=1)
    starts = np.concatenate([[i0 - int(tr.k[i0])], j])  # the pushed step's first sample, then every landing
    steps = np.diff(tr.t[starts]) if starts.size > 1 else np.array([np.nan])
    rms = lambda x: float(np.sqrt(np.nanmean(x ** 2)))
    return {"fall_time_s": float(tr.t[fall[0]]) if fall.size else "none", "samples": int(k.size),
            "lip_error_rms_m": rms(err), "lip_error_max_m": float(np.nanmax(err)),
            "cmp_offset_rms_m": rms(cmp), "cmp_offset_max_m": float(np.nanmax(cmp)),
            "cop_tracking_rms_m": rms(track), "cop_tracking_max_m": float(np.nanmax(track)),
            "com_height_range_m": float(np.ptp(body.com_height[k])),
            "trunk_tilt_max_deg": float(np.degrees(np.max(np.abs(body.tilt[k])))),
            "landing_error_max_m": float(np.max(landing)) if landing.size else float("nan"),
            "min_step_s": float(np.min(steps)),
            "torque_saturated": float(np.mean(sat.any(axis=1))),
            "saturated_joints": " ".join(n for n, s in zip(joint_names, sat.any(axis=0)) if s)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sweep", required=True, help="an MJX sweep's folder (its sweep.json's spec)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--cases", required=True, help="method:direction_deg:push_mps,... (push 0: the unpushed walk)")
    a = ap.parse_args()
    with open(os.path.join(a.sweep, "sweep.json")) as f:
        spec_d = json.load(f)["spec"]
    jax.config.update("jax_enable_x64", spec_d.get("dtype", "float64") == "float64")
    import mujoco

    from flexjax import capture, recovery
    from flexjax.sweep_spec import SweepSpec
    from sims.walk import simulate

    spec = SweepSpec(**spec_d)
    plant = spec.plant_model()
    m = plant.models[0]
    mass = float(np.sum(m.body_mass))
    limit = m.actuator_forcerange[:, 1]
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, i) for i in range(m.nu)]
    params, crit = spec.params(), spec.criteria()
    rows = []
    for case in a.cases.split(","):
        method, d, v = case.split(":")
        cfg = spec.config(method)
        K = recovery.n_samples(float(params.t_step), cfg, crit)
        e = np.asarray(capture.push_direction(np.array([float(d)])))[0]
        tr, body = simulate(spec.init(cfg), params, cfg, K, recovery.push_of(float(v) * e, cfg, crit), plant)
        tr, body = jax.tree_util.tree_map(np.asarray, (tr, body))
        i0 = int(recovery.push_index(tr, crit.push_step, recovery.push_sample(cfg, crit)))
        i_end, _ = recovery.window_end(i0, K, params, cfg, crit, np)
        row = {"method": method, "direction_deg": float(d), "push_mps": float(v),
               **measures(tr, body, i0, int(i_end), float(params.omega), cfg.T, mass, limit, names)}
        rows.append(row)
        print(row, flush=True)
    csv_rows.write(os.path.join(a.out, "why.csv"), rows)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    parts = (("lip_error_rms_m", "LIP error (CoP offset)"), ("cmp_offset_rms_m", "angular momentum (CMP offset)"),
             ("cop_tracking_rms_m", "CoP tracking"), ("com_height_range_m", "CoM height range"))
    fig, ax = plt.subplots(figsize=(8, 3.5))
    x = np.arange(len(rows))
    for j, (key, label) in enumerate(parts):
        ax.bar(x + (j - 1.5) * 0.2, [r[key] for r in rows], 0.2, label=label)
    ax.set_xticks(x, [f"{r['method']} {r['direction_deg']:g} deg\n{r['push_mps']:g} m/s"
                      + ("" if r["fall_time_s"] == "none" else " (falls)") for r in rows], fontsize=7)
    ax.set_ylabel("over the window [m]\n(RMS; the height: its range)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(a.out, "why.png"), dpi=110)


if __name__ == "__main__":
    main()
