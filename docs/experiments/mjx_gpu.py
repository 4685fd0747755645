"""The MJX biped on one GPU: throughput with the planner in the loop against MJX alone, the paper's walking
push on the robot and on the LIP, and a grid of pushes per direction on both (fine size, v_ref = 0.4 m/s).

    python docs/experiments/mjx_gpu.py --out DIR [--batch 4096] [--parts throughput,scenario,grid]

Writes DIR/mjx_gpu.json and DIR/grid.csv. A push is recovered in the grid when the run has not fallen
(capture point outside the viable region, trunk down or tilted, non-finite state) by its end.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

import flexjax as fj  # noqa: E402
from flexjax import scenarios  # noqa: E402
from flexjax.closed_loop import Push  # noqa: E402
from sims.plant import BipedPlant  # noqa: E402
from sims.walk import simulate_batch  # noqa: E402


def batch_of(tree, n):
    return jax.tree_util.tree_map(lambda a: jnp.broadcast_to(jnp.asarray(a), (n,) + jnp.shape(a)), tree)


def timed(f, *a):
    t0 = time.perf_counter()
    out = jax.block_until_ready(f(*a))
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = jax.block_until_ready(f(*a))
    return out, first, time.perf_counter() - t0


def throughput(B, K, plant):
    from mujoco import mjx

    params = fj.Params.with_weights("tracking", v_ref=np.array([0.4, 0.0]))
    config = fj.MPCConfig.fine()
    rng = np.random.default_rng(0)
    init = batch_of(fj.initial_state(params, config), B)
    init = init.replace(com_vel=jnp.asarray(rng.uniform(-0.05, 0.05, (B, 2))))
    push = batch_of(Push.none(), B)
    pb = batch_of(params, B)
    n_sub = int(round(config.T / plant.spec.timestep))
    run = lambda i, p, u: simulate_batch(i, p, config, K, u, plant)
    (tr, _), first, wall = timed(run, init, pb, push)
    m, mx = plant.models
    d0 = jax.vmap(lambda c: plant.init_data(c, jnp.zeros(2), jnp.array([0.0, 0.1]), jnp.array([0.0, -0.1]), 1.0))(
        jnp.zeros((B, 2)))
    ctrl = d0.qpos[:, 7:]

    @jax.jit
    def physics(d):
        def body(d, _):
            return jax.vmap(lambda di: mjx.step(mx, di))(d), None
        return jax.lax.scan(body, d.replace(ctrl=ctrl), None, length=K * n_sub)[0]

    _, first_mjx, wall_mjx = timed(physics, d0)
    steps = B * K * n_sub
    return {"batch": B, "samples": K, "physics_steps_per_sample": n_sub,
            "with_planner": {"wall_s": wall, "compile_and_run_s": first, "physics_steps_per_s": steps / wall,
                             "plans_per_s": B * K / wall, "fallen": int(np.asarray(tr.fallen[:, -1]).sum())},
            "mjx_alone": {"wall_s": wall_mjx, "compile_and_run_s": first_mjx, "physics_steps_per_s": steps / wall_mjx},
            "planner_share": 1 - wall_mjx / wall}


def scenario(plant):
    out = {}
    for name in ("walk_push_variable", "walk_push_fixed"):
        sc = scenarios.make(name, size="fine")
        K = sc.n_samples
        lip = fj.simulate(sc.init, sc.params, sc.config, K, sc.push)
        robot, _ = simulate_batch(batch_of(sc.init, 1), batch_of(sc.params, 1), sc.config, K,
                                  batch_of(sc.push, 1), plant)
        fall = lambda f, t: float(np.asarray(t)[np.argmax(f)]) if np.any(f) else -1.0
        out[name] = {"lip_fall_s": fall(np.asarray(lip.fallen), lip.t),
                     "robot_fall_s": fall(np.asarray(robot.fallen[0]), robot.t[0])}
    return out


def grid(plant, dirs, mags, seconds=6.0):
    rows = []
    for timing in ("variable", "fixed"):
        config = fj.MPCConfig.fine(timing=timing)
        params = fj.Params.with_weights("tracking", v_ref=np.array([0.4, 0.0]))
        K = int(round(seconds / config.T))
        th, v = np.meshgrid(np.deg2rad(dirs), mags, indexing="ij")
        dv = np.stack([v * np.sin(th), -v * np.cos(th)], -1).reshape(-1, 2)
        B = len(dv)
        push = Push(dv=jnp.asarray(dv), step=jnp.full((B,), 4), k=jnp.zeros((B,), jnp.int32))
        init, pb = batch_of(fj.initial_state(params, config), B), batch_of(params, B)
        t0 = time.perf_counter()
        robot, _ = jax.block_until_ready(simulate_batch(init, pb, config, K, push, plant))
        t_robot = time.perf_counter() - t0
        lip = jax.jit(jax.vmap(lambda i, p, u: fj.closed_loop.simulate_unchecked(i, p, config, K, u)))(init, pb, push)
        ok_robot = ~np.asarray(robot.fallen[:, -1]).reshape(len(dirs), len(mags))
        ok_lip = ~np.asarray(lip.fallen[:, -1]).reshape(len(dirs), len(mags))
        for i, d in enumerate(dirs):
            best = lambda ok: float(mags[ok[i]].max()) if ok[i].any() else 0.0
            rows.append({"method": timing, "direction_deg": float(d), "robot_max_mps": best(ok_robot),
                         "lip_max_mps": best(ok_lip), "robot_wall_s": t_robot})
    return rows


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--samples", type=int, default=40)
    ap.add_argument("--parts", default="throughput,scenario,grid")
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    plant = BipedPlant()
    res = {"device": str(jax.devices()[0]), "jax": jax.__version__}
    path = os.path.join(a.out, "mjx_gpu.json")
    for part in a.parts.split(","):
        t0 = time.perf_counter()
        if part == "throughput":
            res[part] = throughput(a.batch, a.samples, plant)
        elif part == "scenario":
            res[part] = scenario(plant)
        elif part == "grid":
            rows = grid(plant, np.arange(0, 181, 30.0), np.round(np.arange(0.05, 0.61, 0.05), 2))
            res[part] = rows
            with open(os.path.join(a.out, "grid.csv"), "w") as f:
                f.write("method,direction_deg,robot_max_mps,lip_max_mps\n")
                for r in rows:
                    f.write(f"{r['method']},{r['direction_deg']:g},{r['robot_max_mps']:g},{r['lip_max_mps']:g}\n")
        res[part + "_s"] = time.perf_counter() - t0
        print(part, json.dumps(res[part])[:2000], flush=True)
        with open(path, "w") as f:  # after every part: nothing finished is lost
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
