"""QP benchmark: latency, batched throughput and accuracy of the flexjax solvers on flexjax's own QPs.

`bench_qp(out_path)` builds the QPs of random gait states (`build_qp`) for the "herdt" size
(T = 0.1 s, N = 16: n = 40 variables, m = 144 constraints), the "fine" size (T = 0.05 s, N = 32) and
the "paper" size (T = 0.01 s, N = 150: n = 308, m = 1216) and measures, in one run, on the current
default JAX device, for the backend `plan` picks per size (or those named):

  * single-instance latency after jit of each JAX backend (ipm, riccati, osqp), median over
    repeats, with the layout of G (`flexjax.mpc.qp_layout`) exploited, as `flexjax.plan` solves
    them (riccati: the stage-wise form of the same QPs, `flexjax.stagewise`);
  * the CPU reference solvers (proxqp, osqp, daqp, quadprog through qpsolvers) on the identical QP;
  * batched throughput jit(vmap(solve)) at each batch size in solves/s (compile time excluded and
    reported separately; block_until_ready around every timed call), over distinct states, and beside
    it what a user's jit(vmap(plan)) costs on the same states (problem built and solved);
  * accuracy: max |z - z_ref| against quadprog (ProxQP at eps 1e-12 where quadprog fails), and the
    statuses;
  * the closed loop (walking push, Herdt size) with and without `SolverConfig.warm_start`;
  * the cost of gradients through `plan` in the weights (`bench_gradients`, ipm and riccati);
  * for float64 and float32. As `flexjax.plan` does, float64 solves the QP in the paper's
    coordinates and float32 the QP in DCM coordinates (`build_qp(..., coordinates="dcm")`, built in
    float64 and rounded); the riccati backend solves the stage-wise QP (paper coordinates) in both.
    Each is measured against the float64 reference of its own float64 QP, as max |dz| and
    max |dz| / max |z_ref|.

Batch sizes whose estimated memory exceeds the budget, or whose estimated time (linear in the batch
from the previous batch size, once that size's call took at least `max_seconds` / 16) exceeds
`max_seconds`, are recorded as skipped with the reason. Results go to a JSON
file with device and version information and timestamps.

CLI: `flexjax bench qp --out FILE.json [--quick | --full]` (or `python -m benchmarks.qp --out FILE.json`).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from flexjax.cli import add_recursion_arguments
from flexjax.config import MPCConfig, Params, SolverConfig
from flexjax.exceptions import ConfigError
from flexjax.files import atomic_json
from flexjax.machine import device_info, utc_now
from flexjax.mpc import plan_unchecked, build_qp, qp_layout
from flexjax import stagewise
from flexjax.qp import solve_qp
from flexjax.qp.stage_qp import Recursion
from flexjax.qp.stage_solve import solve_stage_qp
from flexjax.qp.status import Status
from flexjax.samples import random_states, stage_qps

from benchmarks import measure
from benchmarks.measure import (REFERENCE_SOLVERS, bytes_per_instance, first_call, reference_solve,
                                reference_timing, require_positive_int, time_skip_reason, timed)

SIZES = {"herdt": MPCConfig.herdt, "fine": MPCConfig.fine, "paper": MPCConfig.paper}
#: "auto": per size the backend (and block) `flexjax.plan` picks (`SolverConfig.resolved`), reported under its name.
BACKENDS = ("auto", "ipm", "riccati", "osqp")
#: Solver settings of the benchmark (osqp: ADMM to 1e-5 then polishing, see flexjax.qp.osqp; it needs the
#: optional jaxopt, so its settings are made only when asked for).
SOLVER_SETTINGS = {"ipm": dict(backend="ipm"), "riccati": dict(backend="riccati"), "osqp": dict(backend="osqp", tol=1e-5)}
#: What a run measures unless told: the backend `plan` uses per size ("auto"; the optional osqp reference only
#: when named) at two sizes, in a few minutes on a 2-core CPU.
DEFAULTS = dict(sizes=("herdt", "paper"), backends=("auto",), repeats=5, max_seconds=20.0)
#: The long matrix (`--full`): every size, both interior-point backends, more repeats and time per measurement.
FULL = dict(sizes=("herdt", "fine", "paper"), backends=("ipm", "riccati"), repeats=10, max_seconds=60.0)
#: The riccati backend's stages per block unless told, per size: the fastest measured (paper size: blocks of
#: 10, 1.9x a single solve's speed on a 2-core CPU and 5.9x on an H100; Herdt size: blocks of 4 no faster).
DEFAULT_BLOCK = {"herdt": 1, "fine": 1, "paper": 10}


def solver_config(backend: str) -> SolverConfig:
    """The benchmark's `SolverConfig` of `backend`."""
    return SolverConfig(**SOLVER_SETTINGS[backend])


