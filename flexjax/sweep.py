"""Batch robustness sweeps: maximum recoverable push per direction, resumable and sharded.

`max_recoverable_push` runs a batched coarse-to-fine grid search (`flexjax.recovery`) for a batch of push
directions (and optionally a batch of `Params`, e.g. weight settings, of the same length) on one
method (a static `MPCConfig`). `run_sweep` is the `flexjax sweep` main job: the paper's Fig. 12
comparison of variable (the paper) and fixed (Herdt et al. 2010) step timing, written as
sweep.csv / sweep.json / PNG plots. Work is split into chunks of directions; each finished chunk
is written atomically to `DIR/chunks/`, and each finished round of a chunk's search, and its
unpushed reference runs, to `DIR/chunks/rounds/`, so an interrupted sweep started again with the
same arguments resumes without recomputing or losing anything beyond the round in flight, and
yields the same table.

Batches are sharded over all local devices (`jax.sharding`, 1-D mesh over the batch axis).
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import math
import numbers
import os
import sys
import threading
import time
import zipfile

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from flexjax import capture, recovery, scenarios, trials
from flexjax.config import WEIGHT_SETS, MPCConfig, Params, SolverConfig, broadcast_params, params_batch_shape, validate_params
from flexjax.exceptions import ConfigError
from flexjax.files import atomic_json, atomic_write, json_safe
from flexjax.gait import GaitState, initial_state, validate_state
from flexjax.simulate import Trajectory

METHODS = {"variable": "variable", "fixed": "fixed"}
ALGORITHM_VERSION = 10  # part of the chunk key: a new version whenever the search, the QP, the plant, the fall
# test or the limits compute something else, so chunks computed by another version are never reused (the key also
# holds the resolved Params, MPCConfigs and initial states, `SweepSpec._resolved`)


# ----------------------------------------------------------------------------------------------
# batched coarse-to-fine grid search


SEGMENT_S = 0.2  # [s] closed-loop time between two refills of the trial slots (`flexjax.trials`)


def _mesh():
    devs = np.array(jax.local_devices())
    return Mesh(devs, ("batch",))


def _pad(x, n):
    pad = n - x.shape[0]
    return np.concatenate([x, np.repeat(x[-1:], pad, axis=0)], axis=0) if pad else x


def _shard_batch(tree, B_padded, mesh):
    sh = NamedSharding(mesh, PartitionSpec("batch"))
    return jax.tree_util.tree_map(lambda a: jax.device_put(_pad(np.asarray(a), B_padded), sh), tree)


@dataclasses.dataclass(frozen=True)
class _Batch:
    """One method's directions, validated and set up once: B directions padded to Bp rows (a
    multiple of the local device count), their `trials.TrialSpec`, params (Bp, ...), what the
    search needs of the unpushed reference runs (`_at_push`) and the `trials.Pool` their push
    trials start from, the device mesh, push directions e (Bp, 2) and the float dtype."""

    dirs: np.ndarray
    B: int
    Bp: int
    spec: trials.TrialSpec
    params: Params
    at_push: dict
    pool: trials.Pool
    mesh: Mesh
    e: np.ndarray
    dtype: object
    reference_runs: Trajectory | None = None  # (Bp, K, ...), kept only where asked for (`flexjax replay`)


def _references(init: GaitState, pb: Params, spec: trials.TrialSpec, keep_runs: bool = False):
    """The unpushed reference runs of params rows pb (R, ...): (`trials.Pool`, `_at_push` dict), and
    with `keep_runs` the runs themselves (`Trajectory` (R, K, ...)) third."""
    refs, pool = trials.references(init, pb, spec)
    out = pool, _at_push(refs, np.asarray(pool.i0), pb, spec)
    return out + (refs,) if keep_runs else out


_AT_PUSH_KEYS = ("capture_point", "stance", "other", "ok")  # `_at_push`'s keys


def _at_push(refs, i0, params: Params, spec: trials.TrialSpec) -> dict:
    """What the search needs of the reference runs `refs` (R, K, ...) of params rows (R, ...)
    (numpy, R rows): the capture point, stance and other foot at the push sample i0 (R,) [m]
    ((R, 2) each), and `ok` (R,): up to the end of the window after the push the run passed every
    test its pushed runs must pass (`recovery.sample_failed`: every solve succeeded, the CoP was never
    saturated, the capture point stayed viable), it reached the push step, and its K samples hold
    the whole window (`recovery.window_complete`). Where it is false nothing counts as recovered."""
    K = spec.K
    rows = np.arange(i0.shape[0])
    take = lambda a: np.asarray(a)[rows, np.minimum(i0, K - 1)]
    p = jax.tree_util.tree_map(np.asarray, params)
    whole = recovery.window_complete(i0, K, p, spec.config, spec.crit, np)
    i_end, _ = recovery.window_end(i0, K, p, spec.config, spec.crit, np)
    failed = (np.asarray(recovery.sample_failed(refs.status, refs.cop_violation, refs.fallen))
              & (np.arange(K)[None, :] <= np.reshape(i_end, (-1, 1))))
    return {"capture_point": take(refs.capture_point), "stance": take(refs.stance), "other": take(refs.other),
            "ok": ~failed.any(axis=1) & whole}


def capture_limits(directions_deg, at_push: dict, params: Params, T: float, timing: str = "variable") -> np.ndarray:
    """(R,) capturability limit [m/s] (`flexjax.capture.capture_limit`) of R pushes along
    directions_deg (R,) [deg], each at the start of a step (the trials' push) from its reference run's
    state at the push sample (`_at_push`'s capture point, stance and other foot, (R, 2) each [m]) with
    params rows (R, ...), for the loop's period T [s] (`capture.sampled`: its double support) and step
    timing ("variable": steps as soon as t_step_min, the limit of any controller; "fixed": every step
    t_step, the limit of a controller that keeps its step times)."""
    xi, stance, other = (np.asarray(at_push[k]) for k in _AT_PUSH_KEYS[:3])
    p = jax.tree_util.tree_map(np.asarray, params)
    return np.asarray(jax.vmap(lambda d, x, s, o, pr: capture.capture_limit(
        d[None], x - s, o - s, jnp.where(o[1] >= s[1], 1.0, -1.0), capture.sampled(pr, T, timing))[0])(
        np.asarray(directions_deg, float), xi, stance, other, p))


def _limits(bt: _Batch) -> tuple[np.ndarray, np.ndarray]:
    """(Bp,) capture limit and (Bp,) limit of the batch's own step timing (`capture_limits`) of a
    set-up batch; for variable timing they are the same, computed once."""
    args = (_pad(bt.dirs, bt.Bp), bt.at_push, bt.params, bt.spec.config.T)
    limit = capture_limits(*args)
    timing = bt.spec.config.timing
    return limit, (limit if timing == "variable" else capture_limits(*args, timing))


def _batch_setup(directions_deg, params: Params, config: MPCConfig, init: GaitState,
                 criteria: recovery.RecoveryCriteria, references=None, keep_reference_runs: bool = False) -> _Batch:
    """Validated, sharded batch of one instance per direction, and its unpushed reference runs
    (`references(compute, shapes, sharding)`: optional memo of `_references`, `_reference_store`;
    `shapes()` gives the `Pool`'s shapes without simulating, `sharding` the batch axis's). With
    `keep_reference_runs` (no memo then) the runs' trajectories are kept in `_Batch.reference_runs`."""
    dirs = np.asarray(directions_deg, dtype=float).reshape(-1)
    B = dirs.shape[0]
    if B == 0:
        raise ConfigError("directions_deg is empty")
    if not np.all(np.isfinite(dirs)):
        raise ConfigError("directions_deg must be finite")
    validate_params(params, config)
    validate_state(init, config)
    batch = params_batch_shape(params)
    if batch not in ((), (B,)):
        raise ConfigError(f"params must be unbatched or batched with one leading dimension of {B} (one row per "
                          f"direction), got batch shape {batch}")
    t_step = float(np.max(np.asarray(params.t_step)))
    spec = trials.TrialSpec(config, criteria, recovery.n_samples(t_step, config, criteria),
                            segment=max(1, int(round(SEGMENT_S / config.T))))
    ndev = len(jax.local_devices())
    Bp = int(math.ceil(B / ndev) * ndev)
    mesh = _mesh()
    pb = _shard_batch(broadcast_params(params, (B,)), Bp, mesh)  # unbatched fields: the same for every row
    runs = None
    if keep_reference_runs:
        if references is not None:
            raise ValueError("keep_reference_runs needs the runs simulated, not a memo of them")
        pool, at_push, runs = _references(init, pb, spec, keep_runs=True)
    elif references is None:
        pool, at_push = _references(init, pb, spec)
    else:
        pool, at_push = references(lambda: _references(init, pb, spec),
                                   lambda: jax.eval_shape(_references_shapes, init, pb, spec),
                                   NamedSharding(mesh, PartitionSpec("batch")))
    return _Batch(dirs, B, Bp, spec, pb, at_push, pool, mesh, np.asarray(capture.push_direction(_pad(dirs, Bp))),
                  jnp.asarray(init.com).dtype, runs)


def _references_shapes(init, pb, spec):
    return trials.references(init, pb, spec)[1]


def max_recoverable_push(directions_deg, params: Params, config: MPCConfig, init: GaitState, *,
                         criteria: recovery.RecoveryCriteria = recovery.RecoveryCriteria(),
                         resolution: float = 0.01, v_max: float = 1.5, refine_width: int = 1,
                         slots: int | None = None, progress=None) -> dict:
    """Largest recoverable push per direction, by a batched grid refined around the boundary.

    A coarse grid (spacing `coarse_step`) over (0, v_max] is simulated for every direction at once;
    the recoverable set is taken as the pushes recovered contiguously from zero (a recovery at a
    larger push after a failure is flagged, not counted). The interval after the last coarse success
    is then bisected down to `resolution`, `refine_width` halvings per round: each round simulates
    the 2^refine_width - 1 interior points of the bracket that those halvings could visit, at once,
    and keeps the bracket between the last point recovered contiguously from its lower end and the
    next. It simulates a superset of bisection's points, and ends with the same bracket and result
    wherever recovery is monotone in the push within the bracket (elsewhere it never reports more
    than bisection); fewer sequential rounds (closed-loop simulations in a
    row) for more simulations per round: the trade for a GPU, where a round's time hardly grows
    with its batch, against a CPU, where it grows in proportion.

    Args:
        directions_deg: (B,) push directions [deg] (90 = +x, 0 = -y).
        params: `Params`, unbatched, or with some fields batched with leading dimension B (one row per
            direction, e.g. weight settings) and the others shared by every row.
        config: static `MPCConfig` of the method (its `timing` selects variable or fixed timing).
        init: initial `GaitState` (unbatched).
        criteria: `RecoveryCriteria` (window, tolerance, push step).
        resolution: resolution of the result [m/s]; v_max: upper end of the search [m/s].
        refine_width: halvings per refinement round (>= 1; 1: bisection).
        slots: closed loops in flight at once in a round (`trials.slot_count`; default a third of
            the round's trials). Each trial runs from its direction's push sample until it fails or
            its window ends, and its slot then takes the next trial (`flexjax.trials`); the result
            does not depend on it beyond rounding.
        progress: optional callable(done_rounds, total_rounds) (`n_rounds`), also within a round
            (done_rounds fractional: the share of the round's trials finished).

    Returns:
        dict of numpy arrays (B,): max_push_mps, recovery_time_s (at max_push; inf if none),
        capture_limit_mps (`flexjax.capture`: any controller with these step limits),
        timing_limit_mps (the same for config.timing: for "fixed" every step t_step, the bound no
        controller that keeps its step times can beat; for "variable" capture_limit_mps),
        saturated (recovered even at v_max),
        reference_ok (the unpushed run itself passed the tests of recovery up to the window's end,
        and its samples held the window; where false, nothing is recovered), recovers_above_max
        (some larger coarse-grid push was recovered again: the recoverable set is not an interval).
    """
    _halvings(resolution, v_max)  # validates them before any compilation
    refine_width = _checked_refine_width(refine_width)
    trials.slot_count(1, slots)
    bt = _batch_setup(directions_deg, params, config, init, criteria)
    return _max_push(bt, resolution, v_max, refine_width, slots, progress)


def _max_push(bt: _Batch, resolution, v_max, refine_width, slots, progress, rounds=None) -> dict:
    """`max_recoverable_push` on a set-up batch. `rounds`: optional memo of the search's rounds,
    rounds(i, mags, want, compute) -> (recovered, recovery time) of round i (0: the coarse grid),
    `compute()` where it has none (`_round_store`)."""
    n_halvings = _halvings(resolution, v_max)
    B, Bp = bt.B, bt.Bp
    # capture limit from the unpushed state at the push
    ref_ok = bt.at_push["ok"]
    limit, timing_limit = _limits(bt)
    grids = [coarse_grid(resolution, v_max)]
    coarse = grids[0][0]
    total = n_rounds(resolution, v_max, refine_width)

    def trial(mags, want=None, rounds_done=0):  # mags (Bp, G) -> recovered, recovery time (Bp, G)
        cb = (lambda f, n: progress(rounds_done + f / n, total)) if progress else None
        compute = lambda: _run_trials(bt, mags, want, slots, cb)
        return compute() if rounds is None else rounds(rounds_done, mags, want, compute)

    def contiguous(rec):  # number of leading recovered grid points per row
        return np.argmin(np.concatenate([rec, np.zeros((rec.shape[0], 1), bool)], axis=1), axis=1)

    real = np.arange(Bp) < B  # the padding rows (copies of the last direction, Bp > B on several devices): never simulated
    # 1) coarse grid over (0, v_max]: the recoverable set must be contiguous from zero
    cg = np.broadcast_to(grids[0], (Bp, grids[0].size))
    rec_c, rt_c = trial(cg, real)
    nc = contiguous(rec_c)
    saturated = nc == grids[0].size
    lo = np.where(nc > 0, cg[np.arange(Bp), np.maximum(nc - 1, 0)], 0.0)
    rt_lo = np.where(nc > 0, rt_c[np.arange(Bp), np.maximum(nc - 1, 0)], np.inf)
    above = np.array([rec_c[b, nc[b] + 1:].any() for b in range(Bp)])
    if progress:
        progress(1, total)
    # 2) bisection between the last coarse success and the first coarse failure, `refine_width`
    # halvings per round: the bracket's 2^w - 1 interior dyadic points at once
    hi = np.where(saturated, lo, lo + coarse)
    done = 0
    while done < n_halvings:
        active = real & ~saturated & (hi - lo > resolution * (1 + 1e-9))
        if not active.any():
            break
        w = min(refine_width, n_halvings - done)
        frac = np.arange(1, 2 ** w) / 2 ** w
        pts = np.round(lo[:, None] + (hi - lo)[:, None] * frac[None, :], 12)  # (Bp, 2^w - 1)
        rec, rt = trial(pts, active, 1 + done // refine_width)
        n_ok = contiguous(rec)  # points recovered contiguously from lo
        j = np.maximum(n_ok - 1, 0)
        new_lo = np.where(n_ok > 0, pts[np.arange(Bp), j], lo)
        new_hi = np.where(n_ok < pts.shape[1], pts[np.arange(Bp), np.minimum(n_ok, pts.shape[1] - 1)], hi)
        rt_lo = np.where(active & (n_ok > 0), rt[np.arange(Bp), j], rt_lo)
        lo, hi = np.where(active, new_lo, lo), np.where(active, new_hi, hi)
        done += w
        if progress:
            progress(1 + (done + refine_width - 1) // refine_width, total)
    if progress:
        progress(total, total)
    # a direction whose unpushed run fell, or did not hold the window, recovers nothing
    lo, rt_lo = np.where(ref_ok, lo, 0.0), np.where(ref_ok, rt_lo, np.inf)
    saturated, above = saturated & ref_ok, above & ref_ok
    return {
        "max_push_mps": np.round(lo[:B], 12),
        "recovery_time_s": rt_lo[:B],
        "capture_limit_mps": limit[:B],
        "timing_limit_mps": timing_limit[:B],
        "saturated": saturated[:B],
        "reference_ok": ref_ok[:B],
        "recovers_above_max": above[:B],
    }


def push_velocities(bt: _Batch, mags) -> np.ndarray:
    """(Bp, G, 2) push velocity changes [m/s], in the batch's dtype, of pushes mags (Bp, G) [m/s]
    along each row's direction (rounded once, from float64 magnitudes)."""
    return (bt.e[:, None, :] * np.asarray(mags, float)[..., None]).astype(bt.dtype)


def _run_trials(bt: _Batch, mags, want, slots, progress=None):
    """Recovered flags and recovery times (Bp, G) of pushes mags (Bp, G) [m/s] along each row's
    direction, simulated for the rows where `want` (Bp,) is true (all if None; the others: not
    recovered). The slot count depends on the round's shape only, not on `want` (one compilation)."""
    Bp, G = mags.shape
    want = np.ones(Bp, bool) if want is None else np.asarray(want, bool)
    rec, rt = np.zeros((Bp, G), bool), np.full((Bp, G), np.inf)
    if not want.any():
        return rec, rt
    sel = np.repeat(want, G)
    rows = np.repeat(np.arange(Bp), G)[sel]
    dv = push_velocities(bt, mags).reshape(Bp * G, 2)[sel]
    order = np.argsort(mags.reshape(-1)[sel], kind="stable")  # the smallest pushes, which run longest, first
    n_slots = trials.slot_count(Bp * G, slots, len(bt.mesh.devices.flat))
    r, t = trials.run(bt.pool, rows[order], dv[order], bt.spec, slots=n_slots,
                      sharding=NamedSharding(bt.mesh, PartitionSpec("batch")), progress=progress)
    flat_rec, flat_rt = rec.reshape(-1), rt.reshape(-1)
    idx = np.flatnonzero(sel)[order]
    flat_rec[idx], flat_rt[idx] = r, t
    return rec, rt


def coarse_step(resolution: float, v_max: float) -> float:
    """Spacing of the coarse grid [m/s]: v_max / n for the largest n <= 10 that keeps it at least 2
    resolutions (n = 1 if none does), so the grid's last point is v_max itself."""
    n = max(1, min(10, int(math.floor(v_max / (2 * resolution) + 1e-9))))
    return v_max / n


def coarse_grid(resolution: float, v_max: float) -> np.ndarray:
    """The coarse grid's pushes (coarse_step, 2 coarse_step, ..., v_max) [m/s]."""
    step = coarse_step(resolution, v_max)
    return np.arange(1, int(round(v_max / step)) + 1) * step


def _halvings(resolution: float, v_max: float) -> int:
    """Halvings of the coarse bracket down to `resolution`."""
    if not (math.isfinite(resolution) and math.isfinite(v_max) and resolution > 0 and v_max > resolution):
        raise ConfigError(f"need finite 0 < resolution < v_max, got resolution={resolution}, v_max={v_max}")
    return int(math.ceil(math.log2(coarse_step(resolution, v_max) / resolution - 1e-9)))


def _checked_refine_width(refine_width) -> int:
    if isinstance(refine_width, bool) or int(refine_width) != refine_width or refine_width < 1:
        raise ConfigError(f"refine_width must be an integer >= 1, got {refine_width!r}")
    return int(refine_width)


def n_rounds(resolution: float, v_max: float, refine_width: int = 1) -> int:
    """Sequential rounds of batched closed-loop simulations in `max_recoverable_push`: the coarse
    grid, then ceil(halvings / refine_width) refinement rounds."""
    return 1 + -(-_halvings(resolution, v_max) // int(refine_width))


def full_width(resolution: float, v_max: float) -> int:
    """The `refine_width` that refines in a single round (2^width - 1 simulations per direction)."""
    return max(1, _halvings(resolution, v_max))


def recovery_times(directions_deg, magnitudes, params: Params, config: MPCConfig, init: GaitState, *,
                   criteria: recovery.RecoveryCriteria = recovery.RecoveryCriteria(), slots: int | None = None):
    """(recovered (B,), recovery_time_s (B,)) for pushes of given magnitudes [m/s] per direction
    (`slots`: as in `max_recoverable_push`)."""
    mags = np.asarray(magnitudes, dtype=float).reshape(-1)
    if mags.shape != np.shape(np.asarray(directions_deg, dtype=float).reshape(-1)):
        raise ConfigError(f"need one magnitude per direction, got {mags.shape[0]} magnitudes for "
                          f"{np.size(directions_deg)} directions")
    if not np.all(np.isfinite(mags)) or np.any(mags < 0):
        raise ConfigError("push magnitudes must be finite and >= 0")
    trials.slot_count(1, slots)
    bt = _batch_setup(directions_deg, params, config, init, criteria)
    return _times_at(bt, mags, None, slots)


def _times_at(bt: _Batch, mags, want, slots):
    """`recovery_times` on a set-up batch, simulated where `want` (B,) (all if None)."""
    # the padding rows (copies of the last direction) are never simulated
    want = _pad(np.ones(bt.B, bool) if want is None else np.asarray(want, bool), bt.Bp) & (np.arange(bt.Bp) < bt.B)
    rec, rt = _run_trials(bt, _pad(np.asarray(mags, float), bt.Bp)[:, None], want, slots)
    return rec[:bt.B, 0], rt[:bt.B, 0]


# ----------------------------------------------------------------------------------------------
# the main job


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """Everything that determines a sweep's table (its hash names the resumable chunk files).

    Attributes:
        directions_deg: push directions [deg] (90 = +x, 0 = -y).
        methods: timing modes to compare ("variable": the paper; "fixed": Herdt et al. 2010).
        size: "herdt" (T = 0.1 s, N = 16), "fine" (T = 0.05 s, N = 32) or "paper" (T = 0.01 s, N = 150).
        weights: 6 weights a1..a6.
        v_ref: (2,) walking velocity reference [m/s] (the paper's Fig. 12 uses 0.4 m/s forward).
        ds_form: the planner's double-support form (default "hull", the feet's convex hull; see
            `MPCConfig.ds_form`).
        resolution_mps, v_max_mps: search resolution and upper end [m/s].
        window_s, tol_mps, push_step: `RecoveryCriteria`.
        chunk_size: directions per chunk file.
        dtype: "float64" or "float32".
        warm_start: `SolverConfig.warm_start` in every closed loop (same table, fewer iterations;
            part of the key all the same, so chunks are never mixed across the two).
        backend: `SolverConfig.backend`, "ipm" (condensed) or "riccati" (stage-wise, float64
            or float32; the same QPs, much faster at the paper's size). Part of the key unless "ipm".
        refine_width: halvings per refinement round of `max_recoverable_push` (1: bisection, the
            cheapest on a CPU; `full_width`: one round, for a GPU). Widths beyond `full_width` are
            stored as it (the same search). Part of the key unless 1.
        unroll, parallel_scan: the riccati backend's `SolverConfig.unroll` / `parallel_scan` (how
            its stage recursions run: the same solutions up to rounding; parallel_scan True for
            every recursion in parallel, "linear" for the linear ones). Part of the key unless at
            their defaults (1, False).
        block: the riccati backend's `SolverConfig.block` (stages merged into one before each
            solve; must divide the size's horizon N). The same table up to rounding; part of the
            key unless 1.
        slots: closed loops in flight at once per round (`max_recoverable_push`; None: a third of
            the round's trials). The same table up to rounding; part of the key unless None.
    """

    directions_deg: tuple = tuple(float(d) for d in range(0, 181, 10))
    methods: tuple = ("variable", "fixed")
    size: str = "herdt"
    weights: tuple = WEIGHT_SETS["tracking"]
    v_ref: tuple = (0.4, 0.0)
    ds_form: str = "hull"
    resolution_mps: float = 0.01
    v_max_mps: float = 1.5
    window_s: float = 6.0
    tol_mps: float = 0.05
    push_step: int = 4
    chunk_size: int = 64
    dtype: str = "float64"
    warm_start: bool = False
    backend: str = "ipm"
    refine_width: int = 1
    unroll: int = 1
    parallel_scan: bool | str = False
    block: int = 1
    slots: int | None = None

    def __post_init__(self):
        self._normalise()
        if not self.methods:
            raise ConfigError("no methods")
        if len(set(self.methods)) != len(self.methods):
            raise ConfigError(f"methods repeat: {self.methods} (each would be swept, and tabled, twice)")
        for m in self.methods:
            if m not in METHODS:
                raise ConfigError(f"method {m!r} unknown; choose from {sorted(METHODS)}")
        if self.size not in scenarios.SIZES:
            raise ConfigError(f"size {self.size!r} unknown; choose one of {sorted(scenarios.SIZES)}")
        if len(self.weights) != 6 or not all(math.isfinite(w) and w >= 0 for w in self.weights):
            raise ConfigError(f"weights must be 6 finite non-negative numbers, got {self.weights}")
        if len(self.v_ref) != 2 or not all(math.isfinite(v) for v in self.v_ref):
            raise ConfigError(f"v_ref must be 2 finite numbers [m/s], got {self.v_ref}")
        if not self.directions_deg:
            raise ConfigError("no push directions")
        if not all(math.isfinite(d) for d in self.directions_deg):
            raise ConfigError(f"push directions must be finite, got {self.directions_deg}")
        if self.chunk_size < 1:
            raise ConfigError("chunk_size must be >= 1")
        self.criteria()  # validates window_s, tol_mps and push_step
        if self.dtype not in ("float64", "float32"):
            raise ConfigError(f"dtype must be float64 or float32, got {self.dtype!r}")
        if not isinstance(self.warm_start, bool):
            raise ConfigError(f"warm_start must be True or False, got {self.warm_start!r}")
        if self.backend not in ("ipm", "riccati"):
            raise ConfigError(f"backend must be 'ipm' or 'riccati', got {self.backend!r}")
        solver = self.solver()  # validates unroll, parallel_scan and block (riccati only)
        scenarios.SIZES[self.size](solver=solver)  # and block against the size's horizon N
        trials.slot_count(1, self.slots)  # validates it
        object.__setattr__(self, "refine_width", min(_checked_refine_width(self.refine_width),
                                                     full_width(self.resolution_mps, self.v_max_mps)))  # validates both
        for m in self.methods:  # the values of the weights, the limits (before anything is written or compiled)
            validate_params(self.params(), self.config(m))
            recovery.window_samples(self.config(m), self.criteria())  # and the window against T

    def _normalise(self):
        """Numbers as the plain Python types the key hashes: 0 and 0.0, or np.float64(1) and 1.0,
        give the same key (and JSON can store them); an integer field that is not integral, or a
        number field that is not a number, is a ConfigError."""
        def real(name, v):
            if isinstance(v, bool) or not isinstance(v, numbers.Real):
                raise ConfigError(f"{name} must be a number, got {v!r}")
            return float(v)

        def integer(name, v):
            if isinstance(v, bool) or not isinstance(v, numbers.Integral):
                raise ConfigError(f"{name} must be an integer, got {v!r}")
            return int(v)

        def reals(name, v):
            if isinstance(v, (str, bytes)) or not hasattr(v, "__iter__"):
                raise ConfigError(f"{name} must be a sequence of numbers, got {v!r}")
            return tuple(real(name, x) for x in v)

        if isinstance(self.methods, str) or not hasattr(self.methods, "__iter__"):
            raise ConfigError(f"methods must be a sequence of names, got {self.methods!r}")
        norm = {"methods": tuple(self.methods), "directions_deg": reals("directions_deg", self.directions_deg),
                "weights": reals("weights", self.weights), "v_ref": reals("v_ref", self.v_ref),
                **{n: real(n, getattr(self, n)) for n in ("resolution_mps", "v_max_mps", "window_s", "tol_mps")},
                **{n: integer(n, getattr(self, n)) for n in ("push_step", "chunk_size")},
                "slots": None if self.slots is None else integer("slots", self.slots)}
        for name, value in norm.items():
            object.__setattr__(self, name, value)

    def key(self) -> str:
        spec = dataclasses.asdict(self)
        if spec["backend"] == "ipm":
            del spec["backend"]
        for name, default in (("refine_width", 1), ("unroll", 1), ("parallel_scan", False), ("block", 1),
                              ("slots", None)):
            if spec[name] == default:
                del spec[name]
        blob = json.dumps({"spec": spec, "resolved": self._resolved(), "algorithm": ALGORITHM_VERSION}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def _resolved(self) -> dict:
        """What the spec's names stand for: the `Params`, each method's `MPCConfig` and initial state
        (so results computed under other defaults are never reused) and,
        for float32, whether the process runs 64-bit JAX (float32 arrays, but some host-side and
        promoted arithmetic differs: chunks of the two are not mixed)."""
        out = {"params": self.params().to_dict()}
        for m in self.methods:
            config = self.config(m)
            init = self.init(config)
            out[m] = {"config": dataclasses.asdict(config),
                      "init": {f.name: np.asarray(getattr(init, f.name)).tolist() for f in dataclasses.fields(init)}}
        if self.dtype == "float32":
            out["x64"] = bool(jax.config.jax_enable_x64)
        return out

    def solver(self) -> SolverConfig:
        return SolverConfig(backend=self.backend, warm_start=self.warm_start, unroll=self.unroll,
                            parallel_scan=self.parallel_scan, block=self.block)

    def config(self, method: str) -> MPCConfig:
        return scenarios.SIZES[self.size](timing=METHODS[method], ds_form=self.ds_form, objective="walk",
                                          solver=self.solver())

    def params(self) -> Params:
        """The sweep's `Params` (unbatched), in its dtype."""
        p = Params(weights=np.asarray(self.weights, float), v_ref=np.asarray(self.v_ref, float))
        return p.astype(jnp.float32) if self.dtype == "float32" else p

    def criteria(self) -> recovery.RecoveryCriteria:
        return recovery.RecoveryCriteria(window_s=self.window_s, tol_mps=self.tol_mps, push_step=self.push_step)

    def init(self, config: MPCConfig) -> GaitState:
        p = self.params()
        return initial_state(p, config, com_vel=(0.0, 0.0), dtype=jnp.dtype(self.dtype))


class _Progress:
    """Progress bar with an ETA on stderr: the sum of named parts' progress (`set`), thread-safe.
    Work found stored (`skip`: a resumed sweep's finished rounds) fills the bar but not the rate
    the ETA extrapolates, which only the work computed in this run sets."""

    def __init__(self, total: int, stream=sys.stderr):
        self.total, self.t0, self.stream = max(total, 1), time.time(), stream
        self.parts, self.skipped, self.lock = {}, 0.0, threading.Lock()

    @property
    def done(self) -> float:
        return sum(self.parts.values())

    def skip(self, amount: float = 1.0):
        """`amount` of the progress set next was loaded, not computed."""
        with self.lock:
            self.skipped += amount

    def set(self, part, value):
        with self.lock:
            self.parts[part] = value
            done = self.done
            el = time.time() - self.t0
            computed = done - self.skipped
            eta = el / computed * (self.total - done) if computed > 0 else float("nan")
            w = 30
            f = int(w * min(done / self.total, 1.0))
            shown = f"{done:.1f}" if done % 1 else f"{int(done)}"
            self.stream.write(f"\r[{'#' * f}{'.' * (w - f)}] {shown}/{self.total}  elapsed {el:6.1f}s  ETA {eta:6.1f}s")
            self.stream.flush()

    def close(self):
        self.stream.write("\n")


def _read_json(path):
    """The JSON dict stored at `path`, or None (missing, partial, not UTF-8, or not a dict)."""
    try:
        with open(path, encoding="utf-8") as f:
            d = json.load(f)
    except (OSError, ValueError):  # json.JSONDecodeError and UnicodeDecodeError are ValueErrors
        return None
    return d if isinstance(d, dict) else None


def _load_chunk(path, key):
    """The JSON dict stored at `path` if its key is `key`, else None (missing, partial, stale or not
    a chunk at all: computed again)."""
    d = _read_json(path)
    return d if d is not None and d.get("key") == key else None


def _cached_chunk(path, key, compute):
    """The chunk stored at `path` under `key`, or `compute()` written there atomically first (with
    the seconds it took, "elapsed_s")."""
    got = _load_chunk(path, key)
    if got is None:
        t0 = time.time()
        got = {"key": key, **compute()}
        got["elapsed_s"] = time.time() - t0
        atomic_json(path, got)
    return got


def _round_store(out_dir, key, name, c):
    """The `_max_push` rounds memo of chunk c of method `name`: each round's (recovered, recovery
    time) in out_dir/chunks/rounds/{name}_{c:04d}_round{i}.json, written atomically as soon as the
    round is done, under the sweep's key and a hash of the round's pushes, and reused when both
    match. So a chunk interrupted between rounds resumes at its next round: on a GPU a paper-size
    chunk takes several rounds of ~600 closed-loop samples each (~0.16 s a sample on an H100), longer
    than one job may run. Its reference runs are stored too (`_reference_store`)."""
    def cached(i, mags, want, compute):
        path = os.path.join(out_dir, "chunks", "rounds", f"{name}_{c:04d}_round{i}.json")
        w = np.ones(mags.shape[0], bool) if want is None else np.asarray(want, bool)
        tag = hashlib.sha256(np.ascontiguousarray(mags, np.float64).tobytes() + w.tobytes()).hexdigest()
        got = _load_chunk(path, key)
        if got is not None and got.get("pushes") == tag:
            return (np.asarray(got["recovered"], bool).reshape(mags.shape),
                    _floats(got["recovery_time_s"]).reshape(mags.shape))
        t0 = time.time()
        rec, rt = compute()
        atomic_json(path, {"key": key, "pushes": tag, "recovered": _jsonable(rec.reshape(-1)),
                           "recovery_time_s": _jsonable(rt.reshape(-1)), "elapsed_s": time.time() - t0})
        return rec, rt

    return cached


def _skipping(rounds, bar):
    """The rounds memo `rounds` (`_round_store`), telling the progress bar (if any) of each round it
    loads instead of computing (one unit of progress, `_Progress.skip`)."""
    def cached(i, mags, want, compute):
        ran = []
        out = rounds(i, mags, want, lambda: ran.append(True) or compute())
        if bar is not None and not ran:
            bar.skip()
        return out

    return cached


def _reference_store(out_dir, key, name, c):
    """The `_batch_setup` references memo of chunk c of method `name`: the `trials.Pool` and
    `_at_push` of its unpushed reference runs in out_dir/chunks/rounds/{name}_{c:04d}_reference.npz,
    written atomically once computed, under the sweep's key, and reused when the key and every
    array's shape and dtype match. So a resumed chunk does not simulate them again (on an H100 the
    paper-size reference run, 851 samples in a row, takes ~140 s of each resumed job)."""
    path = os.path.join(out_dir, "chunks", "rounds", f"{name}_{c:04d}_reference.npz")

    def cached(compute, shapes, sharding):
        try:
            with np.load(path) as f:
                if str(f["key"]) == key:
                    like, treedef = jax.tree_util.tree_flatten(shapes())
                    got = [f[f"pool_{i}"] for i in range(len(like))]
                    if all(g.shape == l.shape and g.dtype == l.dtype for g, l in zip(got, like)):
                        return (treedef.unflatten([jax.device_put(g, sharding) for g in got]),
                                {k: f[f"at_{k}"] for k in _AT_PUSH_KEYS})
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
            pass  # missing, partial or stale: computed again
        t0 = time.time()
        pool, at_push = compute()
        arrays = {f"pool_{i}": np.asarray(a) for i, a in enumerate(jax.tree_util.tree_leaves(pool))}
        elapsed = np.array(time.time() - t0)
        atomic_write(path, lambda f: np.savez(f, key=np.array(key), elapsed_s=elapsed, **arrays,
                                              **{f"at_{k}": at_push[k] for k in _AT_PUSH_KEYS}), "wb")
        return pool, at_push

    return cached


def _jsonable(a):
    """A 1-D array as a JSON list: bools, or floats with inf, -inf and NaN as the strings "inf",
    "-inf" and "nan" (JSON has no such numbers), which `_floats` reads back as they were."""
    a = np.asarray(a)
    return a.tolist() if a.dtype == bool else json_safe(a.astype(float).tolist())


def _floats(lst):
    return np.array([float(x) for x in lst], dtype=float)


_BOOL_KEYS = ("saturated", "reference_ok", "recovers_above_max")
_RESULT_KEYS = ("max_push_mps", "recovery_time_s", "capture_limit_mps", "timing_limit_mps") + _BOOL_KEYS


def stored_compute_s(out_dir: str, key: str) -> float:
    """Seconds spent computing the stored parts of the sweep `key` in out_dir: every search round,
    reference run and common-push run, summed over the processes and invocations that computed them
    (work lost to an interruption is not in it). For a sweep spread over several jobs this is what
    an uninterrupted single-process run would have spent in them; `sweep.json`'s wall_time_s is the
    last invocation's alone."""
    total = 0.0
    rounds = os.path.join(out_dir, "chunks", "rounds")
    for name in sorted(os.listdir(rounds)):
        path = os.path.join(rounds, name)
        if name.endswith(".json"):
            got = _load_chunk(path, key)
            total += float(got.get("elapsed_s", 0.0)) if got else 0.0
        elif name.endswith("_reference.npz"):
            try:
                with np.load(path) as f:
                    total += float(f["elapsed_s"]) if str(f["key"]) == key else 0.0
            except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
                pass
    chunks = os.path.join(out_dir, "chunks")
    for name in sorted(os.listdir(chunks)):
        if name.startswith("common_") and name.endswith(".json"):
            got = _load_chunk(os.path.join(chunks, name), key)
            total += float(got.get("elapsed_s", 0.0)) if got else 0.0
    return total


def _foreign_sweep(out_dir: str, key: str):
    """(key, path) of a file in out_dir that belongs to a sweep other than `key` (sweep.json, a chunk
    or a round), or None. Chunk names carry no key, so another sweep would overwrite them."""
    paths = [os.path.join(out_dir, "sweep.json")]
    for sub in ("chunks", os.path.join("chunks", "rounds")):
        d = os.path.join(out_dir, sub)
        paths += [os.path.join(d, n) for n in sorted(os.listdir(d)) if n.endswith(".json")] if os.path.isdir(d) else []
    for path in paths:
        other = (_read_json(path) or {}).get("key")  # missing, partial or not ours: nothing to protect
        if isinstance(other, str) and other != key:
            return other, path
    rounds = os.path.join(out_dir, "chunks", "rounds")
    for name in sorted(os.listdir(rounds)) if os.path.isdir(rounds) else ():
        if name.endswith("_reference.npz"):  # a chunk's reference runs (`_reference_store`)
            other = _npz_key(os.path.join(rounds, name))
            if other is not None and other != key:
                return other, os.path.join(rounds, name)
    return None


def _npz_key(path):
    """The `key` stored in the .npz file at `path`, or None (missing, partial or not ours)."""
    try:
        with np.load(path) as f:
            return str(f["key"])
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
        return None


def check_run(process_index: int | None, process_count: int | None, concurrent: bool) -> tuple[int, int]:
    """`run_sweep`'s process place (index, count) and concurrency, validated (`ConfigError`)."""
    index = jax.process_index() if process_index is None else int(process_index)
    count = jax.process_count() if process_count is None else int(process_count)
    if not (count >= 1 and 0 <= index < count):
        raise ConfigError(f"need 0 <= process_index < process_count, got {index} of {count}")
    if concurrent and jax.default_backend() == "cpu":
        raise ConfigError("concurrent methods need a GPU (or TPU): on the CPU two executions at once can "
                          "wedge XLA's thread pool")
    return index, count


def run_sweep(spec: SweepSpec, out_dir: str, *, progress: bool = True, process_index: int | None = None,
              process_count: int | None = None, wait_s: float = 24 * 3600.0, poll_s: float = 2.0,
              concurrent: bool = False):
    """Run (or resume) the sweep and write sweep.csv, sweep.json and the plots into out_dir.

    The directions are split into chunks of `spec.chunk_size`; each chunk is computed for every
    method (maximum push), then at the chunk's common push (the smallest maximum over the methods,
    for Fig. 12c's recovery times), and stored as JSON files in `out_dir/chunks/` as soon as it is
    done; each round of a chunk's search is stored in `out_dir/chunks/rounds/` as soon as it is
    done (`_round_store`), and so are its reference runs (`_reference_store`), so a resumed chunk
    starts at its first unfinished round without simulating its references again. Several
    processes (e.g. one per host after `jax.distributed.initialize`, all writing to one shared
    `out_dir`) split the chunks: process i computes the chunks c with c % count == i,
    each on its own local devices. Process 0 then waits for the others' chunk files (polling every
    `poll_s` seconds, for at most `wait_s` seconds, after which it computes whatever is still
    missing itself) and writes the table; the result equals a single-process run.

    Args:
        process_index, process_count: this process's place among the processes sharing the sweep
            (default `jax.process_index()`, `jax.process_count()`: 0 and 1 unless JAX's distributed
            runtime is initialised).
        concurrent: run the methods of a chunk at once, one thread each, on the same devices. The
            same table (each method computes what it would alone); for a GPU, where a paper-size closed
            loop is bound by the latency of its sequential stage recursions and leaves the device
            mostly idle, so two methods' kernels can share it. Not part of the key. Refused on the
            CPU: there two executions at once can wedge XLA's CPU thread pool (measured: twice in
            three tries, both threads waiting on their results forever), and they would share its
            cores anyway.

    Returns:
        The table rows (list of dicts), one per method and direction, on process 0; None elsewhere.
    """
    t0 = time.time()
    index, count = check_run(process_index, process_count, concurrent)
    if spec.dtype == "float64" and not jax.config.jax_enable_x64:
        raise ConfigError("a float64 sweep needs 64-bit JAX: call jax.config.update('jax_enable_x64', True) "
                          "first (the flexjax CLI does), or use dtype='float32'")
    key = spec.key()
    foreign = _foreign_sweep(out_dir, key)
    if foreign is not None:
        raise ConfigError(f"{out_dir} holds another sweep's results (key {foreign[0]}, in {foreign[1]}), which this "
                          f"sweep (key {key}) would overwrite: give it another output folder, or delete that one")
    os.makedirs(os.path.join(out_dir, "chunks", "rounds"), exist_ok=True)
    dirs = np.asarray(spec.directions_deg, float)
    chunks = [dirs[i : i + spec.chunk_size] for i in range(0, len(dirs), spec.chunk_size)]
    n_iter = n_rounds(spec.resolution_mps, spec.v_max_mps, spec.refine_width)
    path = lambda name, c: os.path.join(out_dir, "chunks", f"{name}_{c:04d}.json")
    names = [*spec.methods, *(f"common_{m}" for m in spec.methods)]
    stored = lambda c: all(_load_chunk(path(nm, c), key) is not None for nm in names)
    mine = [c for c in range(len(chunks)) if c % count == index]
    todo = sum(1 for m in spec.methods for c in mine if _load_chunk(path(m, c), key) is None)
    bar = _Progress(todo * n_iter + len(spec.methods) * len(mine)) if progress else None
    params = spec.params()
    methods = {m: (spec.config(m), spec.init(spec.config(m))) for m in spec.methods}
    each = _in_threads if concurrent else (lambda f, ms: [f(m) for m in ms])

    def chunk(c):
        """(max-push parts per method, common-push parts per method) of chunk c, computed or loaded."""
        d = chunks[c]
        batches = {}  # each method's directions set up once (reference runs), only if something is computed

        def batch(m):
            if m not in batches:
                cfg, init = methods[m]
                batches[m] = _batch_setup(d, params, cfg, init, spec.criteria(),
                                          references=_reference_store(out_dir, key, m, c))
            return batches[m]

        def first_of(m):  # the method's maximum pushes (Fig. 12b)
            def compute():
                cb = (lambda i, tot: bar.set((c, m), i)) if bar else None
                r = _max_push(batch(m), spec.resolution_mps, spec.v_max_mps, spec.refine_width, spec.slots, cb,
                              rounds=_skipping(_round_store(out_dir, key, m, c), bar))
                if bar:
                    bar.set((c, m), n_iter)
                return {"method": m, "chunk": c, "directions_deg": d.tolist(), "process": index,
                        **{k: _jsonable(v) for k, v in r.items()}}

            return _cached_chunk(path(m, c), key, compute)

        first = dict(zip(methods, each(first_of, methods)))
        # recovery time of every method at the common recoverable push (Fig. 12c)
        common = np.min(np.stack([_floats(first[m]["max_push_mps"]) for m in spec.methods]), axis=0)

        def second_of(m):
            def compute():
                # where this method's maximum is the common push, its recovery time there is known
                # from the search (the same trial); only the other directions are simulated
                own = ((_floats(first[m]["max_push_mps"]) == common) & (common > 0)
                       & np.asarray(first[m]["reference_ok"], bool))
                rec, rt = np.ones(len(d), bool), _floats(first[m]["recovery_time_s"])
                if not own.all():
                    r, t = _times_at(batch(m), common, ~own, spec.slots)
                    rec[~own], rt[~own] = r[~own], t[~own]
                return {"recovered": _jsonable(rec), "recovery_time_s": _jsonable(rt)}

            ran = []
            got = _cached_chunk(path(f"common_{m}", c), key, lambda: ran.append(True) or compute())
            if bar and c in mine:
                if not ran:
                    bar.skip()
                bar.set((c, "common", m), 1)
            return got

        second = dict(zip(methods, each(second_of, methods)))
        return first, second, common

    parts = {c: chunk(c) for c in mine}
    if bar:
        bar.close()
        bar = None  # chunks process 0 must compute for a process that never delivered: no bar
    if index != 0:
        return None
    others = [c for c in range(len(chunks)) if c not in parts]
    deadline = time.time() + wait_s
    while others and not all(stored(c) for c in others) and time.time() < deadline:
        time.sleep(poll_s)
    parts.update({c: chunk(c) for c in others})  # loads the others' chunks; computes any still missing
    parts = [parts[c] for c in range(len(chunks))]
    results = {m: {k: np.concatenate([_floats(p[0][m][k]) if k not in _BOOL_KEYS else np.asarray(p[0][m][k])
                                      for p in parts]) for k in _RESULT_KEYS} for m in spec.methods}
    for m in spec.methods:
        results[m]["recovery_time_common_s"] = np.concatenate([_floats(p[1][m]["recovery_time_s"]) for p in parts])
        results[m]["recovered_common"] = np.concatenate([np.asarray(p[1][m]["recovered"], bool) for p in parts])
    common = np.concatenate([p[2] for p in parts])
    rows = []
    for m in spec.methods:
        r = results[m]
        for i, d in enumerate(dirs):
            lim, own = float(r["capture_limit_mps"][i]), float(r["timing_limit_mps"][i])
            rows.append({
                "method": m, "direction_deg": float(d), "max_push_mps": float(r["max_push_mps"][i]),
                "recovery_time_s": float(r["recovery_time_s"][i]),
                "recovery_time_common_s": float(r["recovery_time_common_s"][i]),
                "common_push_mps": float(common[i]), "recovered_at_common": bool(r["recovered_common"][i]),
                "capture_limit_mps": lim,
                "fraction_of_limit": float(r["max_push_mps"][i]) / lim if lim > 0 else float("nan"),
                "timing_limit_mps": own,
                "fraction_of_timing_limit": float(r["max_push_mps"][i]) / own if own > 0 else float("nan"),
                "saturated": bool(r["saturated"][i]), "reference_ok": bool(r["reference_ok"][i]),
                "recovers_above_max": bool(r["recovers_above_max"][i]),
                "size": spec.size, "T_s": spec.config(m).T, "N": spec.config(m).N, "M": spec.config(m).M,
                "ds_form": spec.ds_form, "weights": " ".join(f"{w:g}" for w in spec.weights),
                "v_ref_x_mps": spec.v_ref[0], "v_ref_y_mps": spec.v_ref[1],
                "resolution_mps": spec.resolution_mps, "v_max_mps": spec.v_max_mps, "window_s": spec.window_s,
                "tol_mps": spec.tol_mps, "push_step": spec.push_step, "dtype": spec.dtype, "backend": spec.backend,
            })
    write_table(rows, out_dir)
    from flexjax import plots
    from flexjax.bench import device_info

    env = device_info()
    png = plots.plot_sweep(rows, out_dir)
    area = {m: _polar_area([r for r in rows if r["method"] == m]) for m in spec.methods}
    meta = {
        "spec": dataclasses.asdict(spec), "key": key, "wall_time_s": time.time() - t0,
        "stored_compute_s": stored_compute_s(out_dir, key), "processes": count,
        "versions": {k: v for k, v in env.items() if k.endswith("_version") or k == "python"},
        "host": {k: env[k] for k in ("host_platform", "host_cpu_count", "host_node")},
        "devices": [str(d) for d in jax.devices()], "platform": jax.default_backend(),
        "recoverable_area_m2ps2": area, "plots": [os.path.basename(p) for p in png],  # in out_dir (it may move)
    }
    if "variable" in area and "fixed" in area and area["fixed"] > 0:
        meta["area_ratio_variable_over_fixed"] = area["variable"] / area["fixed"]
    atomic_json(os.path.join(out_dir, "sweep.json"), meta, indent=2, default=str)
    return rows


def _in_threads(f, items) -> list:
    """[f(x) for x in items], each call in a thread of its own; the first exception is raised
    once all have ended. Daemon threads, joined in short waits: Ctrl-C stops the process at once
    (every file is written atomically, so nothing finished is lost)."""
    out, errors = [None] * len(items), [None] * len(items)

    def run(i, x):
        try:
            out[i] = f(x)
        except BaseException as e:  # noqa: BLE001  (re-raised in the calling thread)
            errors[i] = e

    threads = [threading.Thread(target=run, args=(i, x), daemon=True, name=f"sweep-{x}") for i, x in enumerate(items)]
    for t in threads:
        t.start()
    for t in threads:
        while t.is_alive():
            t.join(0.5)
    for e in errors:
        if e is not None:
            raise e
    return out


def _polar_area(rows) -> float:
    """Area of the recoverable region in the push-velocity plane over the swept directions [m^2/s^2]."""
    rs = sorted(rows, key=lambda r: r["direction_deg"])
    th = np.deg2rad([r["direction_deg"] for r in rs])
    v = np.array([r["max_push_mps"] for r in rs])
    if len(th) < 2:
        return 0.0
    return float(np.sum(0.5 * 0.5 * (v[1:] ** 2 + v[:-1] ** 2) * np.diff(th)))


def write_table(rows: list, out_dir: str) -> str:
    """Write the rows (dicts of one sweep direction and method each) to out_dir/sweep.csv
    atomically, floats to 6 significant digits; returns the path."""
    path = os.path.join(out_dir, "sweep.csv")

    def write(f):
        w = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})

    atomic_write(path, write, newline="")
    return path
