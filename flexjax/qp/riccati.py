"""The Riccati backend of the interior point method (`flexjax.qp.interior_point`): `StageQP`s
(`flexjax.qp.stage_qp`) solved in O(N) per iteration.

Every interior-point iteration costs O(N (nx^3 + k nx^2)) instead of the condensed form's O((N nu)^3):
the Newton system (H + G^T W G) dz = rhs is solved by a backward Riccati recursion over the stages (a
`lax.scan`), a small dense solve for f, and a forward rollout. At the paper's size (N = 150, nx = 12,
nu = 2, k = 4) that is ~1 Mflop per factorisation against ~50 Mflop for the dense condensed form.
`Recursion(block=b)` merges b stages into one first (`blocked`): N / b sequential steps.

Numerics: the Riccati recursion works on the stage-wise problem, whose data are O(1) (no
e^{omega t} growth as in the condensed Hessian). The driver's stopping test, starting point and
statuses are applied to the condensed residuals (computed by an adjoint recursion). An exact O(N)
active-set polish (`flexjax.qp.stage_eqp.polish`) finishes every solve. float32 works because the
stage-wise data round well: rounding a paper-size stage QP to float32 moves its optimum by 2.3e-6
(relative, measured on 16 states), against 1.6e-4 for the condensed QP; the polish (more passes,
one round of refinement per EQP, and the preference for its fixed point) then brings float32 solves
within 3.3e-5 of the float64 optimum (256 Herdt-size and 96 paper-size random states, all SOLVED),
and a well-scaled reduced Hessian in the EQP within 8.2e-6 / 3.2e-6 (other 256 / 96 states).

Gradients: `flexjax.qp.stage_solve.solve_stage_qp`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from flexjax.qp import interior_point, small
from flexjax.qp.interior_point import converged, scaled_error
from flexjax.qp.rows import HIGHEST, mm
from flexjax.qp.stage_eqp import polish
from flexjax.qp.stage_qp import (SEQUENTIAL, Recursion, StageQP, blocked, feedback_rollout, is_finite,
                                 lagrangian_gradient, rollout, row_bounds, row_values, split_rows, split_z,
                                 stage_gradient, trivial)
from flexjax.qp.status import Status


def _factor(qp: StageQP, w, reg, rec: Recursion = SEQUENTIAL):
    """Riccati factorisation of the Newton matrix H + G^T diag(w) G, w (N k + kf,) the summed
    weights of both sides of each row: (K (N, nu, nx), Quu^-1 (N, nu, nu), Cholesky of the
    parameter block (nf, nf))."""
    ws, wf = split_rows(qp, w)
    A, B = qp.A, qp.B
    nu = B.shape[1]
    Qt = qp.Q[None] + jnp.einsum("jka,jk,jkb->jab", qp.C, ws, qp.C, precision=HIGHEST)
    St = qp.S[None] + jnp.einsum("jku,jk,jkb->jub", qp.D, ws, qp.C, precision=HIGHEST)
    Rt = qp.R[None] + jnp.einsum("jku,jk,jkv->juv", qp.D, ws, qp.D, precision=HIGHEST) + reg * jnp.eye(nu, dtype=A.dtype)

    def back(P, stage):
        Qj, Sj, Rj = stage
        PB, PA = mm(P, B), mm(P, A)
        Quu = Rj + mm(B.T, PB)
        Qux = Sj + mm(B.T, PA)
        Qxx = Qj + mm(A.T, PA)
        # (a closed-form inverse measured 2x slower here in the sequential scan on the CPU)
        # square-root form: with Quu = L L^T and Y = L^-1 Qux, P = Qxx - Y^T Y, whose rounding
        # is eps |Qxx|. Qxx - Qux^T Quu^-1 Qux through the explicit inverse carries its error,
        # eps cond(Quu) |Quu^-1|, times |Qux|^2: with weights ~1e13 late in the iterations
        # that makes P indefinite and the next factor NaN on 0.2-3 % of blocked Herdt-size and
        # paper-size QPs (`blocked`; measured), where this form solves all
        # (L^-1 of both in one triangular solve: `small.lower_solve` says how)
        L = jnp.linalg.cholesky(0.5 * (Quu + Quu.T))
        X = small.lower_solve(L, jnp.concatenate([Qux, jnp.eye(nu, dtype=A.dtype)], axis=1))
        Y, Linv = X[:, :-nu], X[:, -nu:]
        K, Quu_inv = -mm(Linv.T, Y), mm(Linv.T, Linv)
        Pn = Qxx - mm(Y.T, Y)
        return 0.5 * (Pn + Pn.T), (K, Quu_inv)

    P0, (K, Quu_inv) = jax.lax.scan(back, jnp.zeros_like(qp.Q), (Qt, St, Rt), reverse=True, unroll=rec.unroll)
    nf = qp.Hf.shape[0]
    Pf = qp.Hf + mm(qp.Cf.T * wf[None, :], qp.Cf) + mm(qp.Ef.T, mm(P0, qp.Ef)) + reg * jnp.eye(nf, dtype=A.dtype)
    return K, Quu_inv, jnp.linalg.cholesky(0.5 * (Pf + Pf.T))


def _newton_solve(qp: StageQP, fac, lin, rec: Recursion = SEQUENTIAL):
    """The step dz (n,) minimising 1/2 dz^T (H + G^T W G) dz + lin^T dz, lin the condensed-space
    linear term given stage-wise as (lx (N, nx), lu (N, nu), lf (nf,)) (lf excludes the x_0
    part): backward recursion for the affine terms, the parameter solve, forward rollout.
    Returns (du (N, nu), df (nf,), dx (N + 1, nx))."""
    K, Quu_inv, Lf = fac
    lx, lu, lf = lin
    A, B = qp.A, qp.B

    def back(p, stage):
        lxj, luj, Kj, Qi = stage
        qu = luj + mm(B.T, p)
        kj = -mm(Qi, qu)
        return lxj + mm(A.T, p) + mm(Kj.T, qu), kj

    p0, kff = jax.lax.scan(back, jnp.zeros_like(lx[0]), (lx, lu, K, Quu_inv), reverse=True, unroll=rec.unroll)
    df = -jax.scipy.linalg.cho_solve((Lf, True), lf + mm(qp.Ef.T, p0))
    du, dx = feedback_rollout(A, B, mm(qp.Ef, df), K, kff, rec)
    return du, df, dx


def solve(qp: StageQP, *, iterations: int = 40, tol: float = 1e-9, init=None, rec: Recursion = SEQUENTIAL):
    """Solve one `StageQP` (vmap for a batch).

    Args:
        qp: the problem; Q, R and Hf such that the condensed Hessian is positive definite.
        iterations: static cap on the interior-point iterations.
        tol: as `flexjax.qp.ipm.solve`: condensed dual residual <= tol (1 + |g|_inf), primal
            residual <= tol (1 + |h|_inf), mean complementarity <= 1e-3 tol, with (g, h) the
            condensed problem's (`condense`, not formed).
        init: optional (n,) starting z (ignored unless finite; slacks then start at >= 1e-2).
        rec: static `Recursion`: how the stage recursions run (unrolled scans, stages merged into
            blocks); the same solutions up to rounding.

    In float32 an instance that would end MAX_ITERATIONS is solved a second time, warm-started
    from its first attempt's best point.

    Returns:
        (z (n,), lam (2 r,), s (2 r,), status ()) in the layout of `condense` (lam, s: upper
        sides of the r rows, then lower sides). Finite for any input; non-finite data give
        BAD_INPUT and zeros. Not differentiable by itself (see `solve_stage_qp`).
    """
    if init is not None and jnp.shape(init) != (qp.n_var,):  # before any work on the problem
        raise ValueError(f"riccati.solve: init must have shape ({qp.n_var},) (the QP's variables), "
                         f"got {jnp.shape(init)}")
    if rec.block > 1:  # the same z, lam and s layout (`blocked`)
        return solve(blocked(qp, rec.block), iterations=iterations, tol=tol, init=init,
                     rec=dataclasses.replace(rec, block=1))
    dtype = qp.Q.dtype
    finite = is_finite(qp)
    qp = jax.tree_util.tree_map(lambda a, b: jnp.where(finite, a, b), qp, trivial(qp))
    N, nx, nu, nf, k, kf = qp.dims
    n, r = qp.n_var, qp.n_rows
    eps = jnp.finfo(dtype).eps
    tol = jnp.maximum(tol, 100.0 * eps)
    reg = 1e3 * eps * (1.0 + jnp.maximum(jnp.max(jnp.abs(jnp.diag(qp.R))), jnp.max(jnp.abs(jnp.diag(qp.Hf)))))
    hi, lo = row_bounds(qp)

    def state_of(z, x=None):
        """(x, u, f, rows) of z; x (N + 1, nx): z's states if known (else rolled out)."""
        u, f = split_z(qp, z)
        x = rollout(qp, u, f, rec) if x is None else x
        return x, u, f, row_values(qp, x, u, f)

    zero = jnp.zeros((n,), dtype)
    x_0, u_0, f_0, a0 = state_of(zero)
    g = lagrangian_gradient(qp, x_0, u_0, f_0, jnp.zeros((r,), dtype), rec=rec)  # the condensed g
    h_all = jnp.concatenate([hi - a0, a0 - lo])
    dscale, pscale = 1.0 + jnp.max(jnp.abs(g)), 1.0 + jnp.max(jnp.abs(h_all))
    Gmax = jnp.maximum(jnp.maximum(jnp.max(jnp.abs(qp.C)), jnp.max(jnp.abs(qp.D))), jnp.max(jnp.abs(qp.Cf)))

    def residuals(z, s, lam, x=None):
        """(rd, rp, mu, (x, u, f, a)) of (z, s, lam); x as in `state_of`."""
        x, u, f, a = state_of(z, x)
        y = lam[:r] - lam[r:]
        rd = lagrangian_gradient(qp, x, u, f, y, rec=rec)
        rp = jnp.concatenate([a - hi, lo - a]) + s
        mu = jnp.dot(s, lam) / (2 * r)
        return rd, rp, mu, (x, u, f, a)

    def judge(rd, rp, mu, _=None):
        return converged(rd, rp, mu, dscale, pscale, tol), scaled_error(rd, rp, mu, dscale, pscale)

    def stage_lin(x, u, f, yhat):
        """Stage-wise linear term of the Newton system: the gradient of cost + yhat^T rows."""
        return stage_gradient(qp, x, u, f, yhat)

    def newton(fac, _, rp, traj, rc, s, lam):
        x, u, f, _ = traj
        v = (rc - lam * rp) / s
        yhat = (lam[:r] - lam[r:]) - (v[:r] - v[r:])
        du, df, dx = _newton_solve(qp, fac, stage_lin(x, u, f, yhat), rec)
        da = row_values(qp, dx, du, df)
        ds = -rp - jnp.concatenate([da, -da])
        dlam = (-rc - lam * ds) / s
        return jnp.concatenate([du.reshape(-1), df]), ds, dlam

    # Start: the unconstrained minimiser (one Newton step from z = 0 with no rows), or init.
    fac0 = _factor(qp, jnp.zeros((r,), dtype), reg, rec)
    du0, df0, _ = _newton_solve(qp, fac0, stage_lin(x_0, u_0, f_0, jnp.zeros((r,), dtype)), rec)
    z0_cold = jnp.concatenate([du0.reshape(-1), df0])
    # a QP outside the documented class (not convex: no unconstrained minimiser) starts at zero,
    # so that every output stays finite
    z0_cold = jnp.where(jnp.all(jnp.isfinite(z0_cold)), z0_cold, 0.0)
    single = dtype != jnp.float64

    def factor(W):
        return _factor(qp, W[:r] + W[r:], reg, rec)

    kkt = interior_point.KKT(residuals, judge, factor, newton)

    def attempt(init_z):
        """The IPM and the polish from init_z (n,) (the cold start z0_cold unless init_z is
        finite): (z, lam, s, status)."""
        warm = jnp.all(jnp.isfinite(init_z))
        z0 = jnp.where(warm, init_z, z0_cold)
        a_start = state_of(z0)[3]
        s0, lam0 = interior_point.start(jnp.concatenate([hi - a_start, a_start - lo]), warm, jnp.max(jnp.abs(g)),
                                        Gmax, dtype)
        best, lam_last = interior_point.iterate(kkt, z0, s0, lam0, iterations=iterations)
        # float32: the Newton steps turn non-finite once lam / s spans ~1e10 (the IPM then stops at
        # mu ~ 1e-4..1e-10), so the active set is finished by the polish: more passes, and one round of
        # refinement per EQP (measured on 256 Herdt-size and 96 paper-size states: without it the EQP
        # on the exact active set is up to 1.4e-3 off, with it 3.3e-5), and the active-set steps
        # broken out of cycles (`polish`; measured on 2048 Herdt-size and 96 paper-size bench states,
        # each solved batched and unbatched: all SOLVED within 4.5e-5; without the cycle breaking
        # one is reported SOLVED 7.9e-2 off).
        z, s, lam, err = polish(qp, *best[:3], lambda z, s, lam, x=None: judge(*residuals(z, s, lam, x)[:3])[1],
                                passes=16 if single else 4, refine=1 if single else 0, accept=tol,
                                break_cycles=single, rec=rec)
        Gt = lambda v: lagrangian_gradient(qp, x_0, u_0, f_0, v[:r] - v[r:], cost=False, rec=rec)
        certificate = interior_point.infeasible(lam_last, Gt, h_all, Gmax)
        return z, lam, s, interior_point.status(finite, err <= tol, certificate)

    init_z = jnp.full((n,), jnp.nan, dtype) if init is None else jnp.asarray(init, dtype)
    if single:
        # float32: an instance that ends MAX_ITERATIONS (its IPM broke down: a Cholesky factor at
        # lam / s ~ 1e17, one row of the active set wrong, then the polish's active-set steps
        # cycled) is solved once more, warm-started from its best point (fresh slacks and
        # multipliers). Measured on the bench's Herdt-size states (16 seeds x 32, each solved
        # batched and unbatched, 2-core CPU): the second attempt solves the one such failure
        # (seed 0, state 1, 8.5e-2 off) within 1.5e-7, and all 1024 solves end SOLVED. A while_loop, so the
        # second attempt runs only for an instance that failed (in a batch: when any did).
        def again(carry):
            return (carry[0] < 2) & (carry[1][3] == Status.MAX_ITERATIONS)

        def retry(carry):  # the second attempt's result replaces the first's unless it failed too
            i, out = carry
            new = attempt(out[0])  # out[0]: init_z before the first attempt, then its best point
            take = (i == 0) | (new[3] != Status.MAX_ITERATIONS)
            return i + 1, tuple(jnp.where(take, a, b) for a, b in zip(new, out))

        none = (init_z, jnp.zeros((2 * r,), dtype), jnp.zeros((2 * r,), dtype),
                jnp.array(Status.MAX_ITERATIONS, jnp.int32))
        z, lam, s, status = jax.lax.while_loop(again, retry, (jnp.array(0, jnp.int32), none))[1]
    else:
        z, lam, s, status = attempt(init_z)
    return (jnp.where(finite, z, 0.0), jnp.where(finite, lam, 0.0), jnp.where(finite, s, 0.0), status)