# ----------------------------------------------------------------------------------------------
# The benchmark
# ----------------------------------------------------------------------------------------------


def _solve_one(cfg: SolverConfig, layout):
    """One solve: dense backends take (H, g, G, h), riccati a `StageQP`; returns (z, status)."""
    if cfg.backend == "riccati":
        return lambda qp: solve_stage_qp(
            qp, iterations=cfg.iterations, tol=cfg.tol, rec=Recursion.of(cfg))[::3]
    return lambda qp: (lambda sol: (sol.z, sol.status))(solve_qp(*qp, cfg, layout=layout))


@functools.lru_cache(maxsize=None)
def _single_solver(cfg: SolverConfig, layout):
    """jit of `_solve_one`."""
    return jax.jit(_solve_one(cfg, layout))


@functools.lru_cache(maxsize=None)
def _batched_solver(cfg: SolverConfig, layout):
    """jit(vmap) of `_solve_one`."""
    return jax.jit(jax.vmap(_solve_one(cfg, layout)))


def _dz(z, R):
    """(max |z - R| (k,), the same / max |R| (k,)) per row of solutions z (k, n) against references
    R (k, n), in float64: the bench's absolute and relative accuracy."""
    err = np.max(np.abs(np.asarray(z, np.float64) - R), axis=1)
    return err, err / np.maximum(np.max(np.abs(R), axis=1), 1e-300)


def _batch_accuracy(z, idx, refs) -> dict:
    """Accuracy of a batched solve (z (b, n); instance i solved problem idx[i]) against the float64
    references `refs` (in the solver's variables; None where the reference failed, left out): max
    relative |dz| / |z_ref| and how many instances exceed 1e-4."""
    keep = np.asarray([r is not None for r in refs])[idx]
    if not keep.any():
        return {"max_rel_dz": None, "n_rel_above_1e-4": None, "n_compared": 0}
    _, rel = _dz(np.asarray(z)[keep], np.stack([refs[i] for i in np.asarray(idx)[keep]]))
    return {"max_rel_dz": float(rel.max()), "n_rel_above_1e-4": int(np.sum(rel > 1e-4)), "n_compared": int(rel.size)}


def _status_counts(status) -> dict:
    c = np.bincount(np.asarray(status).ravel(), minlength=len(Status))
    return {Status(i).name: int(c[i]) for i in range(len(Status))}


def _cast(tree, dtype):
    """The float64 leaves of `tree` in `dtype` (the others as they are), as jax arrays."""
    return jax.tree_util.tree_map(
        lambda a: jnp.asarray(a, dtype) if np.asarray(a).dtype == np.float64 else jnp.asarray(a), tree)


def _time_plans(states, params: Params, config: MPCConfig, dtype, qp_s: float, repeats: int, max_seconds: float):
    """What a user's jit(vmap(plan)) costs on the batch `states` (problem built and solved, `Plan` out),
    beside the QP alone (`qp_s`: the same batch's solve [s])."""
    states = _cast(states, dtype)
    planner = jax.jit(jax.vmap(lambda s: plan_unchecked(s, params, config)))
    first_s, out = first_call(planner, states)
    med, mn, cnt = timed(planner, states, repeats=repeats, budget_s=max_seconds)
    b = int(np.shape(out.status)[0])
    return {"median_s": med, "min_s": mn, "repeats": cnt, "compile_s": max(first_s - med, 0.0),
            "plans_per_s": b / med, "plan_over_qp": med / qp_s, "statuses": _status_counts(out.status)}


