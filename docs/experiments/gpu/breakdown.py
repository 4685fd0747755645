"""Where a batched dense IPM solve spends its time at the Herdt size.

At batch 16384 on an H100 a batched solve takes about 0.23 s (70,000 solves/s) for about 15 IPM
iterations and the polish, so ~10 ms per iteration if the IPM loop dominates, far above kernel-launch
latency. This times, at each batch B, jit(vmap) of:

  solve      the whole `solve_qp` (IPM, polish, status): what `flexjax bench qp` measures;
  polish     `ipm.polish` alone, started from the solve's own (z, s, lam) (its passes end at once
             when the active set is already right, so this is the polish's floor);
  iteration  one IPM iteration's linear algebra: K = H + G^T W G, Cholesky, two Newton solves
             (each cho_solve and the products with G), as `ipm.solve`'s body does it;
  gram / cholesky / cholesky_solve (factor and solve) / mv   each of those primitives alone;
  refine30_trsm / refine30_inverse   30 solves in a row with one Cholesky factor (the polish's
             iterative refinement, up to 31 per pass): by triangular solves, or by products with
             the factor's explicit inverse (an alternative, for comparison only).

and writes one JSON row per (B, part): median seconds of `repeats` calls after the first. Run:

    python docs/experiments/gpu/breakdown.py --out breakdown.json [--batches 1 4096 16384]

On a GPU, compare `solve` with ~15 x `iteration` + `polish`, and `iteration` with its primitives.
Under vmap a while loop runs until its slowest instance stops: measured on a CPU, the IPM takes 13.9
iterations on average over 1024 random Herdt-size states (max 18) and the polish 1.5 passes (max 4).
"""

from __future__ import annotations

import argparse

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks.measure import first_call, timed  # noqa: E402
from flexjax.machine import device_info, utc_now  # noqa: E402
from flexjax.samples import random_states  # noqa: E402
from flexjax.config import MPCConfig, Params, SolverConfig  # noqa: E402
from flexjax.files import atomic_json  # noqa: E402
from flexjax.mpc import build_qp, qp_layout  # noqa: E402
from flexjax.qp import ipm, solve_qp  # noqa: E402
from flexjax.qp.rows import Rows  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="breakdown.json")
    ap.add_argument("--batches", nargs="+", type=int, default=[1, 4096, 16384])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--problems", type=int, default=32, help="distinct QPs, tiled over the batch")
    a = ap.parse_args(argv)

    config, params = MPCConfig.herdt(), Params().astype(jnp.float64)
    layout = qp_layout(config)
    states = random_states(np.random.default_rng(0), params, config, a.problems)
    with jax.default_matmul_precision("highest"):
        qps = jax.jit(jax.vmap(lambda s: build_qp(s, params, config, coordinates="paper")[:4]))(states)
    cfg = SolverConfig()

    def solve(H, g, G, h):
        sol = solve_qp(H, g, G, h, cfg, layout=layout)
        return sol.z, sol.s, sol.lam, sol.status

    def polish(H, g, G, h, z, s, lam):
        return ipm.polish(H, g, G, h, z, s, lam, layout=layout)

    def iteration(H, g, G, h, z, s, lam):  # ipm.solve's body: its linear algebra, float64
        rows = Rows(G, layout)
        W = lam / s
        L = jnp.linalg.cholesky(H + rows.gram(W))
        out = z
        for rc in (s * lam, 0.5 * s * lam):  # predictor, corrector
            rhs = -g + rows.rmv((rc - lam * (h - rows.mv(z))) / s)
            dz = jax.scipy.linalg.cho_solve((L, True), rhs)
            out = out + dz + rows.mv(dz).sum()
        return out

    parts = {
        "solve": (solve, lambda q, sol: q),
        "polish": (polish, lambda q, sol: q + sol),
        "iteration": (iteration, lambda q, sol: q + sol),
        "gram": (lambda G, w: Rows(G, layout).gram(w), lambda q, sol: (q[2], sol[2] / sol[1])),
        "cholesky": (jnp.linalg.cholesky,
                     lambda q, sol: (jax.vmap(lambda H, G, w: H + Rows(G, layout).gram(w))(q[0], q[2], sol[2] / sol[1]),)),
        "cholesky_solve": (lambda H, g: jax.scipy.linalg.cho_solve((jnp.linalg.cholesky(H), True), g),
                      lambda q, sol: (q[0], q[1])),
        "mv": (lambda G, z: Rows(G, layout).mv(z), lambda q, sol: (q[2], sol[0])),
        # the polish's refinement: up to 31 solves in a row with one factor (a while loop under vmap
        # runs the batch's longest); by two triangular solves, or by two products with L^-1
        "refine30_trsm": (lambda L, r: jax.lax.fori_loop(
            0, 30, lambda i, x: x + 1e-3 * jax.scipy.linalg.cho_solve((L, True), r - x), r),
            lambda q, sol: (jnp.linalg.cholesky(q[0]), q[1])),
        "refine30_inverse": (lambda Li, r: jax.lax.fori_loop(
            0, 30, lambda i, x: x + 1e-3 * (Li.T @ (Li @ (r - x))), r),
            lambda q, sol: (jnp.linalg.inv(jnp.linalg.cholesky(q[0])), q[1])),
    }
    result = {"experiment": "breakdown", "started": utc_now(), "device": device_info(),
              "size": "herdt", "n": int(qps[0].shape[-1]), "m": int(qps[2].shape[-2]), "rows": []}
    for B in a.batches:
        idx = jnp.arange(B) % a.problems
        q = tuple(x[idx] for x in qps)
        z, s_, lam, _ = jax.jit(jax.vmap(solve))(*q)
        sol = (z, s_ + 1e-6, lam + 1e-6)  # the polished s and lam are 0 on active / inactive rows: W finite
        for name, (fn, args_of) in parts.items():
            args = args_of(q, sol)
            f = jax.jit(jax.vmap(fn))
            first_call(f, *args)  # compilation and one call
            s = timed(f, *args, repeats=a.repeats, budget_s=float("inf"))[0]
            row = dict(batch=B, part=name, median_s=s, per_instance_us=1e6 * s / B)
            result["rows"].append(row)
            atomic_json(a.out, result, indent=1)
            print(f"B={B:<6} {name:>10} {1e3 * s:9.3f} ms  {row['per_instance_us']:9.3f} us/instance", flush=True)
    result["finished"] = utc_now()
    atomic_json(a.out, result, indent=1)


if __name__ == "__main__":
    main()
