"""Batched push trials that stop as soon as they fail, and hand their batch slot to the next trial.

A robustness search (`flexjax.search.max_recoverable_push`) simulates many pushed closed loops that
share their unpushed reference runs: every trial of a reference row walks the same way until the
push. So

* the samples before the push are simulated once per reference row (`references`, which also keeps
  the loop's state at the push sample), not once per trial: each trial starts from that state;
* a trial is decided "not recovered" at its first failed sample inside the window (a failed solve,
  a saturated CoP or a fall: `recovery.sample_failed`, sticky), so it stops there; only trials
  that stay up run to the end of their window;
* the batch has a fixed number of slots (one compilation), and a slot whose trial has finished
  takes the next trial waiting (continuous batching), every `TrialSpec.segment` samples.

The verdicts are those of `recovery.assess` on the full run from the initial state (`simulate`,
then `assess`): the same closed loop, the same samples of the window, the same velocity test,
up to the rounding of a batch of another size (tested in tests/test_trials.py).

Most trials of a search fail within a second of the push, so this simulates a fraction of the
samples that running every trial to the end would (the sweep's wall times in the README).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from flexjax import recovery
from flexjax.config import MPCConfig, Params
from flexjax.exceptions import ConfigError
from flexjax.gait import GaitState
from flexjax.plants import LIPPlant
from flexjax.closed_loop import LoopState, Push, Trajectory, loop_init, loop_step, push_due


@jax.tree_util.register_static
@dataclasses.dataclass(frozen=True)
class TrialSpec:
    """Static settings of a batch of push trials.

    Attributes:
        config: the method's `MPCConfig`. crit: `recovery.RecoveryCriteria`.
        K: samples of a full run (`recovery.n_samples`). segment: samples per device call between
            two refills of the slots (>= 1). plant: static plant (default: exact LIP).
    """

    config: MPCConfig
    crit: recovery.RecoveryCriteria
    K: int
    segment: int = 1
    plant: object = LIPPlant()


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Pool:
    """Per reference row r (R rows): where its trials start and what they are compared with.

    Attributes:
        start: `LoopState` (R, ...) at the start of the push sample of the unpushed run.
        params: `Params` (R, ...). ref_vel: (R, K, 2) the unpushed run's CoM velocity [m/s].
        i0: (R,) int32 push sample (K: the unpushed run never reached the push step).
    """

    start: LoopState
    params: Params
    ref_vel: jax.Array
    i0: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Slots:
    """B trials in flight: loop state, their row's data, push dv (B, 2), next sample i (B,),
    push sample i0 (B,), reference row (B,), CoM velocity record vel (B, K, 2), failed (B,)."""

    loop: LoopState
    params: Params
    dv: jax.Array
    i: jax.Array
    i0: jax.Array
    row: jax.Array
    vel: jax.Array
    failed: jax.Array

    def replace(self, **kw) -> "Slots":
        return dataclasses.replace(self, **kw)


def _reference(init: GaitState, params: Params, spec: TrialSpec):
    marker = recovery.push_of(jnp.zeros((2,), init.com.dtype), spec.config, spec.crit)
    none = Push.none(init.com.dtype)

    def body(carry, i):
        s, start, found = carry
        due = push_due(s, marker) & ~found
        start = jax.tree_util.tree_map(lambda a, b: jnp.where(due, a, b), s, start)
        s, rec = loop_step(s, i, params, spec.config, none, spec.plant)
        return (s, start, found | due), rec

    s0 = loop_init(init, spec.config, spec.plant)
    (_, start, _), rec = jax.lax.scan(body, (s0, s0, jnp.asarray(False)), jnp.arange(spec.K))
    tr = Trajectory(**rec)
    i0 = recovery.push_index(tr, marker.step, marker.k).astype(jnp.int32)
    return tr, Pool(start=start, params=params, ref_vel=tr.com_vel, i0=i0)


@jax.jit
def references(init: GaitState, params: Params, spec: TrialSpec):
    """Unpushed runs of R parameter rows from one initial state, and the `Pool` their trials start from.

    Args:
        init: unbatched initial `GaitState`. params: `Params` with every leaf batched (R, ...).
        spec: static `TrialSpec`.

    Returns:
        (`Trajectory` (R, K, ...) of the unpushed runs (as `simulate` with no push), `Pool` (R rows)).
    """
    return jax.vmap(_reference, in_axes=(None, 0, None))(init, params, spec)


def _continued(start: LoopState, params: Params, i0, run: Trajectory, source, spec: TrialSpec):
    com, vel = source.measure(start.plant)
    gait = start.gait.replace(com=com, com_vel=vel)
    s0 = start.replace(gait=gait, plant=spec.plant.init(gait))
    none = Push.none(com.dtype)

    def body(s, i):
        s_next, rec = loop_step(s, i, params, spec.config, none, spec.plant)
        return jax.tree_util.tree_map(lambda a, b: jnp.where(i >= i0, a, b), s_next, s), rec

    _, rec = jax.lax.scan(body, s0, jnp.arange(spec.K))
    after = jnp.arange(spec.K) >= i0
    tr = jax.tree_util.tree_map(lambda a, b: jnp.where(after.reshape((-1,) + (1,) * (a.ndim - 1)), a, b),
                                Trajectory(**rec), run)
    return tr, Pool(start=s0, params=params, ref_vel=tr.com_vel, i0=i0)


@functools.partial(jax.jit, static_argnums=(2,))
def continued(pool: Pool, runs: Trajectory, source, spec: TrialSpec):
    """The trials of `pool` moved to another plant (`spec.plant`) at their push samples.

    Each row starts from the loop state its unpushed run had at the push sample, with that plant's
    state made by `spec.plant.init` from the CoM position and velocity the run's own plant
    (`source`, static) measured there; its unpushed reference is continued on `spec.plant` from
    that sample. So both plants' trials start from the same planner state, feet and CoM state.

    Args:
        pool: `Pool` (R rows) of `references` on `source`. runs: the same references' `Trajectory`
            (R, K, ...). source: the plant they ran on. spec: `TrialSpec` of the other plant (the
            same K, config and criteria).

    Returns:
        (`Trajectory` (R, K, ...): `runs` before each push sample and the continued run from it,
        `Pool` (R rows) of trials on `spec.plant`).
    """
    return jax.vmap(_continued, in_axes=(0, 0, 0, 0, None, None))(pool.start, pool.params, pool.i0, runs, source,
                                                                    spec)


def _take(tree, rows):
    return jax.tree_util.tree_map(lambda a: a[rows], tree)


@jax.jit
def fresh_slots(pool: Pool, rows, dv, spec: TrialSpec) -> Slots:
    """Slots (B,) that start the trials of `pool` rows `rows` (B,) with pushes dv (B, 2) [m/s] at
    their rows' push samples."""
    i0 = pool.i0[rows]
    return Slots(loop=_take(pool.start, rows), params=_take(pool.params, rows), dv=dv,
                  i=jnp.minimum(i0, spec.K).astype(jnp.int32), i0=i0, row=rows, vel=pool.ref_vel[rows],
                  failed=i0 >= spec.K)