def _bench_size(size: str, *, dtypes, configs, batches, repeats, reference_solvers, n_problems,
                max_seconds, memory_budget, seed, log) -> dict:
    config = SIZES[size]()
    params = Params().astype(jnp.float64)
    rng = np.random.default_rng(seed)
    # every instance of a batch is a distinct state (the first n_problems are the accuracy problems):
    # under vmap a batch iterates until its slowest instance converges, so copies of a few problems
    # would understate its cost
    all_states = random_states(rng, params, config, max(n_problems, max(batches)))
    first = lambda k: jax.tree_util.tree_map(lambda a: a[:k], all_states)
    states = first(n_problems)

    def qps_of(coordinates, st):
        f = jax.jit(jax.vmap(lambda s: build_qp(s, params, config, coordinates=coordinates)[:4]))
        with jax.default_matmul_precision("highest"):
            return [np.asarray(a) for a in f(st)]

    def build(coordinates):
        qps = qps_of(coordinates, states)
        return qps, [reference_solve(*(a[i] for a in qps)) for i in range(n_problems)]

    # float64 solves the QP in the paper's coordinates and float32 the one in DCM coordinates,
    # as `flexjax.plan` does (same optimum; see flexjax.mpc.build_qp).
    qps64, refs = build("paper")
    n, m = qps64[0].shape[-1], qps64[2].shape[-2]
    log(f"[{size}] n = {n}, m = {m}: reference solutions of {n_problems} QPs")
    qps_dcm, refs_dcm = build("dcm") if "float32" in dtypes else (None, None)
    res = {"size": size, "config": {"N": config.N, "M": config.M, "T": config.T, "ds_form": config.ds_form,
                                    "objective": config.objective, "timing": config.timing},
           "n": int(n), "m": int(m), "n_problems": n_problems,
           "n_reference_failed": int(sum(r is None for r in refs)),
           "reference": reference_timing(*(a[0] for a in qps64), reference_solvers, repeats, max_seconds / 4, refs[0]),
           "dtypes": {}}
    for dtype_name in dtypes:
        dtype = jnp.float64 if dtype_name == "float64" else jnp.float32
        coordinates, qps, dtype_refs = (("paper", qps64, refs) if dtype == jnp.float64 else ("dcm", qps_dcm, refs_dcm))
        qps = [jnp.asarray(a, dtype) for a in qps]
        itemsize = jnp.dtype(dtype).itemsize
        dres = {}
        stage64 = None
        for backend in configs:
            log(f"[{size} {dtype_name} {backend}] single-instance latency and accuracy")
            cfg = configs[backend]
            plan_config = config.replace(solver=cfg)
            plan_params = params.astype(dtype)
            entry = {"solver_config": {"backend": cfg.backend, "iterations": cfg.iterations, "tol": cfg.tol,
                                       **({"unroll": cfg.unroll,
                                           "block": cfg.block}
                                          if cfg.backend == "riccati" else {})}}
            cast = lambda tree: _cast(tree, dtype)
            if cfg.backend == "riccati":
                # the same QPs in stage-wise form (paper coordinates, built in float64 and rounded
                # for float32), against the float64 paper-coordinate references at its variables
                if stage64 is None:
                    stage64 = stage_qps(states, params, config)
                data = cast(stage64)
                batch_data = lambda b: cast(stage_qps(first(b), params, config))
                to_ref = lambda ref: np.asarray(stagewise.from_paper(jnp.asarray(ref), config))
                refs_b, coords_b = refs, "paper, stage-wise"
                entry["form"] = "stage-wise (flexjax.stagewise), step durations in closed form"
            else:
                data, to_ref, refs_b, coords_b = tuple(qps), np.asarray, dtype_refs, coordinates
                batch_data = lambda b: tuple(cast(qps_of(coordinates, first(b))))
            refs_b = [None if r is None else to_ref(r) for r in refs_b]  # in the solver's variables
            take = lambda i: jax.tree_util.tree_map(lambda a: a[i], data)
            single = _single_solver(cfg, qp_layout(config))
            one = take(0)
            compile_s, _ = first_call(single, one)
            med, mn, cnt = timed(single, one, repeats=repeats, budget_s=max_seconds / 4)
            entry["single"] = {"median_s": med, "min_s": mn, "repeats": cnt, "compile_s": compile_s - med}
            # accuracy over the distinct problems (unbatched solves)
            errs, rels, status, solved = [], [], [], []
            t_acc = time.perf_counter()
            for i in range(n_problems):
                z_i, st_i = single(take(i))
                status.append(int(st_i))
                if refs_b[i] is not None:
                    err, rel = _dz(np.asarray(z_i)[None], refs_b[i][None])
                    errs.append(float(err[0]))
                    rels.append(float(rel[0]))
                    solved.append(int(st_i) == Status.SOLVED)  # aligned with errs
                if time.perf_counter() - t_acc > max_seconds:
                    break
            errs, rels, solved = np.asarray(errs), np.asarray(rels), np.asarray(solved, bool)
            entry["accuracy"] = {
                "reference": f"quadprog (float64 QP, {coords_b} coordinates)",
                "coordinates": coords_b,
                "n_problems": len(status),
                "max_abs_dz": float(errs.max()) if len(errs) else None,
                "median_abs_dz": float(np.median(errs)) if len(errs) else None,
                "max_rel_dz": float(rels.max()) if len(rels) else None,
                "median_rel_dz": float(np.median(rels)) if len(rels) else None,
                "max_abs_dz_solved": float(errs[solved].max()) if solved.any() else None,
                "fraction_within_1e-6": float(np.mean(errs <= 1e-6)) if len(errs) else None,
                "statuses": _status_counts(status),
            }
            # batched throughput
            bres = []
            rate, prev_call_s = None, 0.0
            batched = _batched_solver(cfg, qp_layout(config))
            for b in batches:
                need = b * bytes_per_instance(n, m, itemsize, cfg.backend, config)
                if need > memory_budget:
                    bres.append({"batch": b, "skipped": f"memory: needs ~{need / 2**30:.1f} GiB, "
                                                         f"budget {memory_budget / 2**30:.1f} GiB"})
                    continue
                reason = time_skip_reason(b, rate, prev_call_s, max_seconds)
                if reason:
                    bres.append({"batch": b, "skipped": reason})
                    continue
                log(f"[{size} {dtype_name} {backend}] batch {b}")
                k = min(b, n_problems)  # the instances with a reference
                try:
                    bdata = batch_data(b)
                    first_s, (zb, st) = first_call(batched, bdata)
                    med, mn, cnt = timed(batched, bdata, repeats=repeats, budget_s=max_seconds)
                    del bdata
                    plan_entry = _time_plans(first(b), plan_params, plan_config, dtype, med, repeats, max_seconds)
                except Exception as e:  # e.g. RESOURCE_EXHAUSTED on the device
                    bres.append({"batch": b, "error": f"{type(e).__name__}: {str(e)[:300]}"})
                    continue
                rate, prev_call_s = b / med, med
                bres.append({"batch": b, "median_s": med, "min_s": mn, "repeats": cnt,
                             "compile_s": max(first_s - med, 0.0), "solves_per_s": rate,
                             "statuses": _status_counts(st),
                             "accuracy": _batch_accuracy(np.asarray(zb)[:k], np.arange(k), refs_b),
                             "plan": plan_entry})
            entry["batched"] = bres
            dres[cfg.backend] = entry
        res["dtypes"][dtype_name] = dres
    return res


