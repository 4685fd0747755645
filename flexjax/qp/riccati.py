"""Stage-wise (Riccati) primal-dual interior point method for linear-quadratic optimal control QPs.

The problem (`StageQP`), for stages j = 0..N-1, states x_j (nx,), inputs u_j (nu,) and free
parameters f (nf,) (the MPC's footholds):

    minimise    sum_j  1/2 [x_j; u_j]^T [[Q, S^T], [S, R]] [x_j; u_j] + q_j^T x_j + r_j^T u_j
                + 1/2 f^T Hf f + gf^T f
    subject to  x_0 = x0 + Ef f,   x_{j+1} = A x_j + B u_j,
                lo_j <= C_j x_j + D_j u_j <= hi_j   (k two-sided rows per stage),
                lof <= Cf f <= hif                   (kf two-sided rows on the parameters).

Its decision vector is z = [u_0, ..., u_{N-1}, f] (n = N nu + nf); the states are a function of z
(`rollout`), so this is the same QP as its condensed form (`condense`), but every interior-point
iteration costs O(N (nx^3 + k nx^2)) instead of O((N nu)^3): the Newton system
(H + G^T W G) dz = rhs is solved by a backward Riccati recursion over the stages (a `lax.scan`), a small dense solve
for f, and a forward rollout. At the paper's size (N = 150, nx = 12, nu = 2,
k = 4) that is ~1 Mflop per factorisation against ~50 Mflop for the dense condensed form.
`blocked` (`Recursion(block=b)`) merges b stages into one first (partial condensing): N / b
sequential steps of b nu inputs, the same solution.

Numerics: the Riccati recursion works on the stage-wise problem, whose data are O(1) (no
e^{omega t} growth as in the condensed Hessian). The stopping test, the Mehrotra
predictor-corrector, the starting point (unconstrained minimiser, slacks >= 1, multipliers at the
dual scale), the best-iterate memory and the statuses are those of `flexjax.qp.ipm`, applied to
the condensed residuals (computed by an adjoint recursion). An exact O(N) active-set polish
(`polish`, `_eqp`) finishes every solve. float32 works because the stage-wise data round well:
rounding a paper-size stage QP to float32 moves its optimum by 2.3e-6 (relative, measured on 16
states), against 1.6e-4 for the condensed QP; the polish (more passes, one round of refinement
per EQP, and the preference for its fixed point) then brings float32 solves within 3.3e-5 of the
float64 optimum (256 Herdt-size and 96 paper-size random states, all SOLVED), and a well-scaled
reduced Hessian in the EQP (`_eqp`) within 8.2e-6 / 3.2e-6 (other 256 / 96 states).

Gradients (`solve_stage_qp`): `jax.custom_vjp` by the implicit function theorem on the
solution's active set, stage-wise (`_solve_bwd`): the adjoint system is itself an
equality-constrained QP on that set, solved by the polish's exact O(N) EQP, and its solution is
pulled back to the stage data through one `jax.vjp` of the stage-wise KKT residual, except for x0,
whose cotangent is the adjoint EQP's costate at stage 0 from its Riccati recursion (the vjp's
open-loop sum amplifies float32 rounding as e^{omega t}). No condensed matrix is formed. Against
a dense backward pass (condense, then an LU of the dense KKT system): the same float64 gradients
to 3e-11 (relative), 4.8x faster at the paper size (value and gradient of a batch of 4 plans,
2-core CPU: 0.085 against 0.407 s), and float32 gradients in the weights, step limits and CoP
margins within 1.1e-4 of float64 where the dense pass's are up to 8.7e-2 off, and in the initial
CoM state within 7.9e-4 of the group's size (up to 4.6e-2 with the vjp's sum).
"""

from __future__ import annotations

import dataclasses
import functools
import numbers

import jax
import jax.numpy as jnp

from flexjax.qp import active_set, small
from flexjax.qp.ipm import converged, max_step, scaled_error
from flexjax.qp.rows import HIGHEST, mm
from flexjax.qp.status import Status


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class StageQP:
    """A linear-quadratic optimal control QP (see the module docstring). Shapes:

    A (nx, nx), B (nx, nu), x0 (nx,), Ef (nx, nf); Q (nx, nx), S (nu, nx), R (nu, nu) (the same
    at every stage); q (N, nx), r (N, nu); Hf (nf, nf), gf (nf,); C (N, k, nx), D (N, k, nu),
    lo, hi (N, k); Cf (kf, nf), lof, hif (kf,). Rows that constrain nothing have zero
    coefficients and bounds (-1, 1). Every leaf is differentiable.
    """

    A: jax.Array
    B: jax.Array
    x0: jax.Array
    Ef: jax.Array
    Q: jax.Array
    S: jax.Array
    R: jax.Array
    q: jax.Array
    r: jax.Array
    Hf: jax.Array
    gf: jax.Array
    C: jax.Array
    D: jax.Array
    lo: jax.Array
    hi: jax.Array
    Cf: jax.Array
    lof: jax.Array
    hif: jax.Array

    @property
    def dims(self):
        """(N, nx, nu, nf, k, kf)."""
        N, k, nx = self.C.shape
        return N, nx, self.B.shape[1], self.Hf.shape[0], k, self.Cf.shape[0]

    @property
    def n_var(self) -> int:
        N, _, nu, nf, _, _ = self.dims
        return N * nu + nf

    @property
    def n_rows(self) -> int:
        """Two-sided rows: N k + kf (the condensed G has twice as many)."""
        N, _, _, _, k, kf = self.dims
        return N * k + kf


