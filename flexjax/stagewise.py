"""The flexible MPC's QP (eq. 11) in stage-wise form, for the Riccati solver (`flexjax.qp.riccati`).

`build_qp` (`flexjax.mpc`) condenses the LIP dynamics into dense maps of the decision vector; here
the same QP is written over the stages j = 0..N-1 of the horizon, with the state

    x_j = [c_x, c_dot_x, p_x, f_x1..f_xM,  c_y, c_dot_y, p_y, f_y1..f_yM]   (nx = 2 (3 + M))

at t = jT (p: the CoP applied during the previous sample, p_{j-1}; f: the planned footholds,
constant over the horizon and free at j = 0), the input u_j = [u_x, u_y] (the CoP changes of
eq. 13, p_j = p_{j-1} + u_j) and the footholds as free parameters. The dynamics are the sampled
LIP (eq. 3, `lip.discretise`) with the CoP held over each sample. Costs and limits come from the
same description as the condensed form (`flexjax.problem.GaitProblem`), so both forms are one QP: its optimum is the
same (tested against quadprog on `build_qp`'s QP).

The step durations T_xstep, T_ystep enter no other term of the QP (eq. 25 bounds them, a6 pulls
them to t_step): each is the 1-D minimiser clip(t_step, t_min, t_hi) (t_step without bounds for
fixed timing), computed in closed form here rather than carried through the recursion.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from flexjax import lip
from flexjax.config import MPCConfig, Params
from flexjax.problem import describe
from flexjax.qp.stage_qp import StageQP, rollout, split_z


def state_size(M: int) -> int:
    """Per-axis state size 3 + M (c, c_dot, p_prev, f_1..f_M)."""
    return 3 + M


def build(state, params: Params, config: MPCConfig):
    """The stage-wise QP of one instance.

    Args:
        state: `flexjax.GaitState`; params: `Params`; config: static `MPCConfig`.

    Returns:
        (qp: `StageQP` with z = [u_0..u_{N-1} (each [u_x, u_y]), f_x1..f_xM, f_y1..f_yM],
         schedule, step_durations (2,) [s] (closed form, see the module docstring)).
        Differentiable in the float leaves of `state` and `params`.
    """
    N, M, T = config.N, config.M, config.T
    dtype = jnp.result_type(state.com, state.com_vel, params.weights, float)
    omega = params.omega
    prob = describe(state, params, config, dtype)
    sched = prob.sched
    na = state_size(M)
    nx, nu, nf = 2 * na, 2, 2 * M
    Al, Bl = (v.astype(dtype) for v in lip.discretise(omega, T, config.discretisation))

    # dynamics, per axis block [c, c_dot, p, f]: (c, c_dot)' = A_lip (c, c_dot) + B_lip (p + u),
    # p' = p + u, f' = f
    Aa = jnp.zeros((na, na), dtype).at[:2, :2].set(Al).at[:2, 2].set(Bl).at[2, 2].set(1.0)
    Aa = Aa.at[3:, 3:].set(jnp.eye(M, dtype=dtype))
    Ba = jnp.zeros((na,), dtype).at[:2].set(Bl).at[2].set(1.0)
    A = jnp.zeros((nx, nx), dtype).at[:na, :na].set(Aa).at[na:, na:].set(Aa)
    B = jnp.zeros((nx, nu), dtype).at[:na, 0].set(Ba).at[na:, 1].set(Ba)
    Ef = jnp.zeros((nx, nf), dtype).at[3:na, :M].set(jnp.eye(M, dtype=dtype)).at[na + 3:, M:].set(jnp.eye(M, dtype=dtype))
    x0 = jnp.zeros((nx,), dtype)
    for a in range(2):
        x0 = x0.at[a * na:a * na + 3].set(jnp.stack([state.com[a], state.com_vel[a], state.cop[a]]).astype(dtype))

    e_x = lambda i: jnp.zeros((nx,), dtype).at[i].set(1.0)
    e_u = lambda i: jnp.zeros((nu,), dtype).at[i].set(1.0)

    def feet_x(a, w):
        """x-part of w[2:] . (f_1..f_M) of axis a (w over the extended F, (M + 2,) or (N, M + 2))."""
        sel = jnp.zeros((M, nx), dtype).at[jnp.arange(M), a * na + 3 + jnp.arange(M)].set(1.0)
        return w[..., 2:] @ sel

    known = [prob.feet_fixed[:2, a] for a in range(2)]  # f_{-1}, f_0
    Q = jnp.zeros((nx, nx), dtype)
    S = jnp.zeros((nu, nx), dtype)
    R = jnp.zeros((nu, nu), dtype)
    q = jnp.zeros((N, nx), dtype)
    r = jnp.zeros((N, nu), dtype)
    Hf = jnp.zeros((nf, nf), dtype)
    gf = jnp.zeros((nf,), dtype)
    step_T = []
    C_rows, D_rows, lo_rows, hi_rows = [], [], [], []
    Cf_rows, lof, hif = [], [], []
    fixed = config.timing == "fixed"
    for a in range(2):
        o = a * na
        lim, tm = prob.axes[a].limits, prob.axes[a].terms
        # residuals rho_x . x_j + rho_u . u_j - target_j (objectives.AxisTerms)
        terms = [
            (A[o] - feet_x(a, tm.pos_feet), B[o], tm.pos_target + tm.pos_feet[:2] @ known[a], tm.w_pos),
            (A[o + 1], B[o + 1], tm.vel_target, tm.w_vel),
            # acceleration at t_{j+1}: omega^2 (c_{j+1} - p_j), p_j = x_j[p] + u_j
            (omega**2 * (A[o] - e_x(o + 2)), omega**2 * (B[o] - e_u(a)), jnp.zeros((N,), dtype), tm.w_acc),
            (jnp.zeros((nx,), dtype), e_u(a), jnp.zeros((N,), dtype), tm.w_du),
        ]
        for rx, ru, tgt, w in terms:
            Q = Q + w * jnp.outer(rx, rx)
            S = S + w * jnp.outer(ru, rx)
            R = R + w * jnp.outer(ru, ru)
            q = q - w * tgt[:, None] * rx[None, :]
            r = r - w * tgt[:, None] * ru[None, :]
        # footholds: w_feet |feet_rows[:, 2:] f_a + feet_rows[:, :2] . (f_{-1}, f_0) - target|^2
        Rf = jnp.zeros((M, nf), dtype).at[:, a * M:(a + 1) * M].set(tm.feet_rows[:, 2:])
        cf = tm.feet_rows[:, :2] @ known[a] - tm.feet_target
        Hf = Hf + tm.w_feet * Rf.T @ Rf
        gf = gf + tm.w_feet * Rf.T @ cf
        # step duration: min w_T (T - t_step)^2 on [t_min, t_hi] (variable timing)
        step_T.append(tm.t_target if fixed else jnp.clip(tm.t_target, params.t_step_min, lim.t_hi))
        # CoP rows (eqs. 16, 22): p_j - ref_j . F in [lo_j, hi_j]; p_j = x_j[p] + u_j
        cop = prob.axes[a].cop
        ref, lo, hi, active = cop.ref, cop.lo, cop.hi, cop.active
        act = active.astype(dtype)[:, None]
        c0 = ref[:, :2] @ known[a]
        C_rows.append(act * (e_x(o + 2)[None, :] - feet_x(a, ref)))
        D_rows.append(act * e_u(a)[None, :])
        lo_rows.append(jnp.where(active, lo + c0, -1.0))
        hi_rows.append(jnp.where(active, hi + c0, 1.0))
        # step rows (eqs. 23, 24): f_i - f_{i-1} in [lo_step, hi_step]; f_0 known
        i = jnp.arange(M)
        D_f = jnp.zeros((M, nf), dtype).at[i, a * M + i].set(1.0).at[i[1:], a * M + i[:-1]].set(-1.0)
        shift = jnp.zeros((M,), dtype).at[0].set(known[a][1])
        Cf_rows.append(D_f)
        lof.append(lim.lo_step + shift)
        hif.append(lim.hi_step + shift)
    if prob.coupled:
        # eqs. (17)-(20) or the hull's slab: u_hat . (p_j - mid_j . F) in [lo, hi] at double-support samples
        dirs, mid, active = prob.coupled
        act = active.astype(dtype)[:, None]
        for u_hat, lo, hi in dirs:
            Cr = sum(u_hat[:, a:a + 1] * (e_x(a * na + 2)[None, :] - feet_x(a, mid)) for a in range(2))
            c0 = sum(u_hat[:, a] * (mid[:, :2] @ known[a]) for a in range(2))
            C_rows.append(act * Cr)
            D_rows.append(act * u_hat)
            lo_rows.append(jnp.where(active, lo + c0, -1.0))
            hi_rows.append(jnp.where(active, hi + c0, 1.0))
    qp = StageQP(
        A=A, B=B, x0=x0, Ef=Ef, Q=0.5 * (Q + Q.T), S=S, R=0.5 * (R + R.T), q=q, r=r,
        Hf=0.5 * (Hf + Hf.T), gf=gf,
        C=jnp.stack(C_rows, axis=1), D=jnp.stack(D_rows, axis=1),
        lo=jnp.stack(lo_rows, axis=1), hi=jnp.stack(hi_rows, axis=1),
        Cf=jnp.concatenate(Cf_rows, axis=0), lof=jnp.concatenate(lof), hif=jnp.concatenate(hif),
    )
    return qp, sched, jnp.stack(step_T)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class StageTrajectory:
    """The plan quantities of a solution of `build`'s QP: u (N, 2) the CoP changes, cop (N, 2) [m],
    com, com_vel (N, 2) at t = T..NT, com_acc (N, 2) (the left limit omega^2 (c_{j+1} - p_j) at
    t_{j+1}), footholds (M, 2)."""

    u: jax.Array
    cop: jax.Array
    com: jax.Array
    com_vel: jax.Array
    com_acc: jax.Array
    footholds: jax.Array


def trajectory(qp: StageQP, z, omega, config: MPCConfig) -> StageTrajectory:
    """The `StageTrajectory` of a solution z of `build`'s QP. Differentiable in qp, z and omega."""
    M = config.M
    na = state_size(M)
    u, f = split_z(qp, z)
    x = rollout(qp, u, f)
    pick = lambda xs, i: jnp.stack([xs[:, i], xs[:, na + i]], axis=-1)
    # p_j = p_{-1} + sum_{i<=j} u_i (eq. 13), not read off the rollout: the CoP does not depend on
    # the CoM, and stays finite when the measured CoM is not
    cop = jnp.stack([qp.x0[2], qp.x0[na + 2]]) + jnp.cumsum(u, axis=0)
    com = pick(x[1:], 0)
    return StageTrajectory(u=u, cop=cop, com=com, com_vel=pick(x[1:], 1), com_acc=omega**2 * (com - cop),
                           footholds=jnp.stack([f[:M], f[M:]], axis=-1))


def to_paper(u, footholds, step_durations, config: MPCConfig):
    """The paper's decision vector [u_x, x_f, T_x, u_y, y_f, T_y] (2(N+M+1),) (`Plan.z`) from
    u (N, 2), footholds (M, 2) and step_durations (2,)."""
    return jnp.concatenate([jnp.concatenate([u[:, a], footholds[:, a], step_durations[a:a + 1]]) for a in range(2)])


def from_paper(z_paper, config: MPCConfig):
    """The inverse of `to_paper` restricted to the QP's variables: z (N 2 + 2 M,) of `build`
    from a `Plan.z` (e.g. a warm start, `flexjax.mpc.advance_solution`)."""
    N, M, n_a = config.N, config.M, config.n_axis
    zx, zy = z_paper[:n_a], z_paper[n_a:]
    u = jnp.stack([zx[:N], zy[:N]], axis=-1).reshape(-1)
    return jnp.concatenate([u, zx[N:N + M], zy[N:N + M]])