def bench_closed_loop(size: str = "herdt", repeats: int = 5, log=lambda msg: None) -> dict:
    """Closed-loop cost with and without `SolverConfig.warm_start`: the walking-push scenario
    (`flexjax.scenarios`, 8 s) at `size`, one instance, jit(simulate) timed after compilation,
    median over `repeats`; and whether the two trajectories agree (max |com_warm - com_cold|)."""
    from flexjax import scenarios
    from flexjax.closed_loop import simulate

    sc = scenarios.make("walk_push_variable", size=size)
    out = {"scenario": sc.name, "size": size, "n_samples": sc.n_samples}
    coms = {}
    for warm in (False, True):
        cfg = sc.config.replace(solver=dataclasses.replace(sc.config.solver, warm_start=warm))
        run = lambda: jax.block_until_ready(simulate(sc.init, sc.params, cfg, sc.n_samples, sc.push))
        log(f"[closed loop {size}] warm_start={warm}")
        t0 = time.perf_counter()
        tr = run()
        first = time.perf_counter() - t0
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            run()
            times.append(time.perf_counter() - t0)
        med = float(np.median(times))
        coms[warm] = np.asarray(tr.com)
        out["warm" if warm else "cold"] = {"median_s": med, "per_sample_ms": 1e3 * med / sc.n_samples,
                                          "compile_s": max(first - med, 0.0), "repeats": repeats,
                                          "statuses": _status_counts(tr.status)}
    out["warm_over_cold"] = out["warm"]["median_s"] / out["cold"]["median_s"]
    out["max_abs_dcom"] = float(np.max(np.abs(coms[True] - coms[False])))
    return out