@dataclasses.dataclass(frozen=True)
class Recursion:
    """How the stage recursions run (static; the same arithmetic up to rounding, the same solutions).

    Attributes:
        unroll: stages per iteration of each `lax.scan` (`lax.scan`'s unroll): fewer loop
            iterations, each of which costs a kernel launch and a host sync on a GPU.
        block: stages merged into one before the solve (`blocked`, partial condensing; it must
            divide N): N / block sequential steps of block nu inputs each. Not the same
            arithmetic, the same solutions up to rounding.
    """

    unroll: int = 1
    block: int = 1

    def __post_init__(self):
        for name in ("unroll", "block"):
            v = getattr(self, name)
            if not isinstance(v, numbers.Integral) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")

    @classmethod
    def of(cls, solver) -> "Recursion":
        """The recursion a solver configuration asks for (its `unroll` and `block`)."""
        return cls(solver.unroll, solver.block)


SEQUENTIAL = Recursion()


def split_z(qp: StageQP, z):
    """(u (N, nu), f (nf,)) from z (n,)."""
    N, _, nu, _, _, _ = qp.dims
    return z[: N * nu].reshape(N, nu), z[N * nu:]


def rollout(qp: StageQP, u, f, rec: Recursion = SEQUENTIAL):
    """States x (N + 1, nx): x_0 = x0 + Ef f, x_{j+1} = A x_j + B u_j. Differentiable. `rec`: how
    the recursion runs (`Recursion`, as for every stage recursion of this module)."""
    x0 = qp.x0 + mm(qp.Ef, f)

    def step(x, uj):
        xn = mm(qp.A, x) + mm(qp.B, uj)
        return xn, xn

    _, xs = jax.lax.scan(step, x0, u, unroll=rec.unroll)
    return jnp.concatenate([x0[None], xs], axis=0)


def _rows(qp: StageQP, x, u, f):
    """Row values (N k + kf,): C_j x_j + D_j u_j for every stage, then Cf f (x: (N + 1, nx))."""
    a = jnp.einsum("jkx,jx->jk", qp.C, x[:-1], precision=HIGHEST) + jnp.einsum("jku,ju->jk", qp.D, u, precision=HIGHEST)
    return jnp.concatenate([a.reshape(-1), mm(qp.Cf, f)])


def _row_bounds(qp: StageQP):
    """(hi (r,), lo (r,)): the upper and lower bounds of every two-sided row, stage rows in order
    and then the parameter rows (the layout of `_rows`)."""
    return jnp.concatenate([qp.hi.reshape(-1), qp.hif]), jnp.concatenate([qp.lo.reshape(-1), qp.lof])


def _split_rows(qp: StageQP, v):
    N, _, _, _, k, _ = qp.dims
    return v[: N * k].reshape(N, k), v[N * k:]


def _adjoint(qp: StageQP, gx, gu, gf_total, rec: Recursion = SEQUENTIAL):
    """Condensed gradient (n,) of a function whose stage-wise gradients are gx (N, nx) on x_j,
    gu (N, nu) on u_j and gf_total (nf,) on f (not through x_0), through the dynamics."""

    def back(psi, g):
        gxj, guj = g
        rdu = guj + mm(qp.B.T, psi)
        return gxj + mm(qp.A.T, psi), rdu

    psi0, rdu = jax.lax.scan(back, jnp.zeros_like(gx[0]), (gx, gu), reverse=True, unroll=rec.unroll)
    return jnp.concatenate([rdu.reshape(-1), gf_total + mm(qp.Ef.T, psi0)])


def _cost_gradient(qp: StageQP, x, u):
    """Stage-wise gradient of the stage cost: (on x_j (N, nx), on u_j (N, nu)), x (N + 1, nx)."""
    xs = x[:-1]
    return mm(xs, qp.Q.T) + mm(u, qp.S) + qp.q, mm(u, qp.R.T) + mm(xs, qp.S.T) + qp.r


def _stage_gradient(qp: StageQP, x, u, f, y, cost: bool = True):
    """Stage-wise gradient of cost + y^T rows, y (N k + kf,) the net multipliers (upper minus lower
    side): (on x_j (N, nx), on u_j (N, nu), on f (nf,) not through x_0); without `cost`, of
    y^T rows alone."""
    ys, yf = _split_rows(qp, y)
    rx = jnp.einsum("jkx,jk->jx", qp.C, ys, precision=HIGHEST)
    ru = jnp.einsum("jku,jk->ju", qp.D, ys, precision=HIGHEST)
    rf = mm(qp.Cf.T, yf)
    if not cost:
        return rx, ru, rf
    cx, cu = _cost_gradient(qp, x, u)
    return cx + rx, cu + ru, mm(qp.Hf, f) + qp.gf + rf


def _lagrangian_gradient(qp: StageQP, x, u, f, y, cost: bool = True, rec: Recursion = SEQUENTIAL):
    """Condensed gradient of cost(z) + y^T rows(z) (n,), y (N k + kf,) the net multipliers
    (upper minus lower side); without `cost`, G^T y alone."""
    return _adjoint(qp, *_stage_gradient(qp, x, u, f, y, cost), rec)


