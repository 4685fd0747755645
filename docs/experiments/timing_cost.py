"""What each step-timing mode costs per solve, measured in one run: the latency of one compiled `flexjax.plan`
(median over random states) and the throughput of `jit(vmap(plan))` over a batch of random states, per size
and mode (variable: the paper's rule, one QP; fixed: one QP; search: one QP per candidate duration,
`flexjax.step_search`; search_swing: twice as many, either foot stepping; exact: a timing QP of 6 variables
and one MPC QP, `flexjax.dcm_timing`). Writes JSON.

    python docs/experiments/timing_cost.py --out cost.json [--sizes herdt fine] [--batch 256] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import flexjax as fj  # noqa: E402
from flexjax import mpc, scenarios  # noqa: E402
from flexjax.machine import device_info  # noqa: E402
from flexjax.samples import random_states  # noqa: E402
from flexjax.sweep_spec import METHODS  # noqa: E402


def _time(f, *args, repeats):
    jax.block_until_ready(f(*args))  # compile
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(f(*args))
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--sizes", nargs="+", default=["herdt", "fine"])
    ap.add_argument("--modes", nargs="+", default=list(METHODS), help="the sweep's methods (flexjax.sweep_spec.METHODS)")
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--backend", default="auto", help="ipm, riccati, or auto (SolverConfig's choice for the horizon)")
    a = ap.parse_args()
    params = fj.Params.with_weights("search", v_ref=np.array([0.4, 0.0]))
    rows = []
    for size in a.sizes:
        solver = fj.SolverConfig(backend=a.backend)
        for mode in a.modes:
            config = scenarios.SIZES[size](**METHODS[mode], ds_form="hull", solver=solver)
            states = random_states(np.random.default_rng(0), params, config, a.batch)
            one = jax.jit(lambda s: mpc.plan_unchecked(s, params, config))
            single = [jax.tree_util.tree_map(lambda x: x[i], states) for i in range(min(8, a.batch))]
            jax.block_until_ready(one(single[0]))
            lat = float(np.median([_time(one, s, repeats=a.repeats) for s in single]))
            many = jax.jit(jax.vmap(lambda s: mpc.plan_unchecked(s, params, config)))
            t = _time(many, states, repeats=a.repeats)
            solved = float(np.mean(np.asarray(many(states).status) == 0))
            rows.append({"size": size, "mode": mode, "backend": config.solver.backend, "block": config.solver.block, "latency_ms": 1e3 * lat,
                         "batch": a.batch, "batch_s": t, "plans_per_s": a.batch / t, "solved_fraction": solved})
            print(rows[-1], flush=True)
            with open(a.out, "w") as f:
                json.dump({"device": device_info(), "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
