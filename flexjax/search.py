"""The batched coarse-to-fine search for the maximum recoverable push per direction.

`max_recoverable_push` runs it for a batch of push directions (and optionally a batch of `Params`,
e.g. weight settings, of the same length) on one method (a static `MPCConfig`): a coarse grid of
pushes for every direction at once, then rounds of halvings inside each direction's first failing
interval (`flexjax.recovery` decides each trial, `flexjax.trials` runs them in slots). Batches are
sharded over all local devices (`jax.sharding`, 1-D mesh over the batch axis). `flexjax.sweep` is
the job around it (chunks, resume, table).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from flexjax import capture, recovery, trials
from flexjax.config import MPCConfig, Params, broadcast_params, params_batch_shape, validate_params
from flexjax.exceptions import ConfigError
from flexjax.gait import GaitState, validate_state
from flexjax.closed_loop import Trajectory
from flexjax.plants import LIPPlant


@dataclasses.dataclass(frozen=True)
class MaxPush:
    """The largest recoverable push of B directions (`max_recoverable_push`; numpy arrays (B,)).

    Attributes:
        max_push_mps: the largest push recovered contiguously from zero [m/s].
        recovery_time_s: the recovery time at max_push_mps [s] (inf where none).
        capture_limit_mps: the capturability limit (`flexjax.capture`) of any controller with these
            step limits that alternates its feet [m/s].
        timing_limit_mps: the same for the method's step decisions [m/s]: for fixed timing (every step
            t_step) the bound no controller that keeps its step times can beat; with the swing choice
            that of either foot stepping; otherwise capture_limit_mps.
        saturated: recovered even at v_max.
        reference_ok: the unpushed run itself passed the tests of recovery up to the window's end,
            and its samples held the window (where false, nothing is recovered).
        recovers_above_max: some larger coarse-grid push was recovered again (the recoverable set
            is not an interval).
    """

    max_push_mps: np.ndarray
    recovery_time_s: np.ndarray
    capture_limit_mps: np.ndarray
    timing_limit_mps: np.ndarray
    saturated: np.ndarray
    reference_ok: np.ndarray
    recovers_above_max: np.ndarray


#: `MaxPush`'s fields (the names of the sweep's stored chunks); the last three are bools.
RESULT_KEYS = tuple(f.name for f in dataclasses.fields(MaxPush))
BOOL_KEYS = RESULT_KEYS[-3:]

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
class Batch:
    """One method's directions, validated and set up once: B directions padded to Bp rows (a
    multiple of the local device count), their `trials.TrialSpec`, params (Bp, ...), what the
    search needs of the unpushed reference runs (`AtPush`) and the `trials.Pool` their push
    trials start from, the device mesh, push directions e (Bp, 2) and the float dtype."""

    dirs: np.ndarray
    B: int
    Bp: int
    spec: trials.TrialSpec
    params: Params
    at_push: "AtPush"
    pool: trials.Pool
    mesh: Mesh
    e: np.ndarray
    dtype: object
    reference_runs: Trajectory | None = None  # (Bp, K, ...), kept only where asked for (`flexjax replay`)


def _references(init: GaitState, pb: Params, spec: trials.TrialSpec, keep_runs: bool = False):
    """The unpushed reference runs of params rows pb (R, ...): (`trials.Pool`, `AtPush`), and
    with `keep_runs` the runs themselves (`Trajectory` (R, K, ...)) third."""
    refs, pool = trials.references(init, pb, spec)
    out = pool, _at_push(refs, np.asarray(pool.i0), pb, spec)
    return out + (refs,) if keep_runs else out


@dataclasses.dataclass(frozen=True)
class AtPush:
    """What the search needs of R unpushed reference runs (numpy): the capture point, stance and other
    foot at the push sample [m] ((R, 2) each), and `ok` (R,): up to the end of the window after the
    push the run passed every test its pushed runs must pass (`recovery.sample_failed`: every solve
    succeeded, the CoP was never saturated, the capture point stayed viable), it reached the push
    step, and its K samples hold the whole window (`recovery.window_complete`). Where it is false
    nothing counts as recovered."""

    capture_point: np.ndarray
    stance: np.ndarray
    other: np.ndarray
    ok: np.ndarray

    def repeat_first(self, n: int) -> "AtPush":
        """The first run's values for n rows."""
        return AtPush(**{f.name: np.repeat(np.asarray(getattr(self, f.name))[:1], n, 0)
                         for f in dataclasses.fields(self)})


