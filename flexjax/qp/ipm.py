"""Fixed-iteration primal-dual interior point method (Mehrotra predictor-corrector) for

    minimise 1/2 z^T H z + g^T z   subject to   G z <= h,

with H symmetric positive definite. Every iteration factors H + G^T diag(lambda / s) G once by
Cholesky and solves twice (predictor, corrector). The number of iterations is fixed, so the solve
has no data-dependent control flow: `vmap` costs nothing extra and one slow instance never makes the
batch iterate longer. Iterates of an instance that has converged are frozen.

Robustness: non-finite input is replaced by a trivial problem and reported as BAD_INPUT; slacks and
multipliers are floored; H is regularised by a tiny multiple of the identity. Every matrix product
uses precision HIGHEST (no TF32 on GPU).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from flexjax.qp.status import Status

HIGHEST = jax.lax.Precision.HIGHEST


def _mv(A, x):
    return jnp.matmul(A, x, precision=HIGHEST)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class IPMState:
    z: jax.Array  # (n,) primal
    s: jax.Array  # (m,) slack, G z + s = h
    lam: jax.Array  # (m,) multiplier
    done: jax.Array  # () bool


def _residuals(H, g, G, h, z, s, lam):
    rd = _mv(H, z) + g + _mv(G.T, lam)
    rp = _mv(G, z) + s - h
    mu = jnp.dot(s, lam) / s.shape[0]
    return rd, rp, mu


def _scales(H, g, G, h):
    return 1.0 + jnp.max(jnp.abs(g)), 1.0 + jnp.max(jnp.abs(h))


def _converged(rd, rp, mu, dscale, pscale, tol):
    return (
        (jnp.max(jnp.abs(rd)) <= tol * dscale)
        & (jnp.max(jnp.abs(rp)) <= tol * pscale)
        & (mu <= 1e-3 * tol)
    )


def _max_step(v, dv):
    """Largest alpha in (0, 1] with v + alpha dv >= 0 (v > 0)."""
    ratio = jnp.where(dv < 0, -v / jnp.where(dv < 0, dv, -1.0), jnp.inf)
    return jnp.minimum(1.0, jnp.min(ratio))


def solve(H, g, G, h, *, iterations: int = 40, tol: float = 1e-9, init=None):
    """Solve one QP (vmap for a batch).

    Args:
        H: (n, n) symmetric positive definite. g: (n,). G: (m, n). h: (m,).
        iterations: static number of interior-point iterations.
        tol: tolerance on residuals relative to 1 + |g|_inf (dual) and 1 + |h|_inf (primal); the
            average complementarity must fall below tol * 1e-3.
        init: optional (z,) warm start of the primal variable.

    Returns:
        (z (n,), lam (m,), s (m,), status ()) with status a `Status` code. Outputs are finite for any
        input. Not differentiable by itself: `flexjax.qp.solve_qp` wraps it with implicit gradients.
    """
    dtype = jnp.result_type(H, g, G, h, float)
    n, m = H.shape[0], G.shape[0]
    finite = (
        jnp.all(jnp.isfinite(H)) & jnp.all(jnp.isfinite(g)) & jnp.all(jnp.isfinite(G)) & jnp.all(jnp.isfinite(h))
    )
    H = jnp.where(finite, H, jnp.eye(n, dtype=dtype))
    g = jnp.where(finite, g, 0.0)
    G = jnp.where(finite, G, 0.0)
    h = jnp.where(finite, h, 1.0)
    eps = jnp.finfo(dtype).eps
    reg = 1e3 * eps * (1.0 + jnp.max(jnp.abs(jnp.diag(H))))
    Hr = H + reg * jnp.eye(n, dtype=dtype)
    floor = 1e3 * jnp.finfo(dtype).tiny ** 0.5 if dtype == jnp.float64 else 1e-20
    dscale, pscale = _scales(H, g, G, h)
    tol = jnp.maximum(tol, 100.0 * eps)  # float32 cannot reach float64 tolerances

    # Initial point: unconstrained minimiser (or warm start), slack pushed into the interior.
    L0 = jnp.linalg.cholesky(Hr)
    z0 = jax.scipy.linalg.cho_solve((L0, True), -g)
    if init is not None:
        z0 = jnp.where(jnp.all(jnp.isfinite(init)), init.astype(dtype), z0)
    r0 = h - _mv(G, z0)
    s0 = jnp.maximum(r0, 1.0)
    lam0 = jnp.ones((m,), dtype)

    def newton(W, L, rd, rp, rc, s, lam):
        # (H + G^T W G) dz = -rd + G^T ((rc - lam * rp) / s)
        rhs = -rd + _mv(G.T, (rc - lam * rp) / s)
        dz = jax.scipy.linalg.cho_solve((L, True), rhs)
        ds = -rp - _mv(G, dz)
        dlam = (-rc - lam * ds) / s
        return dz, ds, dlam

    def body(state: IPMState, _):
        z, s, lam = state.z, state.s, state.lam
        rd, rp, mu = _residuals(H, g, G, h, z, s, lam)
        done = state.done | _converged(rd, rp, mu, dscale, pscale, tol)
        W = lam / s
        K = Hr + jnp.matmul(G.T * W[None, :], G, precision=HIGHEST)
        L = jnp.linalg.cholesky(K)
        # predictor (affine scaling)
        dz_a, ds_a, dl_a = newton(W, L, rd, rp, s * lam, s, lam)
        a_aff = jnp.minimum(_max_step(s, ds_a), _max_step(lam, dl_a))
        mu_aff = jnp.dot(s + a_aff * ds_a, lam + a_aff * dl_a) / m
        sigma = jnp.clip((mu_aff / jnp.maximum(mu, floor)) ** 3, 0.0, 1.0)
        # corrector
        rc = s * lam + ds_a * dl_a - sigma * mu
        dz, ds, dl = newton(W, L, rd, rp, rc, s, lam)
        alpha = 0.99 * jnp.minimum(_max_step(s, ds), _max_step(lam, dl))
        z_n = z + alpha * dz
        s_n = jnp.maximum(s + alpha * ds, floor)
        lam_n = jnp.maximum(lam + alpha * dl, floor)
        ok = jnp.all(jnp.isfinite(z_n)) & jnp.all(jnp.isfinite(s_n)) & jnp.all(jnp.isfinite(lam_n))
        keep = done | ~ok
        new = IPMState(
            z=jnp.where(keep, z, z_n),
            s=jnp.where(keep, s, s_n),
            lam=jnp.where(keep, lam, lam_n),
            done=done | ~ok,
        )
        return new, None

    state = IPMState(z=z0, s=s0, lam=lam0, done=jnp.array(False))
    state, _ = jax.lax.scan(body, state, None, length=iterations)
    z, s, lam = state.z, state.s, state.lam
    rd, rp, mu = _residuals(H, g, G, h, z, s, lam)
    converged = _converged(rd, rp, mu, dscale, pscale, tol)
    # Farkas certificate of primal infeasibility: lam >= 0, G^T lam ~ 0, h^T lam < 0.
    lam_n = lam / jnp.maximum(jnp.max(lam), floor)
    gnorm = jnp.max(jnp.abs(_mv(G.T, lam_n))) / (1.0 + jnp.max(jnp.abs(G)))
    infeasible = (jnp.dot(h, lam_n) < -1e-6) & (gnorm < 1e-5) & ~converged
    status = jnp.where(
        ~finite,
        Status.BAD_INPUT,
        jnp.where(converged, Status.SOLVED, jnp.where(infeasible, Status.PRIMAL_INFEASIBLE, Status.MAX_ITERATIONS)),
    ).astype(jnp.int32)
    zero = ~finite
    return (
        jnp.where(zero, 0.0, z),
        jnp.where(zero, 0.0, lam),
        jnp.where(zero, 0.0, s),
        status,
    )
