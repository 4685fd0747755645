"""Receding-horizon closed loop with `lax.scan`: re-plan every sample, apply the first CoP, step.

Every control period T the MPC plans from the measured state, the first CoP of the plan is
applied to the plant (saturated to the physical support region), and when the current step's
duration has elapsed the swing foot lands at the plan's first foothold. With every timing but "fixed" the
plan's step duration min(T_xstep, T_ystep) becomes the duration of the current step in the next
solve (never shorter than the samples already spent in it, never below t_step_min); with "fixed"
it stays t_step (Herdt et al. 2010).

A solve that fails (status not SOLVED) keeps the last successful plan's step duration and
footholds; its first CoP, saturated to the support region, is still applied.

Where the foot lands (`MPCConfig.landing`): "sample" at the end of the sample the step duration
rounds to (n samples of T). "exact": at the duration itself, the planned min(T_xstep, T_ystep)
clipped to [t_step_min, t_step_max] (t_step with "fixed"), inside its sample. The plant holds the
first CoP up to the touchdown and from there the plan's next CoP projected onto the new double
support, and the next step starts at the touchdown: its samples stay on the grid, offset by the
`LoopState.phase` the step had already lasted at its first one. Step durations and landing times
are then continuous (and differentiable) in the plan and the timing parameters; the planner still
schedules whole samples (the current step ends with the sample that holds the touchdown).

A push is an instantaneous change of the CoM velocity at the start of a given step (sample `k`
within step `step`, counting steps from 0). After the capture point leaves the viable region
(`flexjax.capture`), the robot has fallen: the state freezes and `fallen` stays true.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from flexjax import capture, support
from flexjax.config import MPCConfig, Params, validate_params
from flexjax.exceptions import ConfigError
from flexjax.gait import GaitState, nominal_feet_plan, sample_counts, validate_state
from flexjax.mpc import plan_unchecked, advance_solution
from flexjax.plants import Command, LIPPlant
from flexjax.qp import Status


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Push:
    """A CoM velocity change dv (2,) [m/s] applied at sample `k` of step `step` (ints)."""

    dv: jax.Array
    step: jax.Array
    k: jax.Array

    @classmethod
    def none(cls, dtype=None):
        return cls(dv=jnp.zeros((2,), dtype or jnp.result_type(float)), step=jnp.asarray(-1), k=jnp.asarray(0))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Trajectory:
    """Closed-loop record, one entry per sample (K samples). Positions [m], velocities [m/s].

    Attributes:
        t: (K,) time at the start of the sample [s].
        com, com_vel: (K, 2) CoM at the start of the sample (after a push applied then).
        cop: (K, 2) realised CoP held during the sample; cop_cmd: (K, 2) the plan's first CoP.
        stance, other: (K, 2) stance foot and other foot.
        support: (K,) 0 double support, 1 left foot, 2 right foot.
        status: (K,) solver status of the plan made at this sample.
        step_index: (K,) steps taken so far; k: (K,) sample within the step; n_step: (K,) step
            duration in samples used by this sample's plan.
        step_duration: (K,) the plan's min(T_xstep, T_ystep) [s].
        capture_point: (K, 2) c + c_dot / omega [m].
        fallen: (K,) bool, the capture point has left the viable region (sticky).
        cop_violation: (K,) distance between commanded and realised CoP [m].
        footholds: (K, M, 2) the plan's footholds.
        touchdown: (K,) time from the sample's start to a landing inside it [s] (T: at its end or
            none; always T with `MPCConfig.landing = "sample"`); `cop` is held up to it and
            cop_after: (K, 2) from it to the sample's end.
    """

    t: jax.Array
    com: jax.Array
    com_vel: jax.Array
    cop: jax.Array
    cop_cmd: jax.Array
    stance: jax.Array
    other: jax.Array
    support: jax.Array
    status: jax.Array
    step_index: jax.Array
    k: jax.Array
    n_step: jax.Array
    step_duration: jax.Array
    capture_point: jax.Array
    fallen: jax.Array
    cop_violation: jax.Array
    footholds: jax.Array
    touchdown: jax.Array
    cop_after: jax.Array


def _shift_plan(feet, stance, params: Params):
    """Previous plan's footholds (M, 2) after landing on f_1: drop f_1 and append the nominal gait's
    next foothold after the last two feet of the sequence [stance, f_1..f_M] (`nominal_feet_plan`)."""
    seq = jnp.concatenate([stance[None], feet], axis=0)
    return jnp.concatenate([feet[1:], nominal_feet_plan(seq[-1], seq[-2], params, 1)], axis=0)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LoopState:
    """What the closed loop carries from one sample to the next (one instance).

    Attributes:
        gait: the `GaitState` the next solve measures (its com / com_vel are refreshed from the plant).
        plant: the plant's state (the exact LIP: (com (2,), com_vel (2,))).
        step: () int32, steps taken so far. pushed: () bool, the push has been applied.
        fallen: () bool, the capture point has left the viable region (sticky).
        z_prev: (n_var,) the last plan's decision vector for a warm start (NaN: start cold).
        phase: () time the current step had lasted at its first sample [s] (0 on the sample grid;
            with exact landing, the part of the sample after the last touchdown).
    """

    gait: GaitState
    plant: object
    step: jax.Array
    pushed: jax.Array
    fallen: jax.Array
    z_prev: jax.Array
    phase: jax.Array

    def replace(self, **kw) -> "LoopState":
        return dataclasses.replace(self, **kw)


def loop_init(init: GaitState, config: MPCConfig, plant=LIPPlant()) -> LoopState:
    """The closed loop's state before its first sample, from the initial `GaitState`."""
    return LoopState(gait=init, plant=plant.init(init), step=jnp.asarray(0, jnp.int32),
                     pushed=jnp.asarray(False), fallen=jnp.asarray(False),
                     z_prev=jnp.full((config.n_var,), jnp.nan, init.com.dtype),
                     phase=jnp.zeros((), init.com.dtype))


