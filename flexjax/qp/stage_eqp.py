"""The equality-constrained QP of a `StageQP` on an active set, exactly in O(N) (`eqp`), and the
active-set polish built on it (`polish`): it finishes every Riccati solve (`flexjax.qp.riccati`)
and solves the adjoint system of its implicit gradients (`flexjax.qp.stage_solve`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from flexjax.qp import active_set, small
from flexjax.qp.rows import mm
from flexjax.qp.stage_qp import (SEQUENTIAL, Recursion, StageQP, feedback_rollout, lagrangian_gradient,
                                 row_bounds, row_values, split_rows, split_z)


def refined_eqp(qp: StageQP, up, low, steps: int, rec: Recursion = SEQUENTIAL):
    """`eqp` followed by `steps` (static) rounds of iterative refinement in the working precision.
    Each round solves the EQP of the correction on the same active set: linear term the condensed
    stationarity residual, zero initial state, bounds shifted by the current row values; and adds
    it. Returns (z (n,), y (r,), x (N + 1, nx), psi0 (nx,)) as `eqp`; the correction's states add to
    x (the dynamics are linear, and the correction's x0 is 0, so its states start at Ef df).

    psi0 is the first EQP's, without the corrections' (exact in exact arithmetic, where they are
    zero): the residual a round corrects is computed by the open-loop adjoint recursion (A^T over
    the horizon), whose float32 rounding grows as e^{omega t} along it; its correction improves z
    and y but spoils the costate (measured: d/dx0 of float32 gradients 9.7e-3 off with
    the correction's psi0 added, 5.1e-4 without)."""
    z, y, x, psi0 = eqp(qp, up, low, rec)
    act = up | low
    for _ in range(steps):
        u, f = split_z(qp, z)
        rd_u, rd_f = split_z(qp, lagrangian_gradient(qp, x, u, f, jnp.where(act, y, 0.0), rec=rec))
        a_s, a_f = split_rows(qp, row_values(qp, x, u, f))
        correction = dataclasses.replace(qp, x0=jnp.zeros_like(qp.x0), q=jnp.zeros_like(qp.q), r=rd_u, gf=rd_f,
                                         hi=qp.hi - a_s, lo=qp.lo - a_s, hif=qp.hif - a_f, lof=qp.lof - a_f)
        dz, dy, dx, _ = eqp(correction, up, low, rec)
        z, y, x = z + dz, y + dy, x + dx
    return z, y, x, psi0


def eqp(qp: StageQP, up, low, rec: Recursion = SEQUENTIAL):
    """The equality-constrained QP on an active set, exactly, in O(N): every active stage row is
    met through the stage's input (u_j on the affine set D_A u = b_A - C_A x_j, the rest of u_j
    free; `up`/`low` (r,) select the upper or lower bound of each two-sided row), the active
    parameter rows through the small KKT system of f. Returns (z (n,), y (r,), x (N + 1, nx),
    psi0 (nx,)) with y the net multipliers (upper minus lower side) from stationarity, x the states
    of z (from the forward pass, the same operations as `rollout`) and psi0 the costate at stage 0,
    the gradient of the EQP's optimal value in x_0: P_0 x_0 + p_0 from the Riccati recursion, whose
    closed-loop propagation keeps float32 rounding bounded where the open-loop sum
    sum_j (A^T)^j (Q x_j + S^T u_j + q_j + C_A^T y_j) amplifies it as e^{omega t}.

    A stage whose active rows do not determine u_j's constrained part consistently (more active
    rows than independent input directions, or rows with D_j = 0) is met in the least-squares
    sense; the caller keeps the candidate only if its KKT error is smaller."""
    N, nx, nu, nf, k, kf = qp.dims
    dtype = qp.Q.dtype
    A, B = qp.A, qp.B
    act = (up | low).astype(dtype)
    hi, lo = row_bounds(qp)
    bound = jnp.where(up, hi, lo) * act
    a_s, a_f = split_rows(qp, act)
    b_s, b_f = split_rows(qp, bound)
    eye = jnp.eye(nu, dtype=dtype)

    def stage_proj(Cj, Dj, aj, bj):
        DA, CA = aj[:, None] * Dj, aj[:, None] * Cj
        # rank cut at 1e-10 in float64, 1e3 eps in float32 (1e-10 keeps rounding noise as rank there)
        Mp, Pn = small.pinv_and_null_projector(mm(DA.T, DA), max(1e-10, 1e3 * float(jnp.finfo(dtype).eps)))
        return DA, CA, Mp, Pn, -mm(Mp, mm(DA.T, CA)), mm(Mp, mm(DA.T, bj))

    # every stage's projection once, shared by the backward pass and the costate (independent
    # across stages, so one batched evaluation outside the sequential scans)
    DA, CA, Mp, Pn, Fx, f0 = jax.vmap(stage_proj)(qp.C, qp.D, a_s, b_s)

    def back(carry, stage):
        P, p = carry
        qj, rj, Pn, Fx, f0 = stage
        Quu = qp.R + mm(B.T, mm(P, B))
        Qux = qp.S + mm(B.T, mm(P, A))
        Qxx = qp.Q + mm(A.T, mm(P, A))
        qu, qx = rj + mm(B.T, p), qj + mm(A.T, p)
        # Pn Quu Pn on Pn's range, a multiple of the identity on its complement: Hv^-1 maps Pn's
        # range as (Pn Quu Pn)^+ whatever the multiple; tr(Quu) / nu keeps Hv as well conditioned
        # as Quu (the identity would make cond(Hv) ~ |Quu|, which costs accuracy in float32)
        Hv = mm(Pn, mm(Quu, Pn)) + (jnp.trace(Quu) / nu) * (eye - Pn)
        Hv_inv = small.spd_inverse(Hv)
        Kv = -mm(Hv_inv, mm(Pn, mm(Quu, Fx) + Qux))
        kv = -mm(Hv_inv, mm(Pn, mm(Quu, f0) + qu))
        K, kk = Fx + mm(Pn, Kv), f0 + mm(Pn, kv)
        QK = mm(Qux.T, K)
        Pn_ = Qxx + QK + QK.T + mm(K.T, mm(Quu, K))
        pn = qx + mm(Qux.T, kk) + mm(K.T, mm(Quu, kk)) + mm(K.T, qu)
        return (0.5 * (Pn_ + Pn_.T), pn), (K, kk)

    stages = (qp.q, qp.r, Pn, Fx, f0)
    (P0, p0), (K, kk) = jax.lax.scan(back, (jnp.zeros_like(qp.Q), jnp.zeros_like(qp.x0)), stages,
                                     reverse=True, unroll=rec.unroll)
    # parameters: min 1/2 f^T (Hf + Ef^T P0 Ef) f + (gf + Ef^T (P0 x0 + p0))^T f on Cf_A f = b_A
    Pf = qp.Hf + mm(qp.Ef.T, mm(P0, qp.Ef))
    lf = qp.gf + mm(qp.Ef.T, mm(P0, qp.x0) + p0)
    CfA = a_f[:, None] * qp.Cf
    KKT = jnp.block([[0.5 * (Pf + Pf.T), CfA.T], [CfA, -jnp.diag(1.0 - a_f)]])
    w = small.solve(KKT, jnp.concatenate([-lf, b_f])[:, None])[:, 0]
    f, yf = w[:nf], w[nf:]
    u, x = feedback_rollout(A, B, qp.x0 + mm(qp.Ef, f), K, kk, rec)
    psi0 = mm(P0, x[0]) + p0

    # net multipliers of the active stage rows from u-stationarity, backward with the costate:
    # D_A^T y_j = -(R u_j + S x_j + r_j + B^T psi_{j+1}), psi_j = Q x_j + S^T u_j + q_j + C_A^T y_j + A^T psi_{j+1}
    def costate(psi, stage):
        xj, uj, qj, rj, DAj, CAj, Mpj = stage
        gu = mm(qp.R, uj) + mm(qp.S, xj) + rj + mm(B.T, psi)
        y = -mm(DAj, mm(Mpj, gu))
        return mm(qp.Q, xj) + mm(qp.S.T, uj) + qj + mm(CAj.T, y) + mm(A.T, psi), y

    _, ys = jax.lax.scan(costate, jnp.zeros_like(qp.x0), (x[:-1], u, qp.q, qp.r, DA, CA, Mp),
                         reverse=True, unroll=rec.unroll)
    return jnp.concatenate([u.reshape(-1), f]), jnp.concatenate([ys.reshape(-1), yf]), x, psi0


def polish(qp: StageQP, z, s, lam, error_of, *, passes: int = 4, refine: int = 0, accept=0.0,
           break_cycles: bool = False, rec: Recursion = SEQUENTIAL):
    """Active-set polishing of an IPM point (z (n,), s, lam (2 r,)): the driver
    `flexjax.qp.active_set.polish` (as `flexjax.qp.ipm.polish`) over the stage-wise exact EQP
    (`eqp`, with `refine` rounds of refinement). The set codes each of the r rows as 0 (inactive),
    1 (upper side active) or 2 (lower side); it starts from {net multiplier > slack}, and each pass
    solves the EQP and moves the set by the primal-dual active-set step (add violated rows, drop
    negative multipliers). `break_cycles` (static): the driver's cycle guard, which float32 needs
    (measured on a Herdt-size state: the simultaneous step went through 7 sets, none the
    optimum's, the solve ending on one 7.9e-2 off with a float32 KKT error of 1.0e-7; with the
    cycles broken, 1.9e-6).

    `error_of(z, s, lam, x=None)`: the KKT error of a point; x (N + 1, nx) its states where known
    (each candidate's come from its EQP's forward pass: no rollout beyond the EQP solves).
    Returns (z, s, lam, err) as the driver chooses them (`accept` as there). In float32 the KKT
    error stops resolving the solution at ~1e-6: IPM points and wrong active sets with that error
    were measured 1e-2 to 0.3 (relative) off, while the fixed point was within 3e-5."""
    r = qp.n_rows
    dtype = qp.Q.dtype
    hi, lo = row_bounds(qp)
    floor = jnp.finfo(dtype).eps * (1.0 + jnp.maximum(jnp.max(jnp.abs(hi)), jnp.max(jnp.abs(lo))))

    def solve_set(code, _):
        up, low = code == 1, code == 2
        zc, y, xc, _ = refined_eqp(qp, up, low, refine, rec)
        uc, fc = split_z(qp, zc)
        a = row_values(qp, xc, uc, fc)
        on_up, on_low = up & (y > 0), low & (y < 0)
        lam_c = jnp.concatenate([jnp.where(up, jnp.maximum(y, 0.0), 0.0), jnp.where(low, jnp.maximum(-y, 0.0), 0.0)])
        s_c = jnp.concatenate([jnp.where(on_up, 0.0, jnp.maximum(hi - a, floor)),
                               jnp.where(on_low, 0.0, jnp.maximum(a - lo, floor))])
        up_n = jnp.where(up, y, 0.0) + (a - hi) > 0
        low_n = (jnp.where(low, -y, 0.0) + (lo - a) > 0) & ~up_n
        wrong = jnp.maximum(jnp.abs(jnp.where(up | low, y, 0.0)), jnp.maximum(a - hi, lo - a))
        proposed = up_n.astype(jnp.int8) + 2 * low_n.astype(jnp.int8)
        return active_set.Candidate((zc, s_c, lam_c), error_of(zc, s_c, lam_c, xc), proposed, wrong, jnp.array(True))

    net = lam[:r] - lam[r:]
    start = (net > s[:r]).astype(jnp.int8) + 2 * (-net > s[r:]).astype(jnp.int8)
    (z, s, lam), err = active_set.polish(solve_set, (z, s, lam), error_of(z, s, lam), start, passes=passes,
                                         accept=accept, break_cycles=break_cycles)
    return z, s, lam, err
