"""Throughput of `riccati.solve` with the stages merged into blocks (`SolverConfig.block`, partial
condensing) against the stage-wise recursion, float64, jit(vmap) over a batch of the bench's random
stage QPs (256 distinct states, tiled). One JSON row per (size, batch, block): the best of 3 timed
calls after the first (which compiles), solves/s, how many SOLVED, and the largest |z - z(block 1)|.

    python docs/experiments/gpu/block_bench.py OUT.json      (PLAN=smoke: Herdt size, batch 256, blocks 1 2)

Stops starting new rows after SECS seconds (default 300); the file is rewritten after every row.
"""
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)
import flexjax as fj  # noqa: E402
from flexjax import stagewise  # noqa: E402
from flexjax.bench import device_info, random_states  # noqa: E402
from flexjax.qp import riccati  # noqa: E402

PLANS = {"gpu": [("paper", (4096, 1024), (1, 10, 5, 15)), ("herdt", (16384,), (1, 4, 8))],
         "smoke": [("herdt", (256,), (1, 2))]}
SIZES = {"paper": fj.MPCConfig.paper, "herdt": fj.MPCConfig.herdt}


def main(out_path):
    budget, t_start = float(os.environ.get("SECS", "300")), time.time()
    out = {"device": device_info(), "rows": []}
    P = fj.Params().astype(jnp.float64)
    for size, batches, blocks in PLANS[os.environ.get("PLAN", "gpu")]:
        config = SIZES[size]()
        states = random_states(np.random.default_rng(0), P, config, 256)
        qps = jax.jit(jax.vmap(stagewise.build, in_axes=(0, None, None)), static_argnums=2)(states, P, config)[0]
        for B in batches:
            big = jax.tree_util.tree_map(lambda a: jnp.tile(a, (B // 256,) + (1,) * (a.ndim - 1)), qps)
            base = None
            for b in blocks:
                if time.time() - t_start > budget:
                    return
                f = jax.jit(jax.vmap(lambda qp: riccati.solve(qp, rec=riccati.Recursion(block=b))))
                t0 = time.perf_counter()
                o = jax.block_until_ready(f(big))
                first = time.perf_counter() - t0
                calls = []
                for _ in range(3):
                    t0 = time.perf_counter()
                    jax.block_until_ready(f(big))
                    calls.append(time.perf_counter() - t0)
                z, status = np.asarray(o[0]), np.asarray(o[3])
                base = z if base is None else base
                row = dict(size=size, batch=B, block=b, first_call_s=first, call_s=min(calls),
                           solves_per_s=B / min(calls), solved=int((status == 0).sum()),
                           max_dz_vs_block1=float(np.max(np.abs(z - base))))
                print(json.dumps(row), flush=True)
                out["rows"].append(row)
                with open(out_path, "w") as fh:
                    json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main(sys.argv[1])