#: [samples] a duration within this of a whole number of samples is that number (float rounding: 0.5 - 9 * 0.05
#: is 0.04999999999999993 in float64, and float32 is coarser)
_GRID_TOL = 1e-6


def _exact_landing(pl, solved, gs: GaitState, phase, t_in, params: Params, config: MPCConfig):
    """When the swing foot lands with `MPCConfig.landing = "exact"`: at the planned duration itself.

    Returns:
        t_dur: () the planned duration of the current step [s]: t_step with "fixed", else the plan's
            min(T_xstep, T_ystep) within [t_step_min, t_step_max] (a failed solve: the last schedule's).
        t_land: () the landing time since the step started [s], never before this sample's start t_in.
        land: () bool, the foot lands inside this sample (its end included).
        touchdown: () time from this sample's start to the landing [s]; T where it does not land in it.
    """
    T = config.T
    if config.timing == "fixed":
        t_dur = jnp.asarray(params.t_step, t_in.dtype)
    else:
        t_dur = jnp.where(solved, jnp.clip(pl.step_duration, params.t_step_min, params.t_step_max),
                          phase + gs.n_step * T)
    t_land = jnp.maximum(t_dur, t_in)
    land = t_land - t_in <= T * (1 + _GRID_TOL)
    touchdown = jnp.where(land, jnp.clip(t_land - t_in, 0.0, T), T).astype(t_in.dtype)
    return t_dur, t_land, land, touchdown


def push_due(s: LoopState, push: Push):
    """() bool: the push is applied at the sample that starts from `s`."""
    return (s.step == push.step) & (s.gait.k == push.k) & ~s.pushed