@jax.jit
def _refill(slots: Slots, mask, pool: Pool, rows, dv, spec: TrialSpec) -> Slots:
    new = fresh_slots(pool, rows, dv, spec)
    return jax.tree_util.tree_map(
        lambda a, b: jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), b, a), slots, new)


def _advance(sl: Slots, ref_vel, spec: TrialSpec):
    """`spec.segment` samples of one trial, then its verdict so far."""
    K, config, crit = spec.K, spec.config, spec.crit
    push = recovery.push_of(sl.dv, config, crit)
    i_end, _ = recovery.window_end(sl.i0, K, sl.params, config, crit)

    def body(s: Slots, _):
        live = (s.i < K) & ~s.failed
        loop, rec = loop_step(s.loop, s.i, s.params, config, push, spec.plant)
        after = (s.i >= s.i0) & (s.i <= i_end)
        bad = live & after & recovery.sample_failed(rec["status"], rec["cop_violation"], rec["fallen"])
        j = jnp.minimum(s.i, K - 1)
        vel = s.vel.at[j].set(jnp.where(live, rec["com_vel"], s.vel[j]))
        loop = jax.tree_util.tree_map(lambda a, b: jnp.where(live, a, b), loop, s.loop)
        return s.replace(loop=loop, i=s.i + live.astype(s.i.dtype), vel=vel, failed=s.failed | bad), None

    sl, _ = jax.lax.scan(body, sl, None, length=spec.segment)
    recovered, rt = recovery.verdict(sl.vel, sl.failed, ref_vel, sl.i0, sl.params, config, crit)
    return sl, sl.failed | (sl.i >= K), recovered, rt


