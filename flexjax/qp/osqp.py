"""ADMM backend (jaxopt's BoxOSQP) for  minimise 1/2 z^T H z + g^T z  subject to  G z <= h.

Same contract as `flexjax.qp.ipm.solve`, so `flexjax.qp.solve_qp` (and its implicit gradients)
can dispatch to either. Selected with `SolverConfig(backend="osqp")`; the interior point method
stays the default.

Caveats (see DESIGN.md section 3):
  * jaxopt is archived (no maintenance since 2025-04). This backend is kept for comparison only.
  * ADMM converges to modest accuracy: use tol ~ 1e-3..1e-5 with it, not the IPM's 1e-9.
  * Under `vmap`, jaxopt's `while_loop` runs every instance until the slowest one has converged
    (or `maxiter`), and its `lax.cond`s (step-size update, termination check) become selects that
    evaluate both branches, including a fresh LU factorisation, every iteration.

What this wrapper adds to jaxopt:
  * Ruiz equilibration of the KKT matrix plus cost scaling (as OSQP does; jaxopt does not). The
    flexjax QPs need it: the Hessian's diagonal spans about 1e-4 .. 4e6.
  * A direct (LU) solve of the ADMM linear system (`eq_qp_solve="lu"`), refactored only when the
    step size changes.
  * Infeasibility detection under jit (jaxopt's certificate test, forced on), and a final status
    computed here on the unscaled problem with the IPM's criterion: residuals relative to
    1 + |g|_inf (dual) and 1 + |h|_inf (primal).
  * Non-finite input is replaced by a trivial problem and reported as BAD_INPUT.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from flexjax.qp.status import Status

HIGHEST = jax.lax.Precision.HIGHEST

#: Ruiz equilibration sweeps (OSQP's default is 10).
RUIZ_ITERATIONS = 10
_SCALE_MIN, _SCALE_MAX = 1e-4, 1e4
#: Active-set passes of the solution polishing (each costs one Cholesky, like an IPM iteration).
POLISH_PASSES = 12


def _mv(A, x):
    return jnp.matmul(A, x, precision=HIGHEST)


def max_iterations(iterations: int) -> int:
    """ADMM iteration cap for a given `SolverConfig.iterations` (IPM iteration count)."""
    return max(int(iterations) * 50, 4000)


def _tolerance(tol, dtype):
    """`tol`, floored where the dtype cannot reach it (float32: about 1e-4)."""
    eps = float(jnp.finfo(dtype).eps)
    return max(float(tol), 1e3 * eps)


def _limit(norm):
    """OSQP's limit_scaling: norms below 1e-4 count as 1 (empty rows stay unscaled), cap at 1e4."""
    return jnp.minimum(jnp.where(norm < _SCALE_MIN, 1.0, norm), _SCALE_MAX)


def _safe_inv_sqrt(norm):
    return 1.0 / jnp.sqrt(_limit(norm))


def ruiz(H, g, G, h, iterations: int = RUIZ_ITERATIONS):
    """Ruiz equilibration of [[H, G^T], [G, 0]] with cost scaling, as OSQP's `scale_data`.

    Each sweep scales columns (D) and constraint rows (E) by the inverse square roots of their
    infinity norms in the KKT matrix, then rescales the cost by 1 / max(mean column norm of H,
    |g|_inf). Norms below 1e-4 are left alone and factors are limited to [1e-4, 1e4].

    Returns (Hs, gs, Gs, hs, D, E, c) with Hs = c D H D, gs = c D g, Gs = E G D, hs = E h, so that
    z = D zs and lam = E lam_s / c.
    """
    n, m = H.shape[0], G.shape[0]

    def sweep(carry, _):
        Hs, Gs, gs, D, E, c = carry
        col = jnp.maximum(jnp.max(jnp.abs(Hs), axis=0), jnp.max(jnp.abs(Gs), axis=0))
        row = jnp.max(jnp.abs(Gs), axis=1)
        d, e = _safe_inv_sqrt(col), _safe_inv_sqrt(row)
        Hs = d[:, None] * Hs * d[None, :]
        Gs = e[:, None] * Gs * d[None, :]
        gs = d * gs
        cost = jnp.maximum(jnp.mean(jnp.max(jnp.abs(Hs), axis=0)), _limit(jnp.max(jnp.abs(gs))))
        ct = 1.0 / _limit(cost)
        return (ct * Hs, Gs, ct * gs, D * d, E * e, c * ct), None

    init = (H, G, g, jnp.ones((n,), H.dtype), jnp.ones((m,), H.dtype), jnp.ones((), H.dtype))
    (Hs, Gs, gs, D, E, c), _ = jax.lax.scan(sweep, init, None, length=iterations)
    return Hs, gs, Gs, E * h, D, E, c


