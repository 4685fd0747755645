"""One solve's problem, independent of how the QP is parametrised: `GaitProblem`.

Both QP forms (`flexjax.mpc.build_qp`, condensed in the decision vector; `flexjax.stagewise.build`,
stage-wise over the horizon) and the timings that weigh a step's cost themselves
(`flexjax.step_search`, `flexjax.dcm_timing`) read the paper's equations from one `describe`, which
evaluates each through the one function that defines it:

* cost, walking (eq. 12) or recovery (eq. 26): `objectives.axis_terms`, per axis;
* CoP in single support (eqs. 14-16) and the per-axis double-support forms (eq. 22, the hull's box,
  "coincide"): `constraints.cop_reference`, per axis;
* CoP in double support, coupled across the axes (the rotated box of eqs. 17-20, or the hull's slab):
  `constraints.coupled_geometry`;
* steps (eqs. 23, 24) and the step-duration bound (eq. 25): `gait.axis_setup`, per axis;
* the support phases (eq. 21): `phases.schedule`.

The x and y axes share one 1-D description (`AxisProblem`); the forms differ only in how they map the
decision variables onto these terms and rows.
"""

from __future__ import annotations

import dataclasses

import jax

from flexjax import constraints, objectives
from flexjax.config import MPCConfig, Params
from flexjax.gait import AxisLimits, GaitState, axis_setup, sample_counts
from flexjax.objectives import AxisTerms
from flexjax.phases import Schedule, schedule


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class CopRows:
    """The CoP rows of one axis (`constraints.cop_reference`): lo_j <= p_j - ref_j . F <= hi_j where
    active_j, F = [f_{-1}, f_0, f_1..f_M] the axis' extended footholds. ref (N, M + 2), lo, hi (N,) [m],
    active (N,) bool."""

    ref: jax.Array
    lo: jax.Array
    hi: jax.Array
    active: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class AxisProblem:
    """One axis of a `GaitProblem`: limits (eqs. 23-25 and the CoP boxes' sizes), cost terms (eq. 12 or
    26) and CoP rows (eqs. 14-16, 22)."""

    limits: AxisLimits
    terms: AxisTerms
    cop: CopRows


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class GaitProblem:
    """One solve's problem (`describe`).

    Attributes:
        sched: the support `Schedule` over the horizon (eq. 21).
        axes: (x, y) `AxisProblem`s.
        feet_fixed: (M + 2, 2) `constraints.fixed_feet`: the feet on the ground f_{-1}, f_0 (rows 0, 1)
            and the previous plan's footholds, which fix the coupled rows' foot line (eq. 20).
        coupled: the coupled double-support rows `constraints.coupled_geometry` returns (dirs, mid
            (N, M + 2), active (N,)), or () for the double-support forms without them.
    """

    sched: Schedule
    axes: tuple
    feet_fixed: jax.Array
    coupled: tuple


def describe(state: GaitState, params: Params, config: MPCConfig, dtype) -> GaitProblem:
    """The `GaitProblem` of `state`, in float dtype `dtype` (the QP's). Differentiable in the float
    leaves of `state` and `params`."""
    N, M = config.N, config.M
    _, n_ds, _, _ = sample_counts(params, config.T)
    sched = schedule(state.k, state.n_step, n_ds, N, M)
    feet_fixed = constraints.fixed_feet(state, dtype)
    axes = []
    for a in range(2):
        lim = axis_setup(state, params, config, a)
        terms = objectives.axis_terms(
            weights=params.weights, v_ref=params.v_ref[a], foot_offsets=lim.offsets, recovery_offset=lim.rec_off,
            t_step=params.t_step, T=config.T, N=N, M=M, objective=config.objective,
            cost_scaling=config.cost_scaling, dtype=dtype)
        cop = CopRows(*constraints.cop_reference(
            sched, ss_lo=lim.ss_lo, ss_hi=lim.ss_hi, ds_half=lim.ds_half, ds_form=config.ds_form, M=M, dtype=dtype,
            feet_axis=feet_fixed[:, a]))
        axes.append(AxisProblem(limits=lim, terms=terms, cop=cop))
    coupled = ()
    if constraints.coupled_directions(config.ds_form):
        coupled = constraints.coupled_geometry(sched, feet_fixed, params, config.ds_form, M)
    return GaitProblem(sched=sched, axes=tuple(axes), feet_fixed=feet_fixed, coupled=coupled)