def condense(qp: StageQP):
    """The same QP in z (`split_z`): (H (n, n), g (n,), G (2 r, n), h (2 r,)) with r = N k + kf
    two-sided rows stacked as G = [A; -A] (stage rows in order, then the parameter rows), so that
    1/2 z^T H z + g^T z equals the stage cost up to a constant. Differentiable in every leaf; used
    for tests and the CPU reference solvers (the backward pass of `solve_stage_qp` does not form
    it)."""
    N, nx, nu, nf, k, kf = qp.dims
    n = qp.n_var
    dtype = qp.Q.dtype

    def traj(z):
        u, f = split_z(qp, z)
        return rollout(qp, u, f), u, f

    z0 = jnp.zeros((n,), dtype)
    (X0, U0, F0) = traj(z0)
    Jx, Ju, Jf = jax.jacfwd(traj)(z0)  # (N+1, nx, n), (N, nu, n), (nf, n): the maps are linear
    Jx = Jx[:-1]
    H = (jnp.einsum("jan,ab,jbm->nm", Jx, qp.Q, Jx, precision=HIGHEST)
         + jnp.einsum("jan,ab,jbm->nm", Ju, qp.S, Jx, precision=HIGHEST)
         + jnp.einsum("jan,ba,jbm->nm", Jx, qp.S, Ju, precision=HIGHEST)
         + jnp.einsum("jan,ab,jbm->nm", Ju, qp.R, Ju, precision=HIGHEST)
         + mm(Jf.T, mm(qp.Hf, Jf)))
    X0s = X0[:-1]
    lin_x = mm(X0s, qp.Q.T) + qp.q  # U0 = 0, F0 = 0
    lin_u = mm(X0s, qp.S.T) + qp.r
    g = (jnp.einsum("jan,ja->n", Jx, lin_x, precision=HIGHEST)
         + jnp.einsum("jan,ja->n", Ju, lin_u, precision=HIGHEST) + mm(Jf.T, qp.gf))
    Gs = jnp.einsum("jka,jan->jkn", qp.C, Jx, precision=HIGHEST) + jnp.einsum("jka,jan->jkn", qp.D, Ju, precision=HIGHEST)
    Ga = jnp.concatenate([Gs.reshape(N * k, n), mm(qp.Cf, Jf)], axis=0)
    a0 = _rows(qp, X0, U0, F0)
    hi, lo = _row_bounds(qp)
    return 0.5 * (H + H.T), g, jnp.concatenate([Ga, -Ga]), jnp.concatenate([hi - a0, a0 - lo])


def blocked(qp: StageQP, block: int) -> StageQP:
    """The same QP with every `block` consecutive stages merged into one (partial condensing):
    N / block stages of input U_i = [u_{i b}, ..., u_{i b + b - 1}] (b nu,) and k b rows, on the
    states X_i = x_{i b}. Its z, lam and s are the original's in the same order, so its solution
    is the original's (`solve` of either; rounding apart).

    With Phi_l = A^l and Gamma_l = [A^{l-1} B, ..., B, 0, ...] (x_{i b + l} = Phi_l X_i + Gamma_l U_i)
    and E_l the selector of u_{i b + l} in U_i: X_{i+1} = A^b X_i + Gamma_b U_i; the stage cost is
    the sum of the b merged stages' costs in (X_i, U_i) (Q, S, R the same at every block, as the
    original's at every stage; q, r per block); the rows are C_{i b + l} Phi_l X_i +
    (C_{i b + l} Gamma_l + D_{i b + l} E_l) U_i.

    Why: the interior point method's stage recursions run N / b sequential steps instead of N,
    each on b nu inputs. At the paper's size (N = 150, nu = 2, k = 4), b = 10 has ~the arithmetic of
    b = 1 per factorisation (nu^3 grows as b^3 over N / b stages, the k nu^2 terms as b^2) and a
    tenth of the sequential depth, which is what bounds a batch on a GPU. The data grow as
    |A^b| ~ e^{omega b T} (omega b T ~ 0.35 at the paper's size with b = 10).

    block: a static positive integer that divides N. Differentiable in every leaf of `qp`.
    """
    N, nx, nu, nf, k, kf = qp.dims
    if not isinstance(block, numbers.Integral) or isinstance(block, bool) or block < 1 or N % block:
        raise ValueError(f"blocked: block must be a positive integer that divides the {N} stages, got {block!r}")
    if block == 1:
        return qp
    b, nb, dtype = block, N // block, qp.A.dtype
    A, B = qp.A, qp.B
    E = jnp.eye(b * nu, dtype=dtype).reshape(b, nu, b * nu)  # E_l (b, nu, b nu)
    Phi, Gamma = [jnp.eye(nx, dtype=dtype)], [jnp.zeros((nx, b * nu), dtype)]
    for l in range(b):
        Phi.append(mm(A, Phi[-1]))
        Gamma.append(mm(A, Gamma[-1]) + mm(B, E[l]))
    A_b, B_b = Phi[b], Gamma[b]
    Phi, Gamma = jnp.stack(Phi[:b]), jnp.stack(Gamma[:b])  # (b, nx, nx), (b, nx, b nu)

    def quad(Y, M, Z):  # sum_l Y_l^T M Z_l
        return jnp.einsum("lau,ab,lbv->uv", Y, M, Z, precision=HIGHEST)

    Q = quad(Phi, qp.Q, Phi)
    S = quad(Gamma, qp.Q, Phi) + quad(E, qp.S, Phi)
    SG = quad(E, qp.S, Gamma)
    R = quad(Gamma, qp.Q, Gamma) + SG + SG.T + quad(E, qp.R, E)
    q, r = qp.q.reshape(nb, b, nx), qp.r.reshape(nb, b, nu)
    C, D = qp.C.reshape(nb, b, k, nx), qp.D.reshape(nb, b, k, nu)
    ein = functools.partial(jnp.einsum, precision=HIGHEST)
    return dataclasses.replace(
        qp, A=A_b, B=B_b, Q=0.5 * (Q + Q.T), S=S, R=0.5 * (R + R.T),
        q=ein("lax,ila->ix", Phi, q), r=ein("lau,ila->iu", Gamma, q) + ein("lau,ila->iu", E, r),
        C=ein("ilka,lax->ilkx", C, Phi).reshape(nb, b * k, nx),
        D=(ein("ilka,lau->ilku", C, Gamma) + ein("ilka,lau->ilku", D, E)).reshape(nb, b * k, b * nu),
        lo=qp.lo.reshape(nb, b * k), hi=qp.hi.reshape(nb, b * k))