@jax.jit
def run_segment(slots: Slots, pool: Pool, spec: TrialSpec):
    """Advance every slot by `spec.segment` closed-loop samples (a slot that has failed or ended
    its run stays). Returns (slots, done (B,): failed or at the end, recovered (B,), recovery time
    (B,) [s], both as decided so far)."""
    return jax.vmap(_advance, in_axes=(0, 0, None))(slots, pool.ref_vel[slots.row], spec)


def slot_count(n_trials: int, slots: int | None, n_devices: int = 1) -> int:
    """Slots of a batch of n_trials: `slots` if given, else ceil(n_trials / 3) (most trials fail
    early, so about three pass through each slot), at most n_trials, rounded up to a multiple of
    the device count."""
    if slots is not None and (isinstance(slots, bool) or int(slots) != slots or slots < 1):
        raise ConfigError(f"slots must be a positive integer or None, got {slots!r}")
    b = int(slots) if slots is not None else math.ceil(n_trials / 3)
    b = max(1, min(b, n_trials))
    return int(math.ceil(b / n_devices) * n_devices)


def run(pool: Pool, rows, dv, spec: TrialSpec, *, slots: int | None = None, sharding=None,
        progress=None):
    """Push trials (row, dv) of a `Pool`, each simulated from its row's push sample until it fails
    or its window ends.

    Args:
        pool: `Pool` of R reference rows (`references`).
        rows: (n,) int reference row of each trial. dv: (n, 2) push velocity change [m/s].
        spec: static `TrialSpec`.
        slots: trials in flight at once (default `slot_count(n)`); more slots than trials leave
            the rest idle (a caller keeps the count, and so the compiled program, fixed across
            batches of different sizes). Trials are started in the order given.
        sharding: optional `jax.sharding.Sharding` of the slot batch axis (several devices).
        progress: optional callable(finished, n) after every segment.

    Returns:
        (recovered (n,) bool, recovery_time_s (n,) float, inf where not recovered), numpy.
    """
    rows = np.asarray(rows, np.int32).reshape(-1)
    dv = np.asarray(dv).reshape(-1, 2)
    n = rows.shape[0]
    if dv.shape[0] != n:
        raise ConfigError(f"need one dv per trial, got {dv.shape[0]} for {n} trials")
    recovered, rt = np.zeros(n, bool), np.full(n, np.inf)
    if n == 0:
        return recovered, rt
    ndev = 1 if sharding is None else len(sharding.device_set)
    if slots is None:
        B = slot_count(n, None, ndev)
    else:
        slot_count(1, slots)  # validates it
        B = int(math.ceil(slots / ndev) * ndev)
    put = (lambda a: jax.device_put(a, sharding)) if sharding is not None else jnp.asarray
    trial = np.full(B, -1)  # trial in each slot (-1: idle)
    first = min(B, n)
    trial[:first] = np.arange(first)
    pos = first

    def inputs():
        # an idle slot walks unpushed from the first trial's row: a healthy gait, so that no fallen
        # state's solve holds up the iterations of the batch (its while loops run for all slots)
        t = np.maximum(trial, 0)
        return put(rows[t]), put(np.where((trial >= 0)[:, None], dv[t], 0).astype(dv.dtype))

    sl = fresh_slots(pool, *inputs(), spec)
    finished = 0
    while (trial >= 0).any():
        sl, done, rec, tr = run_segment(sl, pool, spec)
        done = np.asarray(done) & (trial >= 0)
        if done.any():
            idx = trial[done]
            recovered[idx], rt[idx] = np.asarray(rec)[done], np.asarray(tr)[done]
            finished += int(done.sum())
            trial[done] = -1
            free = np.flatnonzero(done)
            take = free[: max(0, min(free.size, n - pos))]
            trial[take] = np.arange(pos, pos + take.size)
            pos += take.size
            sl = _refill(sl, put(done), pool, *inputs(), spec)
        if progress:
            progress(finished, n)
    return recovered, rt
