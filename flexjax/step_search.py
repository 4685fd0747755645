"""Step timing by a parallel search (`MPCConfig(timing="search")`): every step duration the
sample grid allows, each planned as its own QP under `vmap`, and the plan of lowest cost taken.

The paper's rule (eq. 25, `timing="variable"`) bounds the step duration by |c_dot_0| T_step <=
Delta_d and reacts to one axis' speed at a time: it never chooses to step sooner where recovery
needs it. A batched planner can instead evaluate the choices.

Candidates: the durations n T of the current step (and, as the schedule reads the paper, of the
steps after it: `flexjax.phases.schedule`), for every whole number of samples n on the static grid
1 .. SEARCH_MAX_STEP_S / T. Those outside t_step_min .. t_step_max (`config.step_samples`; the
limits may be traced and batched) and those the step has already outlasted are masked out. Each
candidate is the fixed-timing QP on its schedule.

With `MPCConfig.swing_choice`, while both feet are on the ground at a step's start, each duration
is also planned with the other foot stepping (`swapped`), so that a push towards the stance foot's
side can be caught by that foot, which the alternating order would hold back until the next step.

Choice: the SOLVED plan of least objective (eq. 12 / eq. 26 with the a6 term on the candidate's
duration: `plan_value`), ties to the shorter duration; where none is solved, the candidate nearest
the nominal duration, with its status.

Cost: SEARCH_MAX_STEP_S / T QPs per solve (10 at the Herdt size, 20 at the fine size, 100 at the
paper's), of which Table 2's 0.3-1.0 s leave 8, 15 and 71 as choices; twice as many with the
swing choice.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from flexjax.config import SEARCH_MAX_STEP_S, MPCConfig, Params, step_samples
from flexjax.gait import GaitState, nominal_feet_plan
from flexjax.problem import describe
from flexjax.qp import Status


def candidate_samples(state: GaitState, params: Params, config: MPCConfig):
    """((K,) int32 durations in samples, (K,) bool valid): the static grid n = 1 .. K,
    K = round(SEARCH_MAX_STEP_S / T), and which of them the search may choose: those within
    t_step_min .. t_step_max (`config.step_samples`) that the current step (k samples old) has not
    already outlasted. If it has outlasted them all, it ends now: the duration k + 1, the only choice."""
    K = int(round(SEARCH_MAX_STEP_S / config.T))
    n = jnp.arange(1, K + 1, dtype=jnp.int32)
    _, _, n_min, n_max = step_samples(params, config.T)
    allowed = (n >= n_min) & (n <= n_max)
    valid = allowed & (n >= state.k + 1)
    last = n == jnp.minimum(n_max, K)
    return jnp.maximum(n, state.k + 1), valid | (last & ~jnp.any(valid))


def plan_value(plan, state: GaitState, params: Params, config: MPCConfig):
    """() the objective of a plan: 1/2 sum of the weighted squared residuals of eq. (12) (eq. 26 for
    the recovery objectives) over both axes, from the plan's CoM, CoP, footholds and step durations
    (`objectives.AxisTerms`), the value of the QP's 1/2 z^T H z + g^T z plus its constant. The same
    number whatever the support schedule, so plans on different schedules compare by it."""
    total = 0.0
    prob = describe(state, params, config, plan.com.dtype)
    for a in range(2):
        tm = prob.axes[a].terms
        F = jnp.concatenate([jnp.stack([state.other[a], state.stance[a]]), plan.footholds[:, a]])
        cop = plan.cop[:, a]
        du = cop - jnp.concatenate([jnp.reshape(state.cop[a], (1,)), cop[:-1]])
        total = total + 0.5 * (
            tm.w_pos * jnp.sum((plan.com[:, a] - tm.pos_feet @ F - tm.pos_target) ** 2)
            + tm.w_vel * jnp.sum((plan.com_vel[:, a] - tm.vel_target) ** 2)
            + tm.w_acc * jnp.sum(plan.com_acc[:, a] ** 2)
            + tm.w_du * jnp.sum(du ** 2)
            + tm.w_feet * jnp.sum((tm.feet_rows @ F - tm.feet_target) ** 2)
            + tm.w_T * (plan.step_durations[a] - tm.t_target) ** 2)
    return total


def plan(state: GaitState, params: Params, config: MPCConfig, init=None):
    """The search's plan (a `flexjax.mpc.Plan` whose step_duration is the chosen duration) for one
    instance; arguments as `flexjax.plan`, config.timing == "search". Jittable and vmappable over
    states and params (the durations' limits must be concrete: they fix the number of QPs).
    Differentiable with respect to the float leaves of state and params through the chosen plan.

    With `config.swing_choice`, while both feet are on the ground (k below the double support's
    samples) every duration is also planned with the feet's roles exchanged (`swapped`: the stance
    foot steps, no crossing now relative to the other foot), and the plan of least objective over
    both taken (ties to the alternating order)."""
    from flexjax.mpc import plan_on_duration  # (mpc dispatches timing "search" here)

    T = config.T
    n, valid = candidate_samples(state, params, config)
    swap = jnp.zeros(n.shape, bool)
    other_state = state
    if config.swing_choice:
        other_state = swapped(state, params, config)
        n_ds = step_samples(params, T)[1]
        n, valid = jnp.concatenate([n, n]), jnp.concatenate([valid, valid & (state.k < n_ds)])
        swap = jnp.concatenate([swap, ~swap])

    def one(n_c, sw):
        s = jax.tree_util.tree_map(lambda a, b: jnp.where(sw, b, a), state, other_state)
        pl = dataclasses.replace(plan_on_duration(s, n_c, params, config, init), swapped=sw)
        return pl, plan_value(pl, s, params, config)

    plans, value = jax.vmap(one)(n, swap)
    ok = valid & (plans.status == Status.SOLVED) & jnp.isfinite(value)
    nominal = jnp.argmin(jnp.where(valid, jnp.abs(n * T - params.t_step), jnp.inf))
    best = jnp.where(jnp.any(ok), jnp.argmin(jnp.where(ok, value, jnp.inf)), nominal)
    return jax.tree_util.tree_map(lambda a: a[best], plans)


def swapped(state: GaitState, params: Params, config: MPCConfig) -> GaitState:
    """`state` with its feet's roles exchanged: the other foot becomes the stance foot and the stance
    foot the one that steps next (only meaningful while both are on the ground), with a nominal
    previous plan from the exchanged feet (`gait.nominal_feet_plan`; it fixes the rotated double
    support box's rotation, eq. 20)."""
    feet = nominal_feet_plan(state.other, state.stance, params, config.M).astype(state.feet_plan.dtype)
    return state.replace(stance=state.other, other=state.stance, feet_plan=feet)