def _finite(qp: StageQP):
    return functools.reduce(jnp.logical_and, [jnp.all(jnp.isfinite(a)) for a in jax.tree_util.tree_leaves(qp)])


def _trivial(qp: StageQP) -> StageQP:
    """A solvable problem of the same shapes (identity input and parameter Hessians, no rows)."""
    z = jax.tree_util.tree_map(jnp.zeros_like, qp)
    _, _, nu, nf, _, _ = qp.dims
    dt = qp.Q.dtype
    return dataclasses.replace(z, R=jnp.eye(nu, dtype=dt), Hf=jnp.eye(nf, dtype=dt), lo=-jnp.ones_like(qp.lo),
                               hi=jnp.ones_like(qp.hi), lof=-jnp.ones_like(qp.lof), hif=jnp.ones_like(qp.hif))


def _factor(qp: StageQP, w, reg, rec: Recursion = SEQUENTIAL):
    """Riccati factorisation of the Newton matrix H + G^T diag(w) G, w (N k + kf,) the summed
    weights of both sides of each row: (K (N, nu, nx), Quu^-1 (N, nu, nu), Cholesky of the
    parameter block (nf, nf))."""
    ws, wf = _split_rows(qp, w)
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
        # (L^-1 of both by one forward substitution: `small.lower_solve` says why)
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