def loop_step(s: LoopState, i, params: Params, config: MPCConfig, push: Push, plant=LIPPlant()):
    """One control period of the closed loop: push (if due), measure, plan, apply the CoP, step.

    Args:
        s: `LoopState` at the start of sample `i` (an int, used only for the record's time).
        params, config, push, plant: as in `simulate`.

    Returns:
        (`LoopState` at the start of sample i + 1, dict of this sample's `Trajectory` fields).
    """
    T = config.T
    if config.landing == "exact" and not getattr(plant, "lands_inside_sample", False):
        raise ConfigError(f"landing 'exact' needs a plant that integrates a landing inside a sample "
                          f"(`lands_inside_sample`, as LIPPlant); {type(plant).__name__} lands at a sample's end")
    n_nom, n_ds, n_min, n_max = sample_counts(params, T)
    omega = params.omega
    t_in = s.phase + s.gait.k * T  # time since the current step started, at this sample's start [s]
    gs, ps, step_idx, pushed, fallen, z_prev = s.gait, s.plant, s.step, s.pushed, s.fallen, s.z_prev
    hit = push_due(s, push)
    ps = jax.tree_util.tree_map(lambda a, b: jnp.where(hit & ~fallen, a, b), plant.push(ps, push.dv), ps)
    pushed = pushed | hit
    com, vel = plant.measure(ps)
    gs = gs.replace(com=com, com_vel=vel)
    pl = plan_unchecked(gs, params, config, init=z_prev if config.solver.warm_start else None)
    if config.swing_choice:  # the plan steps with the other foot: the feet exchange their roles now
        sw = pl.swapped & (pl.status == Status.SOLVED)
        gs = gs.replace(stance=jnp.where(sw, gs.other, gs.stance), other=jnp.where(sw, gs.stance, gs.other))
    double = gs.k < n_ds
    cop_cmd = pl.cop[0]
    cop = support.project_cop(cop_cmd, gs.stance, gs.other, double, params)
    violation = jnp.sqrt(jnp.sum((cop - cop_cmd) ** 2))
    xi = com + vel / omega
    side = jnp.where(gs.other[1] >= gs.stance[1], 1.0, -1.0)
    rel = xi - gs.stance
    fallen_now = (fallen | plant.fallen(ps)
                  | capture.outside_viable(rel, gs.other - gs.stance, side, capture.sampled(params, T), t_in))
    left = gs.stance[1] > gs.other[1]
    rec = dict(
        t=i * T, com=com, com_vel=vel, cop=cop, cop_cmd=cop_cmd, stance=gs.stance, other=gs.other,
        support=jnp.where(double, 0, jnp.where(left, 1, 2)).astype(jnp.int32),
        status=pl.status, step_index=step_idx, k=gs.k, n_step=gs.n_step,
        step_duration=pl.step_duration, capture_point=xi, fallen=fallen_now,
        cop_violation=violation, footholds=pl.footholds,
    )
    # timing (the paper: T = min(T_xstep, T_ystep) for the next QP)
    k_next = gs.k + 1
    solved = pl.status == Status.SOLVED
    # a failed solve's footholds are an unconverged iterate, not bound by eqs. 23-24: keep the plan
    # of the last solve that succeeded (as its step duration is kept below)
    feet = jnp.where(solved, pl.footholds, gs.feet_plan)
    if config.landing == "sample":
        if config.timing != "fixed":
            n_plan = jnp.clip(jnp.round(pl.step_duration / T).astype(jnp.int32), n_min, n_max)
            n_next = jnp.where(solved, n_plan, gs.n_step)
        else:
            n_next = n_nom
        land = k_next >= jnp.maximum(n_next, 1)
        t_land = jnp.maximum(n_next, k_next) * T
        touchdown = jnp.asarray(T, com.dtype)
        cop_after, phase_next = cop, s.phase
        cop_held = cop
    else:
        t_dur, t_land, land, touchdown = _exact_landing(pl, solved, gs, s.phase, t_in, params, config)
        # the plan's next CoP, in the double support that the touchdown starts
        cop_after = support.project_cop(pl.cop[1], feet[0], gs.stance, jnp.asarray(True), params)
        phase_next = jnp.where(land, T - touchdown, s.phase)
        # the next solve's p_prev (eq. 13's CoP changes start from it): the sample's mean CoP, continuous
        # in the touchdown
        cop_held = cop + (1.0 - touchdown / T) * (cop_after - cop)
        # the samples the next solve schedules for its step: this step's rest, or after a touchdown
        # the planned duration from the new step's offset
        remaining = jnp.where(land, t_dur - phase_next, t_land - s.phase)
        n_next = jnp.clip(jnp.ceil(remaining / T - _GRID_TOL).astype(jnp.int32), 1, n_max)
    land = land & ~fallen_now
    rec.update(touchdown=touchdown, cop_after=cop_after)
    # plant: one sample, the swing foot landing in it where `land`
    cmd = Command(cop=cop, stance=gs.stance, other=gs.other, target=feet[0], t=t_in,
                  t_double=s.phase + n_ds * T, t_land=t_land, left=left, touchdown=touchdown, cop_after=cop_after)
    ps_next = plant.step(ps, cmd, params, T)
    ps_next = jax.tree_util.tree_map(lambda a, b: jnp.where(fallen_now, b, a), ps_next, ps)
    new_stance = jnp.where(land, plant.landed(ps_next, feet[0]), gs.stance)
    new_other = jnp.where(land, gs.stance, gs.other)
    feet_plan = jnp.where(land, _shift_plan(feet, gs.stance, params), feet)
    gs_next = gs.replace(
        stance=new_stance, other=new_other,
        k=jnp.where(land, 0, k_next).astype(jnp.int32),
        n_step=jnp.asarray(n_next, jnp.int32),
        cop=cop_held, feet_plan=feet_plan,
    )
    step_next = step_idx + land.astype(step_idx.dtype)
    # the next solve's warm start (NaN: start cold), built only when SolverConfig.warm_start
    z_next = z_prev
    if config.solver.warm_start:
        z_next = jnp.where(pl.status == Status.SOLVED, advance_solution(pl.z, gs_next, config), jnp.nan)
    return LoopState(gait=gs_next, plant=ps_next, step=step_next, pushed=pushed, fallen=fallen_now,
                     z_prev=z_next, phase=jnp.where(fallen_now, s.phase, phase_next)), rec


