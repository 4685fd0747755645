"""What jit(vmap(plan)) costs beside the QP alone, on the same batch of distinct random states, per size
(the backend `plan` picks): building the QP, solving it, and the whole plan, timed apart (median of repeats).

    python docs/experiments/gpu/plan_cost.py --out plan_cost.json [--sizes herdt fine paper] [--batches 4096]

`flexjax bench qp` reports the same comparison (its `plan` entries) with accuracy and reference solvers.
"""
import argparse, json
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp, numpy as np
from benchmarks.measure import first_call, timed
from flexjax import mpc, stagewise, scenarios
from flexjax.config import Params, SolverConfig
from flexjax.machine import device_info
from flexjax.qp import solve_qp
from flexjax.qp.stage_qp import Recursion
from flexjax.qp.stage_solve import solve_stage_qp
from flexjax.samples import random_states

def timeit(f, x, repeats):
    """(median time of f(x) [s] over `repeats` calls after the first, the first call's time, its output)."""
    first, out = first_call(f, x)
    return timed(f, x, repeats=repeats, budget_s=float("inf"))[0], first, out

ap = argparse.ArgumentParser(); ap.add_argument("--out"); ap.add_argument("--sizes", nargs="+", default=["herdt", "fine", "paper"])
ap.add_argument("--batches", nargs="+", type=int, default=[4096]); ap.add_argument("--repeats", type=int, default=5)
ap.add_argument("--save-z", help="also write every plan's z and status to this .npz (to compare two versions)")
a = ap.parse_args()
params = Params().astype(jnp.float64)
rows, saved = [], {}
for size in a.sizes:
    config = scenarios.SIZES[size](solver=SolverConfig())
    cfg = config.solver
    for B in a.batches:
        states = jax.tree_util.tree_map(jnp.asarray, random_states(np.random.default_rng(0), params, config, B))
        with jax.default_matmul_precision("highest"):
            if cfg.backend == "riccati":
                build = jax.jit(jax.vmap(lambda s: stagewise.build(s, params, config)[0]))
                qp = build(states)
                solve = jax.jit(jax.vmap(lambda q: solve_stage_qp(q, iterations=cfg.iterations, tol=cfg.tol, rec=Recursion.of(cfg))[0]))
            else:
                build = jax.jit(jax.vmap(lambda s: mpc.build_qp(s, params, config)[:4]))
                qp = build(states)
                solve = jax.jit(jax.vmap(lambda q: solve_qp(*q, cfg, layout=mpc.qp_layout(config)).z))
        plan = jax.jit(jax.vmap(lambda s: (lambda pl: (pl.z, pl.status))(mpc.plan_unchecked(s, params, config))))
        tb = timeit(build, states, a.repeats)[0]
        tq = timeit(solve, qp, a.repeats)[0]
        tp, fp, (z, status) = timeit(plan, states, a.repeats)
        if a.save_z:
            saved[f"{size}_{B}_z"], saved[f"{size}_{B}_status"] = np.asarray(z), np.asarray(status)
            np.savez(a.save_z, **saved)
        row = dict(size=size, backend=cfg.backend, block=cfg.block, batch=B, build_s=tb, qp_s=tq, plan_s=tp,
                   qp_per_s=B / tq, plans_per_s=B / tp, plan_over_qp=tp / tq, compile_plan_s=fp - tp)
        rows.append(row); print(row, flush=True)
        if a.out:
            json.dump({"device": device_info(), "rows": rows}, open(a.out, "w"), indent=1)