def _feedback_rollout(A, B, x0, K, k, rec: Recursion = SEQUENTIAL):
    """Forward pass of a Riccati solve: u_j = K_j x_j + k_j, x_{j+1} = A x_j + B u_j from x0.
    Returns (u (N, nu), x (N + 1, nx))."""
    def fwd(x, stage):
        Kj, kj = stage
        u = mm(Kj, x) + kj
        xn = mm(A, x) + mm(B, u)
        return xn, (u, xn)

    _, (u, xs) = jax.lax.scan(fwd, x0, (K, k), unroll=rec.unroll)
    return u, jnp.concatenate([x0[None], xs], axis=0)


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
    du, dx = _feedback_rollout(A, B, mm(qp.Ef, df), K, kff, rec)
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
    finite = _finite(qp)
    qp = jax.tree_util.tree_map(lambda a, b: jnp.where(finite, a, b), qp, _trivial(qp))
    N, nx, nu, nf, k, kf = qp.dims
    n, r = qp.n_var, qp.n_rows
    eps = jnp.finfo(dtype).eps
    floor = 1e3 * jnp.finfo(dtype).tiny ** 0.5 if dtype == jnp.float64 else 1e-20
    tol = jnp.maximum(tol, 100.0 * eps)
    reg = 1e3 * eps * (1.0 + jnp.maximum(jnp.max(jnp.abs(jnp.diag(qp.R))), jnp.max(jnp.abs(jnp.diag(qp.Hf)))))
    hi, lo = _row_bounds(qp)

    def state_of(z, x=None):
        """(x, u, f, rows) of z; x (N + 1, nx): z's states if known (else rolled out)."""
        u, f = split_z(qp, z)
        x = rollout(qp, u, f, rec) if x is None else x
        return x, u, f, _rows(qp, x, u, f)

    zero = jnp.zeros((n,), dtype)
    x_0, u_0, f_0, a0 = state_of(zero)
    g = _lagrangian_gradient(qp, x_0, u_0, f_0, jnp.zeros((r,), dtype), rec=rec)  # the condensed g
    h_all = jnp.concatenate([hi - a0, a0 - lo])
    dscale, pscale = 1.0 + jnp.max(jnp.abs(g)), 1.0 + jnp.max(jnp.abs(h_all))
    Gmax = jnp.maximum(jnp.maximum(jnp.max(jnp.abs(qp.C)), jnp.max(jnp.abs(qp.D))), jnp.max(jnp.abs(qp.Cf)))

    def residuals(z, s, lam, x=None):
        """(rd, rp, mu, (x, u, f, a)) of (z, s, lam); x as in `state_of`."""
        x, u, f, a = state_of(z, x)
        y = lam[:r] - lam[r:]
        rd = _lagrangian_gradient(qp, x, u, f, y, rec=rec)
        rp = jnp.concatenate([a - hi, lo - a]) + s
        mu = jnp.dot(s, lam) / (2 * r)
        return rd, rp, mu, (x, u, f, a)

    def judge(rd, rp, mu):
        return converged(rd, rp, mu, dscale, pscale, tol), scaled_error(rd, rp, mu, dscale, pscale)

    def stage_lin(x, u, f, yhat):
        """Stage-wise linear term of the Newton system: the gradient of cost + yhat^T rows."""
        return _stage_gradient(qp, x, u, f, yhat)

    def newton(fac, traj, rp, rc, s, lam):
        x, u, f, _ = traj
        v = (rc - lam * rp) / s
        yhat = (lam[:r] - lam[r:]) - (v[:r] - v[r:])
        du, df, dx = _newton_solve(qp, fac, stage_lin(x, u, f, yhat), rec)
        da = _rows(qp, dx, du, df)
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

    def attempt(init_z):
        """The IPM and the polish from init_z (n,) (the cold start z0_cold unless init_z is
        finite): (z, lam, s, status)."""
        warm = jnp.all(jnp.isfinite(init_z))
        z0 = jnp.where(warm, init_z, z0_cold)
        a_start = state_of(z0)[3]
        s0 = jnp.maximum(jnp.concatenate([hi - a_start, a_start - lo]), jnp.where(warm, 1e-2, 1.0))
        lam0 = jnp.full((2 * r,), 0.1 * (1.0 + jnp.max(jnp.abs(g))) / (1.0 + Gmax), dtype)

        def body(carry):
            i, z, s, lam, done, best, (rd, rp, mu, traj) = carry
            W = lam / s
            fac = _factor(qp, W[:r] + W[r:], reg, rec)
            dz_a, ds_a, dl_a = newton(fac, traj, rp, s * lam, s, lam)
            a_aff = jnp.minimum(max_step(s, ds_a), max_step(lam, dl_a))
            mu_aff = jnp.dot(s + a_aff * ds_a, lam + a_aff * dl_a) / (2 * r)
            sigma = jnp.clip((mu_aff / jnp.maximum(mu, floor)) ** 3, 0.0, 1.0)
            rc = s * lam + ds_a * dl_a - sigma * mu
            dz, ds, dl = newton(fac, traj, rp, rc, s, lam)
            alpha = 0.99 * jnp.minimum(max_step(s, ds), max_step(lam, dl))
            z_n = z + alpha * dz
            s_n = jnp.maximum(s + alpha * ds, floor)
            lam_n = jnp.maximum(lam + alpha * dl, floor)
            ok = jnp.all(jnp.isfinite(z_n)) & jnp.all(jnp.isfinite(s_n)) & jnp.all(jnp.isfinite(lam_n))
            z_n, s_n, lam_n = (jnp.where(ok, a, b) for a, b in zip((z_n, s_n, lam_n), (z, s, lam)))
            rd_n, rp_n, mu_n, traj_n = residuals(z_n, s_n, lam_n)
            conv, err = judge(rd_n, rp_n, mu_n)
            better = err < best[3]
            best = tuple(jnp.where(better, a, b) for a, b in zip((z_n, s_n, lam_n, err), best))
            return i + 1, z_n, s_n, lam_n, conv | ~ok, best, (rd_n, rp_n, mu_n, traj_n)

        def cond(carry):
            return (carry[0] < iterations) & ~carry[4]

        rd0, rp0, mu0, traj0 = residuals(z0, s0, lam0)
        conv0, err0 = judge(rd0, rp0, mu0)
        carry = (jnp.array(0, jnp.int32), z0, s0, lam0, conv0, (z0, s0, lam0, err0), (rd0, rp0, mu0, traj0))
        _, _, _, lam_last, _, best, _ = jax.lax.while_loop(cond, body, carry)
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
        # Farkas certificate of primal infeasibility from the last multipliers (as flexjax.qp.ipm):
        # lam >= 0, G^T lam ~ 0, h^T lam < 0.
        lam_n = lam_last / jnp.maximum(jnp.max(lam_last), floor)
        Gt = _lagrangian_gradient(qp, x_0, u_0, f_0, lam_n[:r] - lam_n[r:], cost=False, rec=rec)
        certificate = (jnp.dot(h_all, lam_n) < -1e-6) & (jnp.max(jnp.abs(Gt)) / (1.0 + Gmax) < 1e-5)
        solved = err <= tol
        status = jnp.where(~finite, Status.BAD_INPUT,
                           jnp.where(solved, Status.SOLVED,
                                     jnp.where(certificate, Status.PRIMAL_INFEASIBLE, Status.MAX_ITERATIONS)))
        status = status.astype(jnp.int32)
        return z, lam, s, status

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