def _at_push(refs, i0, params: Params, spec: trials.TrialSpec) -> AtPush:
    """The `AtPush` of the reference runs `refs` (R, K, ...) of params rows (R, ...) with push
    samples i0 (R,)."""
    K = spec.K
    rows = np.arange(i0.shape[0])
    take = lambda a: np.asarray(a)[rows, np.minimum(i0, K - 1)]
    p = jax.tree_util.tree_map(np.asarray, params)
    whole = recovery.window_complete(i0, K, p, spec.config, spec.crit, np)
    i_end, _ = recovery.window_end(i0, K, p, spec.config, spec.crit, np)
    failed = (np.asarray(recovery.sample_failed(refs.status, refs.cop_violation, refs.fallen))
              & (np.arange(K)[None, :] <= np.reshape(i_end, (-1, 1))))
    return AtPush(capture_point=take(refs.capture_point), stance=take(refs.stance), other=take(refs.other),
                  ok=~failed.any(axis=1) & whole)


def capture_limits(directions_deg, at_push: AtPush, params: Params, T: float, timing: str = "variable",
                   t_elapsed: float = 0.0, swing_choice: bool = False) -> np.ndarray:
    """(R,) capturability limit [m/s] (`flexjax.capture.capture_limit`) of R pushes along
    directions_deg (R,) [deg], each t_elapsed [s] after its step starts (the trials' push:
    `RecoveryCriteria.push_at_s`) from its reference run's state at the push sample (`AtPush`) with
    params rows (R, ...), for the loop's period T [s] (`capture.sampled`: its double support) and step
    timing ("variable": steps as soon as t_step_min, the limit of any controller that alternates its
    feet; "fixed": every step t_step, the limit of a controller that keeps its step times). With
    `swing_choice` (a controller that may step with either foot while both are on the ground,
    `MPCConfig.swing_choice`), a push inside the double support has the larger of the two feet's
    limits: the union of their viable regions, either foot standing."""
    xi, stance, other = (np.asarray(a) for a in (at_push.capture_point, at_push.stance, at_push.other))
    p = jax.tree_util.tree_map(np.asarray, params)

    def one(d, x, s, o, pr):
        lim = capture.sampled(pr, T, timing)
        side = jnp.where(o[1] >= s[1], 1.0, -1.0)
        v = capture.capture_limit(d[None], x - s, o - s, side, lim, t_elapsed)[0]
        if swing_choice:
            v_other = capture.capture_limit(d[None], x - o, s - o, -side, lim, t_elapsed)[0]
            v = jnp.where(t_elapsed < lim.t_double - 1e-9 * T, jnp.maximum(v, v_other), v)
        return v

    return np.asarray(jax.vmap(one)(np.asarray(directions_deg, float), xi, stance, other, p))


def limits(bt: Batch) -> tuple[np.ndarray, np.ndarray]:
    """(Bp,) capture limit and (Bp,) limit of the batch's own step decisions (`capture_limits`) of a
    set-up batch, for its push time within the step; for every timing but "fixed" (which keeps its
    step times) and the swing choice (which need not alternate its feet) they are the same, computed once."""
    config = bt.spec.config
    args = (_pad(bt.dirs, bt.Bp), bt.at_push, bt.params, config.T)
    t_elapsed = recovery.push_sample(config, bt.spec.crit) * config.T
    limit = capture_limits(*args, t_elapsed=t_elapsed)
    if config.timing == "fixed":
        return limit, capture_limits(*args, "fixed", t_elapsed)
    if config.swing_choice:
        return limit, capture_limits(*args, t_elapsed=t_elapsed, swing_choice=True)
    return limit, limit


def batch_setup(directions_deg, params: Params, config: MPCConfig, init: GaitState,
                 criteria: recovery.RecoveryCriteria, references=None, keep_reference_runs: bool = False,
                 plant=LIPPlant()) -> Batch:
    """Validated, sharded batch of one instance per direction, and its unpushed reference runs
    (`references(compute, shapes, sharding)`: optional memo of `_references`, `flexjax.chunk_store.reference_store`;
    `shapes()` gives the `Pool`'s shapes without simulating, `sharding` the batch axis's). With
    `keep_reference_runs` (no memo then) the runs' trajectories are kept in `Batch.reference_runs`.
    `plant`: the closed loop's static plant (default the exact LIP)."""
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
    recovery.push_sample(config, criteria, float(np.min(np.asarray(params.t_step))))  # validates it
    spec = trials.TrialSpec(config, criteria, recovery.n_samples(t_step, config, criteria),
                            segment=max(1, int(round(SEGMENT_S / config.T))), plant=plant)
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
                                   lambda: jax.eval_shape(_reference_pool, init, pb, spec),
                                   NamedSharding(mesh, PartitionSpec("batch")))
    return Batch(dirs, B, Bp, spec, pb, at_push, pool, mesh, np.asarray(capture.push_direction(_pad(dirs, Bp))),
                  jnp.asarray(init.com).dtype, runs)


