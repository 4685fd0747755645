"""`flexjax sim render`: one pushed walk of the MJX biped, pictured (`sims.render`)."""

from __future__ import annotations

import argparse
import json
import os
import sys


def parser() -> argparse.ArgumentParser:
    from flexjax.scenarios import SIZES

    ap = argparse.ArgumentParser(prog="flexjax sim", description="The MJX biped walking on flexjax plans.")
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("render", help="one pushed walk: stick-figure GIF, robot against the LIP, MuJoCo frames "
                                      "where OpenGL exists")
    r.add_argument("--out", default="runs/sim")
    r.add_argument("--size", default="fine", choices=sorted(SIZES))
    r.add_argument("--method", default="variable", choices=["variable", "fixed"])
    r.add_argument("--v-ref", type=float, default=0.4, help="forward velocity reference m/s")
    r.add_argument("--direction", type=float, default=90.0, help="push direction, deg (90 = +x, 0 = -y)")
    r.add_argument("--push", type=float, default=0.2, help="push size m/s (0: no push)")
    r.add_argument("--push-step", type=int, default=4, help="0-based step at whose start the push is applied")
    r.add_argument("--duration", type=float, default=6.0, help="s")
    r.add_argument("--scenario", default=None, choices=["walk_push_variable", "walk_push_fixed"],
                   help="the walking push of `flexjax walk --scenario` instead (its params, state, push, timing and "
                        "duration; --size still applies, the other walk options do not)")
    return ap


def main(argv=None) -> int:
    a = parser().parse_args(argv)
    import numpy as np

    from flexjax.exceptions import FlexjaxError

    if a.duration <= 0 or not np.isfinite(a.duration) or a.push < 0 or not np.isfinite(a.push) or a.push_step < 0:
        print("flexjax: error: --duration must be positive, --push and --push-step non-negative", file=sys.stderr)
        return 2
    try:
        return _render(a)
    except FlexjaxError as e:
        print(f"flexjax: error: {e}", file=sys.stderr)
        return 2


def _render(a) -> int:
    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    import flexjax as fj
    from flexjax import scenarios
    from flexjax.scenarios import SIZES
    from sims import render
    from sims.plant import BipedPlant
    from sims.walk import simulate

    if a.scenario:
        sc = scenarios.make(a.scenario, size=a.size)
        config, params, init, push, K = sc.config, sc.params, sc.init, sc.push, sc.n_samples
    else:
        config = SIZES[a.size](timing=a.method)
        params = fj.Params.with_weights("tracking", v_ref=np.array([a.v_ref, 0.0]))
        init = fj.initial_state(params, config)
        th = np.deg2rad(a.direction)
        push = fj.Push(dv=np.array([a.push * np.sin(th), -a.push * np.cos(th)]), step=np.asarray(a.push_step),
                       k=np.asarray(0))
        K = int(round(a.duration / config.T))
    plant = BipedPlant()
    tr, body = jax.tree_util.tree_map(np.asarray, simulate(init, params, config, K, push, plant))
    lip = jax.tree_util.tree_map(np.asarray, fj.simulate(init, params, config, K, push))
    os.makedirs(a.out, exist_ok=True)
    pushed = np.flatnonzero((tr.step_index == int(np.asarray(push.step))) & (tr.k == np.asarray(push.k)))
    push_time = float(tr.t[pushed[0]]) if len(pushed) else None
    fall = lambda x: float(x.t[np.argmax(x.fallen)]) if x.fallen.any() else -1.0
    files = {"animation": render.stick_figure(os.path.join(a.out, "walk.gif"), body.bodies, tr.t, plant.spec,
                                              plant.models[0]),
             "against_lip": render.against_lip(os.path.join(a.out, "robot_vs_lip.png"), tr, body, lip, push_time)}
    frames = render.mujoco_frames(a.out, plant.models[0], body.qpos)
    if frames:
        files["frames"] = frames
    np.savez(os.path.join(a.out, "trajectory.npz"), t_s=tr.t, com_m=tr.com, com_vel_mps=tr.com_vel,
             cop_planned_m=tr.cop, cop_measured_m=body.cop, stance_foot_m=tr.stance, trunk_m=body.trunk,
             trunk_tilt_rad=body.tilt, joints_rad=body.joints, fallen=tr.fallen, lip_com_m=lip.com, lip_cop_m=lip.cop,
             lip_stance_foot_m=lip.stance, lip_fallen=lip.fallen)
    summary = {"options": vars(a), "push_time_s": push_time, "robot_fall_time_s": fall(tr),
               "lip_fall_time_s": fall(lip), "files": files,
               "mujoco_frames": bool(frames) or "no OpenGL backend (set MUJOCO_GL=egl or osmesa)"}
    with open(os.path.join(a.out, "render.json"), "w") as f:
        json.dump(summary, f, indent=1)
    print(json.dumps({k: summary[k] for k in ("push_time_s", "robot_fall_time_s", "lip_fall_time_s")}))
    return 0
