"""Linear-quadratic optimal control QPs in stage-wise form (`StageQP`), and the stage recursions
every operation on them is made of.

The problem, for stages j = 0..N-1, states x_j (nx,), inputs u_j (nu,) and free parameters f (nf,)
(the MPC's footholds):

    minimise    sum_j  1/2 [x_j; u_j]^T [[Q, S^T], [S, R]] [x_j; u_j] + q_j^T x_j + r_j^T u_j
                + 1/2 f^T Hf f + gf^T f
    subject to  x_0 = x0 + Ef f,   x_{j+1} = A x_j + B u_j,
                lo_j <= C_j x_j + D_j u_j <= hi_j   (k two-sided rows per stage),
                lof <= Cf f <= hif                   (kf two-sided rows on the parameters).

Its decision vector is z = [u_0, ..., u_{N-1}, f] (n = N nu + nf); the states are a function of z
(`rollout`), so this is the same QP as its condensed form (`condense`:  min 1/2 z^T H z + g^T z
s.t. G z <= h), and the condensed residuals, gradients and row values all come from stage recursions
(`lagrangian_gradient`, `row_values`) without forming H or G. `blocked` merges b stages into one
(partial condensing): N / b sequential steps of b nu inputs, the same problem.
"""

from __future__ import annotations

import dataclasses
import functools
import numbers

import jax
import jax.numpy as jnp

from flexjax.qp.rows import HIGHEST, mm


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


def row_values(qp: StageQP, x, u, f):
    """Row values (N k + kf,): C_j x_j + D_j u_j for every stage, then Cf f (x: (N + 1, nx))."""
    a = jnp.einsum("jkx,jx->jk", qp.C, x[:-1], precision=HIGHEST) + jnp.einsum("jku,ju->jk", qp.D, u, precision=HIGHEST)
    return jnp.concatenate([a.reshape(-1), mm(qp.Cf, f)])


def row_bounds(qp: StageQP):
    """(hi (r,), lo (r,)): the upper and lower bounds of every two-sided row, stage rows in order
    and then the parameter rows (the layout of `row_values`)."""
    return jnp.concatenate([qp.hi.reshape(-1), qp.hif]), jnp.concatenate([qp.lo.reshape(-1), qp.lof])


def split_rows(qp: StageQP, v):
    N, _, _, _, k, _ = qp.dims
    return v[: N * k].reshape(N, k), v[N * k:]


def adjoint(qp: StageQP, gx, gu, gf_total, rec: Recursion = SEQUENTIAL):
    """Condensed gradient (n,) of a function whose stage-wise gradients are gx (N, nx) on x_j,
    gu (N, nu) on u_j and gf_total (nf,) on f (not through x_0), through the dynamics."""

    def back(psi, g):
        gxj, guj = g
        rdu = guj + mm(qp.B.T, psi)
        return gxj + mm(qp.A.T, psi), rdu

    psi0, rdu = jax.lax.scan(back, jnp.zeros_like(gx[0]), (gx, gu), reverse=True, unroll=rec.unroll)
    return jnp.concatenate([rdu.reshape(-1), gf_total + mm(qp.Ef.T, psi0)])


def cost_gradient(qp: StageQP, x, u):
    """Stage-wise gradient of the stage cost: (on x_j (N, nx), on u_j (N, nu)), x (N + 1, nx)."""
    xs = x[:-1]
    return mm(xs, qp.Q.T) + mm(u, qp.S) + qp.q, mm(u, qp.R.T) + mm(xs, qp.S.T) + qp.r


def stage_gradient(qp: StageQP, x, u, f, y, cost: bool = True):
    """Stage-wise gradient of cost + y^T rows, y (N k + kf,) the net multipliers (upper minus lower
    side): (on x_j (N, nx), on u_j (N, nu), on f (nf,) not through x_0); without `cost`, of
    y^T rows alone."""
    ys, yf = split_rows(qp, y)
    rx = jnp.einsum("jkx,jk->jx", qp.C, ys, precision=HIGHEST)
    ru = jnp.einsum("jku,jk->ju", qp.D, ys, precision=HIGHEST)
    rf = mm(qp.Cf.T, yf)
    if not cost:
        return rx, ru, rf
    cx, cu = cost_gradient(qp, x, u)
    return cx + rx, cu + ru, mm(qp.Hf, f) + qp.gf + rf


def lagrangian_gradient(qp: StageQP, x, u, f, y, cost: bool = True, rec: Recursion = SEQUENTIAL):
    """Condensed gradient of cost(z) + y^T rows(z) (n,), y (N k + kf,) the net multipliers
    (upper minus lower side); without `cost`, G^T y alone."""
    return adjoint(qp, *stage_gradient(qp, x, u, f, y, cost), rec)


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
    a0 = row_values(qp, X0, U0, F0)
    hi, lo = row_bounds(qp)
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


def is_finite(qp: StageQP):
    return functools.reduce(jnp.logical_and, [jnp.all(jnp.isfinite(a)) for a in jax.tree_util.tree_leaves(qp)])


def trivial(qp: StageQP) -> StageQP:
    """A solvable problem of the same shapes (identity input and parameter Hessians, no rows)."""
    z = jax.tree_util.tree_map(jnp.zeros_like, qp)
    _, _, nu, nf, _, _ = qp.dims
    dt = qp.Q.dtype
    return dataclasses.replace(z, R=jnp.eye(nu, dtype=dt), Hf=jnp.eye(nf, dtype=dt), lo=-jnp.ones_like(qp.lo),
                               hi=jnp.ones_like(qp.hi), lof=-jnp.ones_like(qp.lof), hif=jnp.ones_like(qp.hif))


def feedback_rollout(A, B, x0, K, k, rec: Recursion = SEQUENTIAL):
    """Forward pass of a Riccati solve: u_j = K_j x_j + k_j, x_{j+1} = A x_j + B u_j from x0.
    Returns (u (N, nu), x (N + 1, nx))."""
    def fwd(x, stage):
        Kj, kj = stage
        u = mm(Kj, x) + kj
        xn = mm(A, x) + mm(B, u)
        return xn, (u, xn)

    _, (u, xs) = jax.lax.scan(fwd, x0, (K, k), unroll=rec.unroll)
    return u, jnp.concatenate([x0[None], xs], axis=0)