class _CholeskySolver:
    """Direct solver of ADMM's linear system (Hs + sigma I + rho Gs^T Gs) x = b for jaxopt.

    Replaces jaxopt's `OSQPLUSolver`: the matrix is symmetric positive definite, so Cholesky is
    enough, and it keeps the input dtype (jaxopt's builds `jnp.eye` in the default dtype, which
    silently promotes float32 problems to float64 when x64 is enabled). Refactored only when
    jaxopt changes the step size rho.
    """

    @staticmethod
    def _factor(Q, A, sigma, rho_bar):
        n = Q.shape[0]
        K = Q + jnp.asarray(sigma, Q.dtype) * jnp.eye(n, dtype=Q.dtype)
        K = K + jnp.asarray(rho_bar, Q.dtype) * jnp.matmul(A.T, A, precision=HIGHEST)
        return jnp.linalg.cholesky(K)

    def init_state(self, init_params, params_Q, params_A, sigma, rho_bar):
        return (params_Q, params_A, sigma), self._factor(params_Q, params_A, sigma, rho_bar)

    def update_stepsize(self, solver_state, rho_bar):
        (Q, A, sigma), _ = solver_state
        return (Q, A, sigma), self._factor(Q, A, sigma, rho_bar)

    def run(self, b, osqp_state):
        _, L = osqp_state.solver_state
        x = jax.scipy.linalg.cho_solve((L, True), b.astype(L.dtype))
        return x, osqp_state.solver_state


def _polish(Hs, gs, Gs, hs, active, delta, refine: int):
    """Equality-constrained QP on a guessed active set (OSQP's solution polishing), scaled data.

    Solves  min 1/2 x^T Hs x + gs^T x  s.t.  Gs_A x = hs_A  through the regularised KKT system
    [[Hs, Gs_A^T], [Gs_A, -delta I]] (eliminating the multipliers: one Cholesky of
    Hs + Gs_A^T Gs_A / delta, the cost of one IPM iteration), then `refine` steps of iterative
    refinement on the unregularised KKT residual. Returns (x, y) with y = 0 off the active set.
    """
    a = active.astype(Hs.dtype)
    Ga = Gs * a[:, None]
    K = Hs + jnp.matmul(Ga.T, Ga, precision=HIGHEST) / delta
    L = jnp.linalg.cholesky(K)

    def correction(r1, r2):
        dx = jax.scipy.linalg.cho_solve((L, True), r1 + _mv(Ga.T, r2) / delta)
        dy = (_mv(Ga, dx) - r2) / delta
        return dx, dy

    x = jnp.zeros_like(gs)
    y = jnp.zeros_like(hs)
    for _ in range(refine + 1):
        r1 = -gs - _mv(Hs, x) - _mv(Ga.T, y)
        r2 = a * hs - _mv(Ga, x)
        dx, dy = correction(r1, r2)
        x, y = x + dx, y + a * dy
    return x, y