def _refined_eqp(qp: StageQP, up, low, steps: int, rec: Recursion = SEQUENTIAL):
    """`_eqp` followed by `steps` (static) rounds of iterative refinement in the working precision.
    Each round solves the EQP of the correction on the same active set: linear term the condensed
    stationarity residual, zero initial state, bounds shifted by the current row values; and adds
    it. Returns (z (n,), y (r,), x (N + 1, nx), psi0 (nx,)) as `_eqp`; the correction's states add to
    x (the dynamics are linear, and the correction's x0 is 0, so its states start at Ef df).

    psi0 is the first EQP's, without the corrections' (exact in exact arithmetic, where they are
    zero): the residual a round corrects is computed by the open-loop adjoint recursion (A^T over
    the horizon), whose float32 rounding grows as e^{omega t} along it; its correction improves z
    and y but spoils the costate (measured: d/dx0 of float32 gradients 9.7e-3 off with
    the correction's psi0 added, 5.1e-4 without)."""
    z, y, x, psi0 = _eqp(qp, up, low, rec)
    act = up | low
    for _ in range(steps):
        u, f = split_z(qp, z)
        rd_u, rd_f = split_z(qp, _lagrangian_gradient(qp, x, u, f, jnp.where(act, y, 0.0), rec=rec))
        a_s, a_f = _split_rows(qp, _rows(qp, x, u, f))
        correction = dataclasses.replace(qp, x0=jnp.zeros_like(qp.x0), q=jnp.zeros_like(qp.q), r=rd_u, gf=rd_f,
                                         hi=qp.hi - a_s, lo=qp.lo - a_s, hif=qp.hif - a_f, lof=qp.lof - a_f)
        dz, dy, dx, _ = _eqp(correction, up, low, rec)
        z, y, x = z + dz, y + dy, x + dx
    return z, y, x, psi0


def _eqp(qp: StageQP, up, low, rec: Recursion = SEQUENTIAL):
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
    hi, lo = _row_bounds(qp)
    bound = jnp.where(up, hi, lo) * act
    a_s, a_f = _split_rows(qp, act)
    b_s, b_f = _split_rows(qp, bound)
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
    u, x = _feedback_rollout(A, B, qp.x0 + mm(qp.Ef, f), K, kk, rec)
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
    """Active-set polishing of an IPM point (z (n,), s, lam (2 r,)), as `flexjax.qp.ipm.polish`
    but with the stage-wise exact EQP (`_eqp`, with `refine` rounds of refinement): from the
    active set {net multiplier > slack}, each pass solves the EQP and updates the set by a
    primal-dual active-set step (add violated rows, drop negative multipliers); a pass that leaves
    the set unchanged is the last. With `break_cycles` (static), once the step would return to a
    set an earlier pass solved, every later pass changes only the row that is most wrong
    (`flexjax.qp.active_set`): in float32 the simultaneous step can cycle (measured on a
    Herdt-size state: through 7 sets, none the optimum's, the solve ending on one 7.9e-2 off with
    a float32 KKT error of 1.0e-7; with the cycles broken, 1.9e-6).

    `error_of(z, s, lam, x=None)`: the KKT error of a point; x (N + 1, nx) its states where known
    (each candidate's come from its EQP's forward pass: no rollout beyond the EQP solves).
    Returns the candidate of smallest error (ties to the later one), except that
    a fixed point of the active-set step (the exact KKT point of its active set) is taken whenever
    its error is at most max(the input's, `accept`). In float32 the KKT error stops resolving the
    solution at ~1e-6: IPM points and wrong active sets with that error were measured 1e-2 to 0.3
    (relative) off, while the fixed point was within 3e-5."""
    r = qp.n_rows
    dtype = qp.Q.dtype
    hi, lo = _row_bounds(qp)
    floor = jnp.finfo(dtype).eps * (1.0 + jnp.maximum(jnp.max(jnp.abs(hi)), jnp.max(jnp.abs(lo))))

    def step(carry):
        i, up, low, best, _, seen, cycling = carry
        zc, y, xc, _ = _refined_eqp(qp, up, low, refine, rec)
        uc, fc = split_z(qp, zc)
        a = _rows(qp, xc, uc, fc)
        on_up, on_low = up & (y > 0), low & (y < 0)
        lam_c = jnp.concatenate([jnp.where(up, jnp.maximum(y, 0.0), 0.0), jnp.where(low, jnp.maximum(-y, 0.0), 0.0)])
        s_c = jnp.concatenate([jnp.where(on_up, 0.0, jnp.maximum(hi - a, floor)),
                               jnp.where(on_low, 0.0, jnp.maximum(a - lo, floor))])
        err = error_of(zc, s_c, lam_c, xc)
        up_n = jnp.where(up, y, 0.0) + (a - hi) > 0
        low_n = (jnp.where(low, -y, 0.0) + (lo - a) > 0) & ~up_n
        if break_cycles:  # sets coded per row as 0 (inactive), 1 (upper side), 2 (lower side)
            code = lambda u_, l_: u_.astype(jnp.int8) + 2 * l_.astype(jnp.int8)
            wrong = jnp.maximum(jnp.abs(jnp.where(up | low, y, 0.0)), jnp.maximum(a - hi, lo - a))
            nxt, seen, cycling = active_set.guarded_step(i, code(up, low), code(up_n, low_n), wrong, seen, cycling)
            up_n, low_n = nxt == 1, nxt == 2
        final = jnp.all(up_n == up) & jnp.all(low_n == low)
        better = jnp.isfinite(err) & ((err <= best[3]) | (final & (err <= jnp.maximum(err_in, accept))))
        best = tuple(jnp.where(better, c, b) for c, b in zip((zc, s_c, lam_c, err), best))
        return i + 1, up_n, low_n, best, final, seen, cycling

    def again(carry):
        return (carry[0] < passes) & ~carry[4]

    net = lam[:r] - lam[r:]
    err_in = error_of(z, s, lam)
    best = (z, s, lam, err_in)
    seen, cycling = active_set.history(passes if break_cycles else 0, r)
    init = (jnp.zeros((), jnp.int32), net > s[:r], -net > s[r:], best, jnp.array(False), seen, cycling)
    best = jax.lax.while_loop(again, step, init)[3]
    return best