def on_plant(bt: Batch, plant) -> Batch:
    """The batch `bt` with its trials run on another plant (static) from the same states: every
    trial starts from the planner state, feet and measured CoM state of `bt`'s unpushed run at the
    push sample (`trials.continued`), and is judged against that run continued on `plant`. The
    capture limits of the two batches are therefore the same, and their maximum recoverable pushes
    compare the plants alone. `bt` must keep its reference runs (`batch_setup(...,
    keep_reference_runs=True)`)."""
    if bt.reference_runs is None:
        raise ValueError("on_plant needs the batch's reference runs: set it up with keep_reference_runs=True")
    spec = dataclasses.replace(bt.spec, plant=plant)
    runs, pool = trials.continued(bt.pool, bt.reference_runs, bt.spec.plant, spec)
    return dataclasses.replace(bt, spec=spec, pool=pool, at_push=_at_push(runs, np.asarray(pool.i0), bt.params, spec),
                               reference_runs=runs)


def _reference_pool(init, pb, spec):
    """The `trials.Pool` of `trials.references` (under `jax.eval_shape`: what a stored pool must match)."""
    return trials.references(init, pb, spec)[1]


def max_recoverable_push(directions_deg, params: Params, config: MPCConfig, init: GaitState, *,
                         criteria: recovery.RecoveryCriteria = recovery.RecoveryCriteria(),
                         resolution: float = 0.01, v_max: float = 1.5, refine_width: int = 1,
                         slots: int | None = None, progress=None, plant=LIPPlant()) -> MaxPush:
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
        criteria: `RecoveryCriteria` (window, tolerance, the push's step and time within it).
        resolution: resolution of the result [m/s]; v_max: upper end of the search [m/s].
        refine_width: halvings per refinement round (>= 1; 1: bisection).
        slots: closed loops in flight at once in a round (`trials.slot_count`; default a third of
            the round's trials). Each trial runs from its direction's push sample until it fails or
            its window ends, and its slot then takes the next trial (`flexjax.trials`); the result
            does not depend on it beyond rounding.
        progress: optional callable(done_rounds, total_rounds) (`n_rounds`), also within a round
            (done_rounds fractional: the share of the round's trials finished).
        plant: the closed loop's static plant (default the exact LIP; `sims.plant.BipedPlant` for the
            MJX biped).

    Returns:
        `MaxPush` of numpy arrays (B,).
    """
    _halvings(resolution, v_max)  # validates them before any compilation
    refine_width = checked_refine_width(refine_width)
    trials.slot_count(1, slots)
    bt = batch_setup(directions_deg, params, config, init, criteria, plant=plant)
    return search_batch(bt, resolution, v_max, refine_width, slots, progress)


def search_batch(bt: Batch, resolution, v_max, refine_width, slots, progress, rounds=None) -> MaxPush:
    """`max_recoverable_push` on a set-up batch. `rounds`: optional memo of the search's rounds,
    rounds(i, mags, want, compute) -> (recovered, recovery time) of round i (0: the coarse grid),
    `compute()` where it has none (`flexjax.chunk_store.round_store`)."""
    n_halvings = _halvings(resolution, v_max)
    B, Bp = bt.B, bt.Bp
    # capture limit from the unpushed state at the push
    ref_ok = bt.at_push.ok
    limit, timing_limit = limits(bt)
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
    return MaxPush(max_push_mps=np.round(lo[:B], 12), recovery_time_s=rt_lo[:B], capture_limit_mps=limit[:B],
                   timing_limit_mps=timing_limit[:B], saturated=saturated[:B], reference_ok=ref_ok[:B],
                   recovers_above_max=above[:B])


def push_velocities(bt: Batch, mags) -> np.ndarray:
    """(Bp, G, 2) push velocity changes [m/s], in the batch's dtype, of pushes mags (Bp, G) [m/s]
    along each row's direction (rounded once, from float64 magnitudes)."""
    return (bt.e[:, None, :] * np.asarray(mags, float)[..., None]).astype(bt.dtype)


def _run_trials(bt: Batch, mags, want, slots, progress=None):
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


def checked_refine_width(refine_width) -> int:
    """`refine_width` as an int >= 1, or a ConfigError."""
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
    bt = batch_setup(directions_deg, params, config, init, criteria)
    return times_at(bt, mags, None, slots)


def times_at(bt: Batch, mags, want, slots):
    """`recovery_times` on a set-up batch, simulated where `want` (B,) (all if None)."""
    # the padding rows (copies of the last direction) are never simulated
    want = _pad(np.ones(bt.B, bool) if want is None else np.asarray(want, bool), bt.Bp) & (np.arange(bt.Bp) < bt.B)
    rec, rt = _run_trials(bt, _pad(np.asarray(mags, float), bt.Bp)[:, None], want, slots)
    return rec[:bt.B, 0], rt[:bt.B, 0]

