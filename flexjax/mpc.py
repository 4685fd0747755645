"""One solve of the flexible MPC: state + params + config -> QP (eq. 11) -> Plan.

`plan(state, params, config)` handles one instance; batch it with `jax.vmap` and compile it with
`jax.jit` (config static). It is differentiable (reverse mode) with respect to the floating-point
leaves of `state` and `params` through the implicit gradients of the QP solve.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from flexjax import constraints, objectives
from flexjax.condensed import axis_maps, axis_maps_dcm
from flexjax.config import MPCConfig, Params, validate_params
from flexjax.exceptions import ConfigError, StateError
from flexjax.phases import Schedule, schedule
from flexjax.qp import Layout, solve_qp


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class GaitState:
    """What the MPC measures at a solve. Lengths in [m], velocities in [m/s], world frame.

    Attributes:
        com: (2,) CoM position (x, y).
        com_vel: (2,) CoM velocity.
        cop: (2,) CoP applied during the last sample.
        stance: (2,) stance foot f_0 (the newest foot on the ground).
        other: (2,) the other foot f_{-1} (on the ground in double support, then swinging).
        k: () int, samples elapsed in the current step.
        n_step: () int, current step duration in samples.
        feet_plan: (M, 2) footholds f_1..f_M of the previous plan (they fix the rotation of the
            rotated double-support box, eq. 20).
    """

    com: jax.Array
    com_vel: jax.Array
    cop: jax.Array
    stance: jax.Array
    other: jax.Array
    k: jax.Array
    n_step: jax.Array
    feet_plan: jax.Array

    def replace(self, **kw) -> "GaitState":
        return dataclasses.replace(self, **kw)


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


def sample_counts(params: Params, T: float):
    """Integer sample counts (nominal step, double support, minimum and maximum step) at period T."""
    r = lambda x: jnp.round(x / T).astype(jnp.int32)
    return r(params.t_step), r(params.t_double), r(params.t_step_min), r(params.t_step_max)


def nominal_feet_plan(stance, other, params: Params, M: int):
    """Footholds of a nominal gait from the current feet: (M, 2) [m].

    Stride v_ref * t_step on both axes plus the alternating lateral width (eq. 12's references),
    starting on the side of the other foot.
    """
    side = jnp.where(other[1] >= stance[1], 1.0, -1.0)
    i = jnp.arange(1, M + 1)
    stride = params.v_ref * params.t_step
    x = stance[0] + stride[0] * i
    # lateral: alternate between the stance line and stance + side * width
    y = stance[1] + stride[1] * i + params.step_width * side * (i % 2 == 1)
    return jnp.stack([x, y], axis=-1)


def initial_state(params: Params, config: MPCConfig, *, com=(0.0, 0.0), com_vel=(0.0, 0.0),
                  stance=(0.0, -0.1), other=(0.0, 0.1), cop=None, dtype=None) -> GaitState:
    """A gait state at the start of a step (double support), with a nominal previous plan.

    The paper's walking scenario starts from x0 = [0, 0.2, 0, 0, 0 | 0, 0, 0, 0.1, -0.1]:
    CoM at rest at the origin except c_dot_x = 0.2 m/s, feet at y = +-0.1.
    """
    dtype = dtype or jnp.result_type(float)
    f = lambda v: jnp.asarray(v, dtype)
    stance_, other_ = f(stance), f(other)
    cop_ = f(cop) if cop is not None else 0.5 * (stance_ + other_)
    n_step = sample_counts(params, config.T)[0]
    return GaitState(
        com=f(com), com_vel=f(com_vel), cop=cop_, stance=stance_, other=other_,
        k=jnp.asarray(0, jnp.int32), n_step=jnp.asarray(n_step, jnp.int32),
        feet_plan=nominal_feet_plan(stance_, other_, params.astype(dtype), config.M).astype(dtype),
    )


def validate_state(state: GaitState, config: MPCConfig) -> None:
    """Shape and finiteness checks (concrete values only) before compilation."""
    if not isinstance(state, GaitState):
        raise StateError(f"state must be a flexjax.GaitState, got {type(state).__name__}")
    shapes = {"com": (2,), "com_vel": (2,), "cop": (2,), "stance": (2,), "other": (2,), "k": (),
              "n_step": (), "feet_plan": (config.M, 2)}
    for name, shape in shapes.items():
        s = tuple(np.shape(getattr(state, name)))
        if s[len(s) - len(shape):] != shape or len(s) < len(shape):
            raise StateError(f"state.{name} must have shape {shape} (plus batch dims), got {s}")
        a = getattr(state, name)
        if not isinstance(a, jax.core.Tracer) and not np.all(np.isfinite(np.asarray(a, dtype=float))):
            raise StateError(f"state.{name} contains NaN or inf")


def axis_setup(state: GaitState, params: Params, config: MPCConfig, a: int) -> dict:
    """The references and limits of axis `a` (0: x, 1: y) that both QP forms (`build_qp`,
    `flexjax.stagewise.build`) use: foothold offsets (M,) and the recovery offset (eqs. 12, 26),
    step bounds lo_step, hi_step (M,) (eqs. 23, 24), the single-support CoP box (ss_lo, ss_hi),
    the midpoint half-width ds_half (eq. 22) and the step-duration bound t_hi (eq. 25, with
    t_min <= T_step <= t_max). Lengths [m], times [s]."""
    M = config.M
    m = params.cop_margins
    side = jnp.where(state.other[1] >= state.stance[1], 1.0, -1.0)  # sign(y_s0 - y_f0)
    steps = jnp.arange(1, M + 1)
    step_side = side * jnp.where(steps % 2 == 1, 1.0, -1.0)  # side of f_i relative to f_{i-1}
    if a == 0:
        out = dict(offsets=jnp.full((M,), params.v_ref[0] * params.t_step), rec_off=0.0,
                   lo_step=jnp.full((M,), -params.step_max[0]), hi_step=jnp.full((M,), params.step_max[0]),
                   ss_lo=-m[0], ss_hi=m[1], ds_half=params.ds_midpoint[0])
    else:
        out = dict(offsets=params.v_ref[1] * params.t_step + params.step_width * step_side,
                   rec_off=params.step_width * side,
                   lo_step=jnp.where(step_side > 0, params.lateral_min, -params.step_max[1]),
                   hi_step=jnp.where(step_side > 0, params.step_max[1], -params.lateral_min),
                   ss_lo=-m[2], ss_hi=m[3], ds_half=params.ds_midpoint[1])
    # eq. (25): |c_dot_0| T_step <= Delta_d, with t_min <= T_step <= t_max
    out["t_hi"] = jnp.clip(params.step_max[a] / jnp.maximum(jnp.abs(state.com_vel[a]), 1e-9),
                           params.t_step_min, params.t_step_max)
    return out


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
    omega = params.omega
    n_nom, n_ds, _, _ = sample_counts(params, T)
    sched = schedule(state.k, state.n_step, n_ds, N, M)
    fixed = config.timing == "fixed"
    axes, sizes = [], []  # sizes: row counts of the two-sided blocks [A; -A], in order
    for a in range(2):
        maps = make_maps(
            jnp.stack([state.com[a], state.com_vel[a]]), state.cop[a], state.other[a],
            state.stance[a], omega, T, N, M, config.discretisation,
        )
        lim = axis_setup(state, params, config, a)
        offsets, rec_off, lo_step, hi_step = lim["offsets"], lim["rec_off"], lim["lo_step"], lim["hi_step"]
        ss_lo, ss_hi, ds_half, t_hi = lim["ss_lo"], lim["ss_hi"], lim["ds_half"], lim["t_hi"]
        H, g = objectives.axis_cost(
            maps, weights=params.weights, v_ref=params.v_ref[a], foot_offsets=offsets,
            recovery_offset=rec_off, t_step=params.t_step, T=T, N=N, M=M,
            objective=config.objective, cost_scaling=config.cost_scaling,
        )
        blocks = [
            constraints.cop_axis(maps, sched, ss_lo=ss_lo, ss_hi=ss_hi, ds_half=ds_half,
                                 ds_form=config.ds_form, M=M),
            constraints.steps_axis(maps, lo=lo_step, hi=hi_step),
            constraints.step_time_axis(maps, lo=params.t_step_min, hi=t_hi, active=not fixed, N=N, M=M),
        ]
        Ga = jnp.concatenate([b[0] for b in blocks], axis=0)
        ha = jnp.concatenate([b[1] for b in blocks])
        sizes += [b[0].shape[0] for b in blocks]
        axes.append((maps, H, g, Ga, ha))
    (mx, Hx, gx, Gx, hx), (my, Hy, gy, Gy, hy) = axes
    n_a = config.n_axis
    Z = jnp.zeros((n_a, n_a), Hx.dtype)
    H = jnp.block([[Hx, Z], [Z, Hy]])
    g = jnp.concatenate([gx, gy])
    G = jnp.block([[Gx, jnp.zeros((Gx.shape[0], n_a), Gx.dtype)],
                   [jnp.zeros((Gy.shape[0], n_a), Gy.dtype), Gy]])
    h = jnp.concatenate([hx, hy])
    if config.ds_form == "rotated":
        feet_fixed = jnp.concatenate([state.other[None], state.stance[None], state.feet_plan], axis=0)
        Gr, hr = constraints.rotated_ds(mx, my, sched, feet_fixed, params.ds_rotated, M)
        G = jnp.concatenate([G, Gr], axis=0)
        h = jnp.concatenate([h, hr])
        sizes += [Gr.shape[0] // 2] * 2
    # Every block is two-sided, [A_b; -A_b]: order the rows as [A; -A] over all blocks, so the
    # solver can work with A alone (`qp_layout`).
    order = constraints.mirrored_order(sizes)
    assert sum(sizes) // 2 == sum(b[0] for b in qp_layout(config).blocks)
    return H, g, G[order], h[order], sched, (mx, my)


def qp_layout(config: MPCConfig) -> Layout:
    """Static layout of `build_qp`'s G (m, n): G = [A; -A], and A's rows are the N + M + 1 rows of
    the x axis (CoP, steps, step time; columns of z_x), the same of the y axis (columns of z_y),
    then the 2N rotated double-support rows over both axes (`ds_form="rotated"` only)."""
    N, M, n_a = config.N, config.M, config.n_axis
    blocks = ((N + M + 1, 0, n_a), (N + M + 1, n_a, 2 * n_a))
    if config.ds_form == "rotated":
        blocks += ((2 * N, 0, 2 * n_a),)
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
    """The decision vector z (n,) of a float64 plan (paper coordinates, `Plan.z`) advanced by one
    sample to the next solve's `state`, as its starting guess (`SolverConfig.warm_start`): per axis
    the CoP changes shift by one (the last repeats 0), the footholds are `state.feet_plan` (the
    previous plan's footholds as the next solve sees them: after a landing f_1 dropped and the
    nominal next foothold appended, see `flexjax.simulate`), the step duration is kept."""
    N, M, n_a = config.N, config.M, config.n_axis
    feet = jnp.asarray(state.feet_plan, z.dtype)

    def one(za, feet_a):
        u = jnp.concatenate([za[1:N], jnp.zeros((1,), za.dtype)])
        return jnp.concatenate([u, feet_a, za[N + M:]])

    return jnp.concatenate([one(z[:n_a], feet[:, 0]), one(z[n_a:], feet[:, 1])])


def _plan_stagewise(state: GaitState, params: Params, config: MPCConfig, init=None) -> Plan:
    """`_plan` with the Riccati backend: the stage-wise form of the same QP (`flexjax.stagewise`),
    solved in O(N) per iteration (`flexjax.qp.riccati`)."""
    from flexjax import stagewise
    from flexjax.qp import riccati

    qp, sched, Ts = stagewise.build(state, params, config)
    z0 = None if init is None else stagewise.from_paper(jnp.asarray(init, qp.Q.dtype), config)
    z, _, _, status = riccati.solve_stage_qp(qp, iterations=config.solver.iterations, tol=config.solver.tol, init=z0)
    tr = stagewise.trajectory(qp, z, params.omega, config)
    return Plan(z=stagewise.to_paper(tr["u"], tr["footholds"], Ts, config), cop=tr["cop"], com=tr["com"],
                com_vel=tr["com_vel"], com_acc=tr["com_acc"], footholds=tr["footholds"], step_durations=Ts,
                step_duration=jnp.min(Ts), status=status, schedule=sched)


def _plan(state: GaitState, params: Params, config: MPCConfig, init=None) -> Plan:
    if config.solver.backend == "riccati":
        with jax.default_matmul_precision("highest"):
            return _plan_stagewise(state, params, config, init)
    with jax.default_matmul_precision("highest"):
        # float32 solves in DCM coordinates: the same optimum as eq. (13), but a QP that float32
        # can represent (see build_qp). float64 keeps the paper's coordinates: on 1 of 64 midpoint
        # recover_one states the float64 IPM stopped 3e-5 off in the foothold of the DCM QP.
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
                step_durations=Ts, step_duration=jnp.min(Ts), status=sol.status, schedule=sched)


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
    validate_params(params, config)
    validate_state(state, config)
    if init is not None and jnp.shape(init) != (config.n_var,):
        raise StateError(f"init must have shape ({config.n_var},) (the layout of Plan.z), got {jnp.shape(init)}")
    return _plan_jit(state, params, config, init)


_plan_jit = jax.jit(_plan, static_argnums=2)
_plan_jit.__doc__ = "plan() without the Python-side validation (for use inside jit/vmap/scan)."