def solve(H, g, G, h, *, iterations: int = 40, tol: float = 1e-9, init=None, polish: bool = True):
    """Solve one QP with ADMM (jaxopt BoxOSQP); vmap for a batch.

    Args:
        H: (n, n) symmetric positive definite. g: (n,). G: (m, n). h: (m,).
        iterations: the IPM iteration count of `SolverConfig`; ADMM runs at most
            `max_iterations(iterations)` = max(50 * iterations, 4000) iterations.
        tol: tolerance on residuals relative to 1 + |g|_inf (dual) and 1 + |h|_inf (primal), as
            in the IPM; floored at 1e3 * eps of the dtype (about 1.2e-4 in float32). ADMM alone
            rarely gets below about 1e-6 on the flexjax QPs (they are badly conditioned: the
            Hessian's eigenvalues span 1e-4 .. 1e7); `polish` usually lands on the exact solution.
            ADMM stops at `tol` (scaled), so a loose tol (1e-4) plus polishing is the fast choice.
        init: optional (n,) warm start of the primal variable.
        polish: static; after ADMM, solve the equality-constrained QP on the active set that ADMM
            found (as OSQP's `polishing`) and keep it when its residuals are smaller.

    Returns:
        (z (n,), lam (m,), s (m,), status ()) as `ipm.solve`: lam >= 0 multipliers of G z <= h,
        s slacks h - G z (floored at a tiny positive number), status a `Status` code. Outputs are
        finite for any input. Not differentiable by itself: `flexjax.qp.solve_qp` wraps it with
        implicit gradients.
    """
    from jaxopt import BoxOSQP  # optional, archived dependency: import only when selected

    dtype = jnp.result_type(H, g, G, h, float)
    H, g, G, h = (jnp.asarray(a, dtype) for a in (H, g, G, h))
    n, m = H.shape[0], G.shape[0]
    finite = (
        jnp.all(jnp.isfinite(H)) & jnp.all(jnp.isfinite(g)) & jnp.all(jnp.isfinite(G)) & jnp.all(jnp.isfinite(h))
    )
    H = jnp.where(finite, H, jnp.eye(n, dtype=dtype))
    g = jnp.where(finite, g, 0.0)
    G = jnp.where(finite, G, 0.0)
    h = jnp.where(finite, h, 1.0)
    tol = _tolerance(tol, dtype)
    eps = float(jnp.finfo(dtype).eps)
    tiny = float(jnp.finfo(dtype).tiny) ** 0.5
    dscale, pscale = 1.0 + jnp.max(jnp.abs(g)), 1.0 + jnp.max(jnp.abs(h))

    def unscaled(xs, ys):
        z = D * xs
        lam = jnp.maximum(E * ys / c, 0.0)
        r = h - _mv(G, z)
        rp = jnp.max(jnp.maximum(-r, 0.0)) / pscale
        rd = jnp.max(jnp.abs(_mv(H, z) + g + _mv(G.T, lam))) / dscale
        ok = jnp.all(jnp.isfinite(z)) & jnp.all(jnp.isfinite(lam))
        return z, lam, r, jnp.where(ok, jnp.maximum(rp, rd), jnp.inf)

    with jax.default_matmul_precision("highest"):
        Hs, gs, Gs, hs, D, E, c = ruiz(H, g, G, h)
        # jaxopt's stopping test is absolute on the scaled residuals: choose its tolerance so that
        # passing it implies the unscaled relative criterion (z = D zs, rp = rp_s / E,
        # rd = rd_s / (c D)).
        tol_s = tol * jnp.minimum(pscale * jnp.min(E), dscale * c * jnp.min(D))
        tol_s = jnp.maximum(tol_s, 10.0 * eps)
        solver = BoxOSQP(
            eq_qp_solve="lu",  # direct solve; the factorisation is replaced by _CholeskySolver
            # jaxopt's default turns the infeasibility test off under jit; its branches return
            # Python floats, which breaks lax.cond for float32 data when x64 is enabled, so
            # float32 relies on the certificate test below only.
            check_primal_dual_infeasability=dtype == jnp.float64,
            stepsize_updates_frequency=50,  # every 10 (jaxopt's default) can cycle on these QPs
            maxiter=max_iterations(iterations),
            tol=1.0,  # placeholder: replaced by the data-dependent tol_s below
            implicit_diff=False,  # solve_qp differentiates (custom_vjp); no custom_root here
            unroll=False,  # a lax.while_loop, not a scan over maxiter
            jit=True,
        )
        # jaxopt reads self.tol only inside traced code (the loop condition and its status), so a
        # traced tolerance works; a dataclass field cannot be passed one through __init__ checks.
        object.__setattr__(solver, "tol", tol_s)
        object.__setattr__(solver, "_eq_qp_solve_impl", _CholeskySolver())
        # jaxopt starts error and rho_bar as Python floats (float64 under x64): cast them to the
        # problem's dtype so that float32 problems stay float32 through its lax.cond branches.
        init_state = solver.init_state

        def typed_init_state(*args, **kwargs):
            st = init_state(*args, **kwargs)
            return st._replace(error=jnp.asarray(jnp.inf, dtype), rho_bar=jnp.asarray(st.rho_bar, dtype))

        object.__setattr__(solver, "init_state", typed_init_state)
        lo = jnp.full((m,), -jnp.inf, dtype)
        if init is not None:
            x0 = jnp.where(jnp.all(jnp.isfinite(init)), jnp.asarray(init, dtype) / D, 0.0)
        else:
            x0 = jnp.zeros((n,), dtype)
        init_params = solver.init_params(x0, (Hs, gs), Gs, (lo, hs))
        sol, state = solver.run(init_params, params_obj=(Hs, gs), params_eq=Gs, params_ineq=(lo, hs))
        xs, zbox, ys = (a.astype(dtype) for a in (sol.primal[0], sol.primal[1], sol.dual_eq))
        z, lam, r, err = unscaled(xs, ys)
        if polish:
            # OSQP's active-set guess for an upper bound, then primal-dual active-set updates
            # A <- {i : y_i + (Gs x - hs)_i > 0}; the iterate with the smallest residual is kept.
            delta = max(1e-6, eps**0.5)
            refine = 3 if dtype == jnp.float64 else 5

            def polish_pass(carry, _):
                active, best = carry
                xp, yp = _polish(Hs, gs, Gs, hs, active, delta, refine)
                cand = unscaled(xp, yp)
                better = cand[3] < best[3]
                best = tuple(jnp.where(better, a, b) for a, b in zip(cand, best))
                return ((yp + _mv(Gs, xp) - hs) > 0, best), None

            (_, (z, lam, r, err)), _ = jax.lax.scan(
                polish_pass, ((hs - zbox) < ys, (z, lam, r, err)), None, length=POLISH_PASSES
            )
        # Farkas certificate of primal infeasibility from the (diverging) ADMM multipliers.
        y_n = jnp.maximum(ys, 0.0) * E
        y_n = y_n / jnp.maximum(jnp.max(y_n), tiny)
        gnorm = jnp.max(jnp.abs(_mv(G.T, y_n))) / (1.0 + jnp.max(jnp.abs(G)))
        certificate = (jnp.dot(h, y_n) < -1e-6) & (gnorm < 1e-3)
    converged = err <= tol
    infeasible = ~converged & ((state.status == BoxOSQP.PRIMAL_INFEASIBLE) | certificate)
    status = jnp.where(
        ~finite,
        Status.BAD_INPUT,
        jnp.where(converged, Status.SOLVED, jnp.where(infeasible, Status.PRIMAL_INFEASIBLE, Status.MAX_ITERATIONS)),
    ).astype(jnp.int32)
    # Slack floored at eps * (1 + |h|_inf) > 0 so that the implicit-gradient KKT system stays
    # regular at weakly active constraints (ADMM and polishing give lam = 0 and s = 0 exactly).
    s = jnp.maximum(r, eps * pscale)
    zero = ~finite | ~jnp.isfinite(err)
    return (
        jnp.where(zero, 0.0, z),
        jnp.where(zero, 0.0, lam),
        jnp.where(zero, 1.0, s),
        status,
    )
