"""ADMM backend (jaxopt's BoxOSQP) for  minimise 1/2 z^T H z + g^T z  subject to  G z <= h.

Same contract as `flexjax.qp.ipm.solve`, so `flexjax.qp.solve_qp` (and its implicit gradients)
can dispatch to either. Selected with `SolverConfig(backend="osqp")`; the interior point method
stays the default.

Caveats (see DESIGN.md section 3):
  * jaxopt is archived (no maintenance since 2025-04). This backend is kept for comparison only.
  * ADMM converges to modest accuracy: use tol ~ 1e-3..1e-5 with it, not the IPM's 1e-9 (at 1e-9
    it runs all `max_iterations` and relies on polishing). Mind that the tolerance is relative to
    1 + |g|_inf (~2e5 on the herdt QPs), so a SOLVED status at 1e-3 can leave weakly weighted
    components (last CoP changes, far footholds, step durations) off by 0.1.
  * Under `vmap`, jaxopt's `while_loop` runs every instance until the slowest one has converged
    (or `maxiter`), and its `lax.cond`s (step-size update, termination check) become selects that
    evaluate both branches, including a fresh factorisation, every iteration.

What this wrapper adds to jaxopt:
  * Ruiz equilibration of the KKT matrix plus cost scaling (as OSQP does; jaxopt does not). The
    flexjax QPs need it: the Hessian's diagonal spans about 1e-4 .. 4e6.
  * A direct (Cholesky) solve of the ADMM linear system, refactored only when the step size
    changes, that keeps float32 data in float32.
  * Solution polishing on the active set ADMM found (`flexjax.qp.ipm.polish`, as OSQP's
    `polishing` plus a few active-set corrections): ADMM alone gets z only to ~1e-1 on these QPs.
  * A status computed here with the IPM's criterion (`ipm.kkt_error <= tol`), and primal
    infeasibility from a Farkas certificate built from the diverging ADMM multipliers (jaxopt's
    own test is off: it fires falsely on feasible flexjax QPs).
  * Non-finite input is replaced by a trivial problem and reported as BAD_INPUT.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from flexjax.qp import ipm
from flexjax.qp.rows import Layout, Rows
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


def solve(H, g, G, h, *, iterations: int = 40, tol: float = 1e-9, init=None, polish: bool = True,
          layout: Layout = Layout()):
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
        layout: static `flexjax.qp.rows.Layout` of G, used by the polish; else BAD_INPUT.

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
    finite, H, g, G, h = ipm.sanitise(H, g, G, h, Rows(G, layout).conforms())
    tol = _tolerance(tol, dtype)
    eps = float(jnp.finfo(dtype).eps)
    tiny = float(jnp.finfo(dtype).tiny) ** 0.5
    dscale, pscale = 1.0 + jnp.max(jnp.abs(g)), 1.0 + jnp.max(jnp.abs(h))

    with jax.default_matmul_precision("highest"):
        Hs, gs, Gs, hs, D, E, c = ruiz(H, g, G, h)
        # jaxopt's stopping test is absolute on the scaled residuals: choose its tolerance so that
        # passing it implies the unscaled relative criterion (z = D zs, rp = rp_s / E,
        # rd = rd_s / (c D)).
        tol_s = tol * jnp.minimum(pscale * jnp.min(E), dscale * c * jnp.min(D))
        tol_s = jnp.maximum(tol_s, 10.0 * eps)
        solver = BoxOSQP(
            eq_qp_solve="lu",  # direct solve; the factorisation is replaced by _CholeskySolver
            # jaxopt's infeasibility test (off by default under jit) fires falsely on feasible
            # flexjax QPs within the first iterations (its certificate uses one ADMM step's
            # dual change, unnormalised) and then stops the loop; its branches also break
            # lax.cond for float32 data under x64. The certificate test below replaces it.
            check_primal_dual_infeasability=False,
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
        xs, ys = (a.astype(dtype) for a in (sol.primal[0], sol.dual_eq))
        z = D * xs
        lam = jnp.maximum(E * ys / c, 0.0)
        # Slack floored at eps * (1 + |h|_inf) > 0 so that the implicit-gradient KKT system stays
        # regular at weakly active constraints (ADMM gives lam = 0 and s = 0 there exactly).
        s = jnp.maximum(h - _mv(G, z), eps * pscale)
        if polish:
            # The ADMM point identifies the active set; solve the equality-constrained QP on it
            # (OSQP's "polishing", plus a few active-set corrections). Never makes it worse.
            # No larger-delta retries (delta_max = delta): from the cruder ADMM point they cost a
            # solve (measured on test_osqp_backend_matches_reference's 48 states: 45 SOLVED with
            # retries, 46 without).
            z, s, lam = ipm.polish(H, g, G, h, z, s, lam, passes=POLISH_PASSES, delta_max=1e-9, layout=layout)
        err = ipm.kkt_error(H, g, G, h, z, s, lam, layout=layout)
        # Farkas certificate of primal infeasibility from the (diverging) ADMM multipliers.
        y_n = jnp.maximum(ys, 0.0) * E
        y_n = y_n / jnp.maximum(jnp.max(y_n), tiny)
        gnorm = jnp.max(jnp.abs(_mv(G.T, y_n))) / (1.0 + jnp.max(jnp.abs(G)))
        certificate = (jnp.dot(h, y_n) < -1e-6) & (gnorm < 1e-3)
    converged = err <= tol
    infeasible = ~converged & certificate
    status = jnp.where(
        ~finite,
        Status.BAD_INPUT,
        jnp.where(converged, Status.SOLVED, jnp.where(infeasible, Status.PRIMAL_INFEASIBLE, Status.MAX_ITERATIONS)),
    ).astype(jnp.int32)
    zero = ~finite | ~jnp.isfinite(err)
    return (
        jnp.where(zero, 0.0, z),
        jnp.where(zero, 0.0, lam),
        jnp.where(zero, 1.0, s),
        status,
    )