def bench_gradients(size: str, solvers=None, batch: int = 64, repeats: int = 5, *,
                    seed: int = 0, vel_scale: float = 0.3, log=lambda msg: None) -> dict:
    """Cost of reverse-mode gradients through `flexjax.plan`, what weight tuning pays per step.

    For each backend in `solvers` (name -> `SolverConfig`; default the benchmark's ipm and riccati
    settings), in float64: a scalar of a batch of plans (a
    fixed random weighting of the CoPs and footholds) as a function of the six log-weights, timed as
    jit(vmap(scalar)) and jit(vmap(value_and_grad(scalar))), median over `repeats` after
    compilation, and their ratio. The states are `random_states` with velocities scaled by
    `vel_scale` (typical walking speeds). The backends' gradients are compared with each other
    (max |g - g_first| / max |g_first| over the instances SOLVED by both): they solve the same QP, so
    they must agree. Differentiates with respect to the log-weights only (`Params.weights`)."""
    solvers = {k: solver_config(k) for k in ("ipm", "riccati")} if solvers is None else dict(solvers)
    if not solvers:
        return {}
    require_positive_int("batch", batch)
    config = SIZES[size]()
    params = Params().astype(jnp.float64)
    rng = np.random.default_rng(seed)
    states = random_states(rng, params, config, batch)
    states = dataclasses.replace(states, com_vel=vel_scale * states.com_vel)
    w_cop = jnp.asarray(rng.standard_normal((batch, config.N, 2)))
    w_feet = jnp.asarray(rng.standard_normal((batch, config.M, 2)))
    out = {"size": size, "batch": batch, "repeats": repeats, "differentiated": "log Params.weights (6)",
           "backends": {}}
    grads = {}
    for backend, solver in solvers.items():
        cfg = config.replace(solver=solver)

        def scalar(log_w, state, wc, wf, cfg=cfg):
            plan = plan_unchecked(state, params.replace(weights=params.weights * jnp.exp(log_w)), cfg)
            return jnp.sum(plan.cop * wc) + jnp.sum(plan.footholds * wf), plan.status

        value = jax.jit(jax.vmap(lambda *a: scalar(*a)[0]))
        vgrad = jax.jit(jax.vmap(jax.value_and_grad(scalar, has_aux=True)))
        args = (jnp.zeros((batch, 6)), states, w_cop, w_feet)
        log(f"[gradients {size}] {backend}, batch {batch}")
        first_v, _ = first_call(value, *args)
        first_g, ((_, status), g) = first_call(vgrad, *args)
        t_v = timed(value, *args, repeats=repeats, budget_s=60.0)[0]
        t_g = timed(vgrad, *args, repeats=repeats, budget_s=60.0)[0]
        grads[backend] = (np.asarray(g), np.asarray(status) == Status.SOLVED)
        out["backends"][backend] = {
            "value_s": t_v, "value_and_grad_s": t_g, "grad_over_value": t_g / t_v,
            "compile_value_s": max(first_v - t_v, 0.0), "compile_value_and_grad_s": max(first_g - t_g, 0.0),
            "statuses": _status_counts(status), "all_finite": bool(np.all(np.isfinite(np.asarray(g))))}
    first, *others = solvers
    for backend in others:
        (g0, ok0), (g1, ok1) = grads[first], grads[backend]
        both = ok0 & ok1
        rel = np.max(np.abs(g1 - g0), axis=1) / np.maximum(np.max(np.abs(g0), axis=1), 1e-300)
        out["backends"][backend][f"max_rel_dgrad_vs_{first}"] = float(rel[both].max()) if both.any() else None
    return out