def simulate_unchecked(init: GaitState, params: Params, config: MPCConfig, n_samples: int,
                       push: Push | None = None, plant=LIPPlant()) -> Trajectory:
    """`simulate` without its Python-side validation and compilation, for callers that validated
    once and trace it inside their own `jit`, `vmap` or `grad`. Arguments and result as `simulate`."""
    push = Push.none(init.com.dtype) if push is None else push
    _, rec = jax.lax.scan(lambda s, i: loop_step(s, i, params, config, push, plant),
                          loop_init(init, config, plant), jnp.arange(n_samples))
    return Trajectory(**rec)


_simulate_compiled = jax.jit(simulate_unchecked, static_argnums=(2, 3, 5))


def simulate(init: GaitState, params: Params, config: MPCConfig, n_samples: int,
             push: Push | None = None, plant=LIPPlant()) -> Trajectory:
    """Run the closed loop for `n_samples` control periods of `config.T` (one instance, compiled;
    batch with `jax.vmap`, config, n_samples and plant static).

    Args:
        init: initial `GaitState` (e.g. `flexjax.initial_state`).
        params: `Params`. config: static `MPCConfig`. n_samples: number of samples K (> 0).
        push: optional `Push` (a CoM velocity change [m/s] at a given sample of a given step).
        plant: static plant with init/step/measure/push (default: the exact LIP, `LIPPlant`).

    Returns:
        `Trajectory` of K samples. Differentiable (reverse mode) in params and the initial state
        through the implicit gradients of each solve (the support switching is piecewise constant).
        With landing on the sample grid (`MPCConfig.landing`, default) step durations reach the loop
        only as integer sample counts, so the gradients through the landing times are zero (t_step,
        t_step_max, and the step-time path of t_step_min and eq. 25's bound); with "exact" landing
        they are the landing times' own (t_double stays on the grid either way). With variable or
        fixed timing a6 changes nothing (the plan's T_step optimum does not depend on it), with
        searched timing it changes only which duration is chosen.

    Shapes, NaN and contradictory limits of concrete `init` and `params`, and a non-positive
    `n_samples`, raise `flexjax.FlexjaxError` here, before compilation.
    """
    validate_params(params, config, batch_ndim=0)
    validate_state(init, config, batched=False)
    if int(n_samples) != n_samples or n_samples < 1:
        raise ConfigError(f"n_samples must be a positive integer, got {n_samples!r}")
    return _simulate_compiled(init, params, config, n_samples, push, plant)