@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3, 4))
def _solve(qp, init, iterations, tol, rec):
    return solve(qp, iterations=iterations, tol=tol, init=init, rec=rec)


def _solve_fwd(qp, init, iterations, tol, rec):
    out = solve(qp, iterations=iterations, tol=tol, init=init, rec=rec)
    return out, (qp, out, init)


def _active_sides(qp: StageQP, lam, s):
    """(up, low) (r,) bool: the rows active on their upper / lower side at (lam, s), the sides whose
    net multiplier exceeds its slack (as `polish` starts from)."""
    r = qp.n_rows
    net = lam[:r] - lam[r:]
    return net > s[:r], -net > s[r:]


def _kkt_residual(qp: StageQP, z, y, up, low, rec: Recursion = SEQUENTIAL):
    """F(z, y; qp) of the equality-constrained QP on the active set (up, low): the condensed
    stationarity H z + g + G_A^T y (n,) and the active rows' residual G_A z - b_A (r,) (zero on
    inactive rows), computed stage-wise (no condensed matrix). y (r,): net multipliers."""
    act = up | low
    u, f = split_z(qp, z)
    x = rollout(qp, u, f, rec)
    rd = _lagrangian_gradient(qp, x, u, f, jnp.where(act, y, 0.0), rec=rec)
    hi, lo = _row_bounds(qp)
    return rd, jnp.where(act, _rows(qp, x, u, f) - jnp.where(up, hi, lo), 0.0)


def _solution_outputs(qp: StageQP, z, y, up, low, rec: Recursion = SEQUENTIAL):
    """(z, lam (2 r,), s (2 r,)) in `solve`'s layout from z and the net multipliers y on (up, low),
    s = h - G z of the condensed rows."""
    u, f = split_z(qp, z)
    a = _rows(qp, rollout(qp, u, f, rec), u, f)
    hi, lo = _row_bounds(qp)
    lam = jnp.concatenate([jnp.where(up, y, 0.0), jnp.where(low, -y, 0.0)])
    return z, lam, jnp.concatenate([hi - a, a - lo])


def _solve_bwd(iterations, tol, rec, res, cts):
    """Implicit-function-theorem VJP on the solution's active set, stage-wise in O(N).

    At a solution with strict complementarity the solution is that of the equality-constrained QP
    on its active set A, F(z, y; qp) = 0 (`_kkt_residual`), whose Jacobian in (z, y) is the
    symmetric K = [[H, G_A^T], [G_A, 0]]. The cotangents (v_z, v_y) of (z, y) (those of lam and s
    pulled back through `_solution_outputs`, which also gives s's direct dependence on qp) then
    give qp's as  direct - (dF/dqp)^T w  with  K w = (v_z, v_y).  K w = rhs is itself an EQP on A
    (the same Q, S, R, Hf; linear terms -rhs_z, zero initial state, active bounds rhs_y), solved by the
    same exact Riccati EQP as the polish (`_refined_eqp`, with its float32 refinement round), and
    (dF/dqp)^T w is one `jax.vjp` of the stage-wise residual, except in x0, where it is the adjoint
    EQP's Riccati costate at stage 0 (the same number, through the closed loop): no condensed matrix
    is formed, and float32 keeps the stage data's conditioning (see the module docstring for what
    was measured). x0's direct part (through s) is the vjp's open-loop sum.
    Where complementarity is not strict (a row active with a zero multiplier) the derivative is
    that of the active set (net multiplier > slack), one of the one-sided derivatives.
    Zero for instances that are not SOLVED (or whose adjoint is not finite)."""
    qp, (z, lam, s, status), init = res
    v_z, v_lam, v_s, _ = cts
    dtype = qp.Q.dtype
    rec = dataclasses.replace(rec, block=1)  # the stage QP's adjoint (`solve_stage_qp`: float32 blocks only in the forward)
    up, low = _active_sides(qp, lam, s)
    act = up | low
    y = jnp.where(act, lam[:qp.n_rows] - lam[qp.n_rows:], 0.0)
    _, out_vjp = jax.vjp(lambda z_, y_, q_: _solution_outputs(q_, z_, y_, up, low, rec), z, y, qp)
    vz, vy, ct_direct = out_vjp((v_z, v_lam, v_s))
    vy = jnp.where(act, vy, 0.0)  # only the active rows' multipliers vary
    vu, vf = split_z(qp, vz)
    vy_s, vy_f = _split_rows(qp, vy)
    adjoint = dataclasses.replace(qp, x0=jnp.zeros_like(qp.x0), q=jnp.zeros_like(qp.q), r=-vu, gf=-vf,
                                  hi=vy_s, lo=vy_s, hif=vy_f, lof=vy_f)
    wz, wy, _, wpsi0 = _refined_eqp(adjoint, up, low, 1 if dtype != jnp.float64 else 0, rec)
    wy = jnp.where(act, wy, 0.0)
    solved = status == Status.SOLVED
    # The EQP meets each active row through its own stage's input; a row it cannot meet so (no
    # input coefficient, or more active rows than inputs at a stage: not in flexjax's MPC QPs) is
    # met in the least-squares sense only, and w would be wrong. Such an instance (adjoint residual
    # above ADJOINT_TOL of the right-hand side) takes the dense cotangents instead (`_dense_cotangents`).
    rd_w, rp_w = _kkt_residual(adjoint, wz, wy, up, low, rec)
    rhs = jnp.maximum(jnp.maximum(jnp.max(jnp.abs(vz)), jnp.max(jnp.abs(vy))), jnp.finfo(dtype).tiny)
    exact = jnp.maximum(jnp.max(jnp.abs(rd_w)), jnp.max(jnp.abs(rp_w))) <= ADJOINT_TOL[dtype == jnp.float64] * rhs
    ok = solved & exact & jnp.all(jnp.isfinite(wz)) & jnp.all(jnp.isfinite(wy))
    wz, wy = jnp.where(ok, wz, 0.0), jnp.where(ok, wy, 0.0)
    _, res_vjp = jax.vjp(lambda q_: _kkt_residual(q_, z, y, up, low, rec), qp)
    (ct_implicit,) = res_vjp((wz, wy))
    # x0 enters F only through the rollout, so its part is the adjoint's costate at stage 0: the
    # vjp sums it through the open-loop LIP (sum_j (A^T)^j g_j, float32 rounding amplified as
    # e^{omega t}); the adjoint EQP's Riccati value gradient is the same number through the closed
    # loop (float64: equal to 6.6e-13; float32 gradients in the initial CoM state 5.1e-4 off, against
    # 4.6e-2 through the vjp's sum)
    ct_implicit = dataclasses.replace(ct_implicit, x0=wpsi0)
    ct = jax.tree_util.tree_map(lambda d, i: jnp.where(ok, d - i, 0.0), ct_direct, ct_implicit)

    # A while_loop of at most one pass, so that the dense cotangents are computed only when some
    # instance needs them (under vmap: when any instance of the batch does), not at every call. The
    # optimization barrier ties the body's inputs to the loop's flag: without it XLA hoists the
    # loop-invariant dense computation out of the loop (measured: value and gradient of 4
    # paper-size plans 0.49 s instead of 0.07 s, the fallback never taken).
    def fallback(carry):
        need, ct_ = carry
        need, args = jax.lax.optimization_barrier((need, (qp, z, lam, s, status, v_z, v_lam, v_s)))
        return jnp.zeros_like(need), jax.tree_util.tree_map(lambda a, b: jnp.where(need, b, a), ct_,
                                                            _dense_cotangents(*args))

    ct = jax.lax.while_loop(lambda carry: carry[0], fallback, (solved & ~ok, ct))[1]
    return ct, jnp.zeros_like(init)