def bench_qp(out_path, sizes=DEFAULTS["sizes"], batches=(1, 64), repeats: int = DEFAULTS["repeats"], *,
             dtypes=("float64",), backends=DEFAULTS["backends"], reference_solvers=REFERENCE_SOLVERS,
             n_problems: int | None = None, max_seconds: float = DEFAULTS["max_seconds"],
             memory_budget: int | None = None,
             seed: int = 0, quick: bool = False, unroll: int = 1,
             block: int | None = None, grad_batch: int = 8, verbose: bool = True) -> dict:
    """Run the QP benchmark and write JSON to `out_path` (parent folders are created).

    Args:
        out_path: JSON file to write.
        sizes: problem sizes, a subset of ("herdt", "fine", "paper").
        batches: batch sizes of the throughput runs: jit(vmap(solve)) of the QPs alone, and
            jit(vmap(plan)) (problem built and solved) on the same states; every instance of a
            batch is a distinct random state.
        repeats: timed repetitions per measurement (median reported; fewer when a measurement
            exceeds its time budget).
        dtypes: "float64" and/or "float32".
        backends: JAX backends, a subset of ("auto", "ipm", "riccati", "osqp") (auto: the one
            `plan` picks per size, reported under its name; riccati: on the stage-wise form of the same
            QPs, `flexjax.stagewise`, in both dtypes).
        reference_solvers: qpsolvers back-ends timed on the same QP.
        n_problems: random QPs per size solved against the reference (the first instances of every
            batch). Default 32 for herdt, 16 for fine and 8 for paper.
        max_seconds: time budget of one measurement; a batch size predicted to exceed it from
            the previous one is skipped.
        memory_budget: bytes for batched data and work (default: half the accelerator memory, or a
            quarter of the host's on CPU).
        seed: random seed of the gait states.
        quick: smoke-test settings (herdt only, batches (1, 8), 3 repeats, 8 problems, float64,
            10 s budget) overriding the above.
        unroll: the riccati backend's `SolverConfig.unroll` (stages per scan iteration).
        block: the riccati backend's `SolverConfig.block` (stages merged into one before each
            solve); it must divide the horizon N of every size (16 herdt, 32 fine, 150 paper). None:
            auto's own, or per size `DEFAULT_BLOCK` for a named riccati.
        grad_batch: batch of the gradient timing (`bench_gradients`, per size, for the ipm and
            riccati backends among `backends`).
        verbose: print progress to stderr.

    Returns:
        The dict written to `out_path`.
    """
    if not jax.config.jax_enable_x64:
        jax.config.update("jax_enable_x64", True)  # float64 results need it; float32 is cast explicitly
    if quick:
        sizes, batches, repeats, dtypes, max_seconds = ("herdt",), (1, 8), 3, ("float64",), 10.0
        n_problems = n_problems or 8
        grad_batch = min(grad_batch, 4)
    unknown = set(sizes) - set(SIZES)
    if unknown:
        raise ConfigError(f"unknown size(s) {sorted(unknown)}; choose from {sorted(SIZES)}")
    unknown = set(backends) - set(BACKENDS)
    if unknown:
        raise ConfigError(f"unknown backend(s) {sorted(unknown)}; choose from {BACKENDS}")
    require_positive_int("grad_batch", grad_batch)  # before any work (the gradients run last)
    require_positive_int("repeats", repeats)
    if not batches:
        raise ConfigError("batches: need at least one batch size")
    for b in batches:
        require_positive_int("every batch", b)
    def configs_of(size):  # in the order asked; "auto" under the name of the backend it picks
        configs = {}
        for k in backends:
            cfg = SIZES[size]().solver if k == "auto" else solver_config(k)
            configs.setdefault(cfg.backend, cfg)
        if "riccati" in configs:  # a named riccati without --block: DEFAULT_BLOCK; auto's keeps its own
            own = DEFAULT_BLOCK[size] if "riccati" in backends else configs["riccati"].block
            configs["riccati"] = dataclasses.replace(configs["riccati"], unroll=unroll,  # validated there
                                                     block=own if block is None else block)
            SIZES[size](solver=configs["riccati"])  # block must divide the size's N (ConfigError)
        return configs

    configs = {size: configs_of(size) for size in sizes}  # before any work
    log = (lambda msg: print(msg, file=sys.stderr, flush=True)) if verbose else (lambda msg: None)
    budget = memory_budget or measure.memory_budget()
    t0 = time.perf_counter()
    result = {
        "benchmark": "flexjax qp",
        "started": utc_now(),
        "device": device_info(),
        "settings": {"sizes": list(sizes), "batches": list(batches), "repeats": repeats, "dtypes": list(dtypes),
                     "backends": list(backends), "reference_solvers": list(reference_solvers),
                     "max_seconds": max_seconds, "memory_budget_bytes": budget, "seed": seed, "quick": quick,
                     "solver_configs": {size: {k: dataclasses.asdict(v) for k, v in c.items()}
                                        for size, c in configs.items()}},
        "results": [],
    }
    os.makedirs(os.path.dirname(os.path.abspath(out_path)), exist_ok=True)
    for size in sizes:
        npb = n_problems or {"herdt": 32, "fine": 16, "paper": 8}[size]
        result["results"].append(_bench_size(
            size, dtypes=dtypes, configs=configs[size], batches=batches, repeats=repeats,
            reference_solvers=reference_solvers, n_problems=npb, max_seconds=max_seconds,
            memory_budget=budget, seed=seed, log=log))
        result["wall_time_s"] = time.perf_counter() - t0
        atomic_json(out_path, result, indent=1)  # after every size: an interrupted run keeps what it measured
    if "herdt" in sizes:
        result["closed_loop"] = bench_closed_loop("herdt", repeats=min(repeats, 5), log=log)
        atomic_json(out_path, result, indent=1)
    result["gradients"] = []
    for size in sizes:
        grad_solvers = {k: v for k, v in configs[size].items() if k in ("ipm", "riccati")}
        result["gradients"].append(bench_gradients(size, grad_solvers, grad_batch, repeats=min(repeats, 5),
                                                   seed=seed, log=log))
        atomic_json(out_path, result, indent=1)
    result["finished"] = utc_now()
    result["wall_time_s"] = time.perf_counter() - t0
    atomic_json(out_path, result, indent=1)
    return result


