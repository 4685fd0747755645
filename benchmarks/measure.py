"""How the benchmarks measure: wall times (`timed`, `first_call`), the CPU reference solvers through qpsolvers
on the same QP (`reference_solve`, `reference_timing`) and the time and memory a run may spend on one batch
size (`time_skip_reason`, `bytes_per_instance`, `memory_budget`).
"""

from __future__ import annotations

import os
import time
import warnings

import jax
import numpy as np

from flexjax.exceptions import ConfigError

REFERENCE_SOLVERS = ("proxqp", "osqp", "daqp", "quadprog")
#: Settings passed to the qpsolvers back-ends.
REFERENCE_SETTINGS = {
    "proxqp": {"eps_abs": 1e-9, "eps_rel": 0.0},
    "osqp": {"eps_abs": 1e-9, "eps_rel": 1e-9, "polishing": True, "max_iter": 100000, "verbose": False},
    "daqp": {},
    "quadprog": {},
}


def timed(fn, *args, repeats: int, budget_s: float):
    """Median wall time of fn(*args) (block_until_ready), at least 1 and at most `repeats` runs,
    stopping early once `budget_s` seconds have been spent. Returns (median, min, count)."""
    times = []
    t_start = time.perf_counter()
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
        if time.perf_counter() - t_start > budget_s:
            break
    return float(np.median(times)), float(np.min(times)), len(times)


def require_positive_int(name: str, value) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ConfigError(f"{name} must be a positive integer, got {value!r}")


def first_call(fn, *args):
    """Time of the first call (compilation plus one run) and its output."""
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return time.perf_counter() - t0, out


def reference_solve(H, g, G, h):
    """quadprog solution (ProxQP at eps 1e-12 if quadprog fails), float64; None if both fail."""
    import qpsolvers

    H, g, G, h = (np.array(a, dtype=np.float64, copy=True) for a in (H, g, G, h))
    problem = qpsolvers.Problem(0.5 * (H + H.T), g, G, h)
    for solver, kw in (("quadprog", {}), ("proxqp", {"eps_abs": 1e-12, "eps_rel": 0.0})):
        try:
            sol = qpsolvers.solve_problem(problem, solver=solver, **kw)
        except Exception:
            continue
        if sol.found and sol.x is not None and np.all(np.isfinite(sol.x)):
            return sol.x
    return None


def reference_timing(H, g, G, h, solvers, repeats: int, budget_s: float, z_ref):
    """Median time of each qpsolvers back-end on one QP, and its max |z - z_ref|."""
    import qpsolvers
    import scipy.sparse as sp

    out = {}
    # Copies: qpsolvers' back-ends reject read-only buffers (np.asarray of a jax.Array is one).
    H, g, G, h = (np.array(a, dtype=np.float64, copy=True) for a in (H, g, G, h))
    H = 0.5 * (H + H.T)
    for name in solvers:
        if name not in qpsolvers.available_solvers:
            out[name] = {"skipped": "not installed"}
            continue
        P, A = (sp.csc_matrix(H), sp.csc_matrix(G)) if name == "osqp" else (H, G)
        kw = REFERENCE_SETTINGS.get(name, {})
        run = lambda: qpsolvers.solve_qp(P, g, A, h, solver=name, **kw)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                x = run()
                times = []
                t_start = time.perf_counter()
                for _ in range(max(1, repeats)):
                    t0 = time.perf_counter()
                    run()
                    times.append(time.perf_counter() - t0)
                    if time.perf_counter() - t_start > budget_s:
                        break
        except Exception as e:  # a back-end failing is a result, not a crash of the benchmark
            out[name] = {"error": f"{type(e).__name__}: {e}"}
            continue
        entry = {"median_s": float(np.median(times)), "min_s": float(np.min(times)), "repeats": len(times),
                 "settings": kw}
        if x is not None and z_ref is not None:
            entry["max_abs_dz"] = float(np.max(np.abs(np.asarray(x) - z_ref)))
        else:
            entry["max_abs_dz"] = None
        out[name] = entry
    return out


def time_skip_reason(batch: int, rate, prev_call_s: float, max_seconds: float):
    """Why a batch size is skipped for time, or None. The estimate is linear in the batch from the
    previous batch size's rate (solves/s; None for the first size), and two calls (compilation's run
    and one timed) must fit `max_seconds`. Linear extrapolation overestimates where a call is
    latency-bound (a GPU at batch 1 takes ~6 ms for 1 instance or for 1000), so a size is skipped
    only once the previous call itself (`prev_call_s` [s]) took a sixteenth of the budget."""
    if rate is None or 2.0 * batch / rate <= max_seconds or prev_call_s < max_seconds / 16:
        return None
    return f"time: ~{batch / rate:.0f} s per call at the measured {rate:.3g} solves/s, limit {max_seconds:.0f} s"


def bytes_per_instance(n: int, m: int, itemsize: int, backend: str, config=None) -> int:
    """Rough working memory of one solve (data, KKT matrices, iterates, temporaries)."""
    if backend == "riccati":  # per stage: data, the factorisation's Q~, S~, R~, K and temporaries
        nx, k = 2 * (3 + config.M), 4
        return int((config.N * (8 * nx * nx + 6 * k * nx) + 30 * (n + m)) * itemsize)
    per = 4 * n * n + 3 * m * n + 30 * (n + m)
    if backend == "osqp":
        per += 2 * m * n  # Ruiz-scaled copies
    return int(per * itemsize)


def memory_budget() -> int:
    """Bytes the batched runs may use: half the accelerator's memory, else a quarter of the host's."""
    dev = jax.devices()[0]
    try:
        stats = dev.memory_stats() or {}
        limit = stats.get("bytes_limit")
        if limit:
            return int(0.5 * limit)
    except Exception:
        pass
    try:
        host = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
        return int(0.25 * host)
    except (ValueError, OSError, AttributeError):
        return 4 << 30