#: Relative residual of the adjoint EQP (to its right-hand side) above which `_solve_bwd` takes the
#: dense cotangents, indexed by dtype == float64: (float32, float64). Measured on 63
#: solved MPC stage QPs (every test config, the hull form, the paper size): float64 at most 3.3e-10,
#: float32 at most 1.9e-2; with an active pure-state row (D_j = 0; 4 Herdt-size QPs) 2.1e-4 to 2.3e-3
#: in float64 and 2e-5 to 3e-4 in float32. So float64 detects such rows; float32 cannot tell them
#: from its rounding, and only gross failures reach its bound.
ADJOINT_TOL = (1e-1, 1e-6)


def _dense_cotangents(qp: StageQP, z, lam, s, status, v_z, v_lam, v_s):
    """The cotangents of qp by the dense implicit-function system on the condensed QP (`condense`,
    then `flexjax.qp.solve.kkt_cotangents`, pulled back through `condense`): exact for any active
    set, at the dense cost. `_solve_bwd`'s fallback."""
    from flexjax.qp.solve import kkt_cotangents

    dense, pullback = jax.vjp(condense, qp)
    H, _, G, _ = dense
    (ct,) = pullback(kkt_cotangents(H, G, z, lam, s, status, v_z, v_lam, v_s))
    return ct


_solve.defvjp(_solve_fwd, _solve_bwd)


def solve_stage_qp(qp: StageQP, *, iterations: int = 40, tol: float = 1e-9, init=None, rec: Recursion = SEQUENTIAL):
    """`solve` with implicit gradients: reverse-mode differentiable in every leaf of `qp` (through
    z, lam and s), zero gradients for unsolved instances; `init` gets none. Returns
    (z, lam, s, status) as `solve`."""
    init = jnp.full((qp.n_var,), jnp.nan, qp.Q.dtype) if init is None else jax.lax.stop_gradient(
        jnp.asarray(init, qp.Q.dtype))
    if qp.Q.dtype == jnp.float64:
        # blocked before the custom VJP: the implicit gradients are the blocked QP's (1 / block the
        # sequential depth), pulled back through `blocked` by autodiff; equal to the stage QP's to
        # 1.7e-8 at blocks of 4 and 8 (Herdt size)
        qp, rec = blocked(qp, rec.block), dataclasses.replace(rec, block=1)
    # float32: `solve` blocks inside the forward pass, and the adjoint runs on the stage QP
    # (`_solve_bwd`): on the blocked QP it is off in float32 (measured, 24 Herdt-size states, blocks
    # of 4: com 1.1e-1 and cop_margins 2.7e-2 against float64, where the stage QP's gives 5.1e-4 and
    # 4.5e-6)
    z, lam, s, status = _solve(qp, init, iterations, tol, rec)
    return z, lam, s, jax.lax.stop_gradient(status)
