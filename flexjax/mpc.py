"""One solve of the flexible MPC: state + params + config -> QP (eq. 11) -> Plan.

`plan(state, params, config)` handles one instance; batch it with `jax.vmap` and compile it with
`jax.jit` (config static). It is differentiable (reverse mode) with respect to the floating-point
leaves of `state` and `params` through the implicit gradients of the QP solve.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from flexjax import constraints, objectives, stagewise
from flexjax.condensed import axis_maps, axis_maps_dcm
from flexjax.config import MPCConfig, Params, validate_params
from flexjax.exceptions import StateError
from flexjax.gait import GaitState, validate_state
from flexjax.phases import Schedule
from flexjax.problem import describe
from flexjax.qp import Layout, Status, solve_qp
from flexjax.qp.stage_qp import Recursion
from flexjax.qp.stage_solve import solve_stage_qp


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Plan:
    """Result of one MPC solve (horizon of N samples).

    Attributes:
        z: (2(N+M+1),) decision vector [u_x, x_f, T_x, u_y, y_f, T_y] (eq. 13).
        cop: (N, 2) CoP on each sample [m]; cop[0] is applied now.
        com, com_vel, com_acc: (N, 2) CoM position [m], velocity [m/s], acceleration [m/s^2] at t = T..NT.
        footholds: (M, 2) f_1..f_M [m].
        step_durations: (2,) T_xstep, T_ystep [s].
        step_duration: () min(T_xstep, T_ystep) [s], the duration the next solve schedules.
        status: () int32 `flexjax.Status` code of the solve.
        schedule: the support `Schedule` the QP was built on.
        swapped: () bool, the plan steps with the foot `state.stance` and stands on `state.other` (both
            on the ground in the double support; only `MPCConfig.swing_choice` plans so): its
            footholds, CoP and no-crossing sides are those of the exchanged feet.
    """

    z: jax.Array
    cop: jax.Array
    com: jax.Array
    com_vel: jax.Array
    com_acc: jax.Array
    footholds: jax.Array
    step_durations: jax.Array
    step_duration: jax.Array
    status: jax.Array
    schedule: Schedule
    swapped: jax.Array


def build_qp(state: GaitState, params: Params, config: MPCConfig, *, coordinates: str = "paper"):
    """Assemble the QP of eq. (11) for one instance.

    Args:
        coordinates: static. "paper": the decision vector is [u_x, x_f, T_x, u_y, y_f, T_y]
            (eq. 13). "dcm": the CoP changes u are replaced by the divergent component of motion
            xi at t = T..NT ([xi_x, x_f, T_x, xi_y, y_f, T_y], `condensed.axis_maps_dcm`): the same
            optimum, but a QP that float32 can represent (Jacobi-scaled Hessian condition ~1e3
            instead of ~3e5, |g| ~5e2 instead of ~8e5); `to_paper` maps its solution back.

    Returns:
        (H (n, n), g (n,), G (m, n), h (m,), schedule, maps) with n = 2(N+M+1); G has the layout
        `qp_layout(config)` (rows [A; -A]; x rows, y rows, coupled rows), for `solve_qp(...,
        layout=qp_layout(config))`.
    """
    if coordinates not in ("paper", "dcm"):
        raise ValueError(f"coordinates {coordinates!r} unknown; choose 'paper' or 'dcm'")
    make_maps = axis_maps if coordinates == "paper" else axis_maps_dcm
    N, M, T = config.N, config.M, config.T
    fixed = config.timing == "fixed"
    maps = [make_maps(jnp.stack([state.com[a], state.com_vel[a]]), state.cop[a], state.other[a], state.stance[a],
                      params.omega, T, N, M, config.discretisation) for a in range(2)]
    prob = describe(state, params, config, maps[0].cop_A.dtype)
    axes, sizes = [], []  # sizes: row counts of the two-sided blocks [A; -A], in order
    for mp, ax in zip(maps, prob.axes):
        H, g = objectives.axis_cost(mp, ax.terms, N=N, M=M)
        blocks = [
            constraints.cop_axis(mp, ax.cop.ref, ax.cop.lo, ax.cop.hi, ax.cop.active),
            constraints.steps_axis(mp, lo=ax.limits.lo_step, hi=ax.limits.hi_step),
            constraints.step_time_axis(mp, lo=params.t_step_min, hi=ax.limits.t_hi, active=not fixed, N=N, M=M),
        ]
        Ga = jnp.concatenate([b[0] for b in blocks], axis=0)
        ha = jnp.concatenate([b[1] for b in blocks])
        sizes += [b[0].shape[0] for b in blocks]
        axes.append((H, g, Ga, ha))
    (Hx, gx, Gx, hx), (Hy, gy, Gy, hy) = axes
    mx, my = maps
    sched = prob.sched
    n_a = config.n_axis
    Z = jnp.zeros((n_a, n_a), Hx.dtype)
    H = jnp.block([[Hx, Z], [Z, Hy]])
    g = jnp.concatenate([gx, gy])
    G = jnp.block([[Gx, jnp.zeros((Gx.shape[0], n_a), Gx.dtype)],
                   [jnp.zeros((Gy.shape[0], n_a), Gy.dtype), Gy]])
    h = jnp.concatenate([hx, hy])
    if prob.coupled:
        Gr, hr = constraints.coupled_ds(mx, my, *prob.coupled)
        G = jnp.concatenate([G, Gr], axis=0)
        h = jnp.concatenate([h, hr])
        sizes += [2 * N] * len(prob.coupled[0])
    # Every block is two-sided, [A_b; -A_b]: order the rows as [A; -A] over all blocks, so the
    # solver can work with A alone (`qp_layout`).
    order = constraints.mirrored_order(sizes)
    assert sum(sizes) // 2 == sum(b[0] for b in qp_layout(config).blocks)
    return H, g, G[order], h[order], sched, (mx, my)


def qp_layout(config: MPCConfig) -> Layout:
    """Static layout of `build_qp`'s G (m, n): G = [A; -A], and A's rows are the N + M + 1 rows of
    the x axis (CoP, steps, step time; columns of z_x), the same of the y axis (columns of z_y),
    then the N double-support rows per 2-D direction over both axes (2N for "rotated", N for
    "hull"; `constraints.coupled_directions`)."""
    N, M, n_a = config.N, config.M, config.n_axis
    blocks = ((N + M + 1, 0, n_a), (N + M + 1, n_a, 2 * n_a))
    n_dirs = constraints.coupled_directions(config.ds_form)
    if n_dirs:
        blocks += ((n_dirs * N, 0, 2 * n_a),)
    return Layout(mirrored=True, blocks=blocks)


def to_paper(z, maps, config: MPCConfig):
    """The paper's decision vector [u_x, x_f, T_x, u_y, y_f, T_y] (n,) from a solution z (n,) of
    `build_qp` in any coordinates (`maps`: its (mx, my)); only the first N entries of each axis
    differ between coordinates, and u = du_A z_a + du_b is exact for both."""
    n_a, N = config.n_axis, config.N
    parts = []
    for a, mp in enumerate(maps):
        za = z[a * n_a:(a + 1) * n_a]
        parts += [mp.du_A @ za + mp.du_b, za[N:]]
    return jnp.concatenate(parts)


def advance_solution(z, state: GaitState, config: MPCConfig):
    """The decision vector z (n,) of a plan (paper coordinates, `Plan.z`) advanced by one
    sample to the next solve's `state`, as its starting guess (`SolverConfig.warm_start`): per axis
    the CoP changes shift by one (the last repeats 0), the footholds are `state.feet_plan` (the
    previous plan's footholds as the next solve sees them: after a landing f_1 dropped and the
    nominal next foothold appended, see `flexjax.closed_loop`), the step duration is kept."""
    N, M, n_a = config.N, config.M, config.n_axis
    feet = jnp.asarray(state.feet_plan, z.dtype)

    def one(za, feet_a):
        u = jnp.concatenate([za[1:N], jnp.zeros((1,), za.dtype)])
        return jnp.concatenate([u, feet_a, za[N + M:]])

    return jnp.concatenate([one(z[:n_a], feet[:, 0]), one(z[n_a:], feet[:, 1])])


def _plan_stagewise(state: GaitState, params: Params, config: MPCConfig, init=None) -> Plan:
    """`plan_unchecked` with the Riccati backend: the stage-wise form of the same QP (`flexjax.stagewise`),
    solved in O(N) per iteration (`flexjax.qp.riccati`)."""
    qp, sched, Ts = stagewise.build(state, params, config)
    z0 = None if init is None else stagewise.from_paper(jnp.asarray(init, qp.Q.dtype), config)
    z, _, _, status = solve_stage_qp(qp, iterations=config.solver.iterations, tol=config.solver.tol, init=z0,
                                     rec=Recursion.of(config.solver))
    if config.timing == "variable":
        # The step durations are solved in closed form (clipped to [t_step_min, t_hi]), outside the
        # stage QP, so contradictory limits t_step_min > t_step_max (possible in traced params, which
        # validate_params cannot see) leave the QP feasible: PRIMAL_INFEASIBLE, as the dense backend's
        # rows t_step_min <= T <= t_hi report it.
        status = jnp.where((params.t_step_min > params.t_step_max) & (status != Status.BAD_INPUT),
                           Status.PRIMAL_INFEASIBLE, status).astype(status.dtype)
    tr = stagewise.trajectory(qp, z, params.omega, config)
    return Plan(z=stagewise.to_paper(tr.u, tr.footholds, Ts, config), cop=tr.cop, com=tr.com,
                com_vel=tr.com_vel, com_acc=tr.com_acc, footholds=tr.footholds, step_durations=Ts,
                step_duration=jnp.min(Ts), status=status, schedule=sched,
                swapped=jnp.zeros((), bool))


def plan_unchecked(state: GaitState, params: Params, config: MPCConfig, init=None) -> Plan:
    """`plan` without its Python-side validation, for callers that validated once and call it
    inside their own `jit`, `vmap` or `lax.scan` (the closed loop, the sweep's trials). Arguments
    and result as `plan`."""
    if config.timing == "search":
        from flexjax import step_search  # (it plans each candidate through this function)

        return step_search.plan(state, params, config, init)
    if config.timing == "exact":
        from flexjax import dcm_timing  # (it plans on its duration through this function)

        return dcm_timing.plan(state, params, config, init)
    if config.solver.backend == "riccati":
        with jax.default_matmul_precision("highest"):
            return _plan_stagewise(state, params, config, init)
    with jax.default_matmul_precision("highest"):
        # float32 solves in DCM coordinates: the same optimum as eq. (13), but a QP that float32
        # can represent (see build_qp). float64 keeps the paper's coordinates: on 1 of 64 midpoint
        # recover_one states the float64 IPM stops 3e-5 off in the foothold of the DCM QP.
        single = jnp.result_type(state.com, state.com_vel, params.weights) == jnp.float32
        H, g, G, h, sched, (mx, my) = build_qp(state, params, config,
                                                coordinates="dcm" if single else "paper")
        # a warm start is in paper coordinates: float32 (DCM coordinates) starts cold
        sol = solve_qp(H, g, G, h, config.solver, layout=qp_layout(config), init=None if single else init)
        N, M = config.N, config.M
        n_a = config.n_axis
        zx, zy = sol.z[:n_a], sol.z[n_a:]
        col = lambda A, b, z: A @ z + b
        stack = lambda f: jnp.stack([f(mx, zx), f(my, zy)], axis=-1)
        cop = stack(lambda mp, z: col(mp.cop_A, mp.cop_b, z))
        com = stack(lambda mp, z: col(mp.com_A, mp.com_b, z))
        vel = stack(lambda mp, z: col(mp.vel_A, mp.vel_b, z))
        acc = stack(lambda mp, z: col(mp.acc_A, mp.acc_b, z))
        feet = jnp.stack([zx[N : N + M], zy[N : N + M]], axis=-1)
        Ts = jnp.stack([zx[N + M], zy[N + M]])
    return Plan(z=to_paper(sol.z, (mx, my), config), cop=cop, com=com, com_vel=vel, com_acc=acc, footholds=feet,
                step_durations=Ts, step_duration=jnp.min(Ts), status=sol.status, schedule=sched,
                swapped=jnp.zeros((), bool))


def plan_on_duration(state: GaitState, n_samples, params: Params, config: MPCConfig, init=None) -> Plan:
    """The fixed-timing plan with the current step lasting n_samples (() int) samples of config.T, its
    step durations reported as n_samples T [s]: how the timings that choose a duration themselves
    (`flexjax.step_search`, `flexjax.dcm_timing`) plan on it. Arguments otherwise as `plan_unchecked`."""
    pl = plan_unchecked(state.replace(n_step=n_samples), params, config.replace(timing="fixed", swing_choice=False),
                        init)
    Ts = jnp.full((2,), n_samples * config.T, pl.com.dtype)
    return dataclasses.replace(pl, step_durations=Ts, step_duration=Ts[0])


def plan(state: GaitState, params: Params, config: MPCConfig, init=None) -> Plan:
    """One solve of the flexible MPC (eqs. 4-25) for one instance.

    Args:
        state: `GaitState` (see its shapes). Batch with `jax.vmap`.
        params: `Params` (Table 2 by default).
        config: static `MPCConfig`.
        init: optional (n_var,) starting guess in the layout of `Plan.z`, e.g. the previous plan
            advanced by one sample (`advance_solution(prev.z, state, config)`); ignored where not
            finite and for float32 plans. Changes where the solver starts, not the plan.

    Returns:
        `Plan`. Differentiable with respect to the float leaves of `state` and `params`.

    Shapes, NaN and contradictory limits raise `flexjax.FlexjaxError` here, before any compilation,
    when the inputs are concrete; under a trace they are checked for shape only and traced NaN
    comes back as status BAD_INPUT.
    """
    validate_params(params, config, batch_ndim=0)
    validate_state(state, config, batched=False)
    if init is not None and jnp.shape(init) != (config.n_var,):
        raise StateError(f"init must have shape ({config.n_var},) (the layout of Plan.z), got {jnp.shape(init)}")
    return _plan_compiled(state, params, config, init)


_plan_compiled = jax.jit(plan_unchecked, static_argnums=2)