def add_arguments(ap: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The benchmark's command-line options (`flexjax bench qp`, `python -m benchmarks.qp`). The defaults
    run in a few minutes on a 2-core CPU (the backend `plan` picks at the Herdt and paper sizes); `--full` measures
    both backends at every size, and a GPU's long matrix is, e.g., `--full --batches 1 1024 4096 16384
    --dtypes float64 float32`."""
    ap.add_argument("--out", default="runs/bench_qp.json")
    ap.add_argument("--quick", action="store_true", help="smoke-test sizes")
    ap.add_argument("--full", action="store_true",
                    help="the long matrix: sizes herdt fine paper, backends ipm riccati, 10 repeats, 60 s per "
                         "measurement (each unless given)")
    ap.add_argument("--sizes", nargs="+", default=None, choices=sorted(SIZES),
                    help=f"default {' '.join(DEFAULTS['sizes'])}")
    ap.add_argument("--batches", nargs="+", type=int, default=[1, 64],
                    help="batch sizes of the throughput runs (default 1 64; on a GPU e.g. 1 1024 4096 16384)")
    ap.add_argument("--repeats", type=int, default=None, help=f"default {DEFAULTS['repeats']}")
    ap.add_argument("--dtypes", nargs="+", default=["float64"], choices=["float64", "float32"])
    ap.add_argument("--backends", nargs="+", default=None, choices=list(BACKENDS),
                    help="JAX backends to measure (default auto: the one plan picks per size; osqp, the optional "
                         "jaxopt reference, only when named)")
    ap.add_argument("--max-seconds", type=float, default=None,
                    help=f"time budget of one measurement (default {DEFAULTS['max_seconds']:g})")
    ap.add_argument("--grad-batch", type=int, default=8,
                    help="batch of the gradient timing (value and gradient of plans in the weights)")
    add_recursion_arguments(ap)
    ap.set_defaults(block=None)  # per size: DEFAULT_BLOCK
    return ap


def run_from_args(a) -> int:
    """Run `bench_qp` with parsed `add_arguments` options (the unset ones from `DEFAULTS`, or `FULL`)."""
    base = FULL if a.full else DEFAULTS
    pick = lambda name: base[name] if getattr(a, name) is None else getattr(a, name)
    bench_qp(a.out, sizes=tuple(pick("sizes")), batches=tuple(a.batches), repeats=pick("repeats"),
             dtypes=tuple(a.dtypes), backends=tuple(pick("backends")), max_seconds=pick("max_seconds"),
             quick=a.quick, unroll=a.unroll,
             block=a.block, grad_batch=a.grad_batch)
    print(f"wrote {a.out}")
    return 0


def main(argv=None) -> int:
    """`flexjax bench qp --out FILE.json [--quick] [--sizes herdt paper] [--batches 1 1024] ...`."""
    jax.config.update("jax_enable_x64", True)  # float64 references and rows; float32 rows cast explicitly
    ap = argparse.ArgumentParser(prog="flexjax bench qp", description=__doc__.split("\n")[0])
    return run_from_args(add_arguments(ap).parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
