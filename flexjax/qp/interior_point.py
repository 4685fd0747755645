"""The primal-dual interior point method of every flexjax QP solver, over a pluggable KKT solve.

The problem is  minimise 1/2 z^T H z + g^T z  subject to  G z + s = h, s >= 0,  in whatever form a
backend stores it: `flexjax.qp.ipm` holds the condensed H and G densely, `flexjax.qp.riccati` the
stage-wise problem, whose Newton systems a Riccati recursion solves in O(N). A backend describes its
problem to this driver by a `KKT`: the residuals of a point, and the factorisation and solve of the
Newton system (H + G^T diag(lam / s) G) dz = rhs. The driver owns everything else, once:

* `start`: the starting slacks and multipliers;
* `iterate`: Mehrotra's predictor-corrector (one factorisation, two solves per iteration), the
  iteration cap (`lax.while_loop`), the freeze of a non-finite step and the memory of the best
  iterate (smallest scaled KKT error: near convergence Newton steps on badly conditioned problems can
  make the iterate worse again);
* `converged` / `scaled_error`: the stopping test;
* `infeasible`: the Farkas certificate of primal infeasibility;
* `status`: the per-instance `Status`.

Under `vmap` the loop runs until every instance of the batch has converged or the cap is reached;
the iterates of converged instances are frozen, so an instance's result does not depend on the
rest of its batch. Each backend then polishes the best iterate on its active set (an exact
equality-constrained solve, which needs the backend's own linear algebra).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp

from flexjax.qp.status import Status


def converged(rd, rp, mu, dscale, pscale, tol):
    """() bool: dual residual rd <= tol dscale, primal residual rp <= tol pscale (inf-norms) and mean
    complementarity mu <= 1e-3 tol."""
    return (
        (jnp.max(jnp.abs(rd)) <= tol * dscale)
        & (jnp.max(jnp.abs(rp)) <= tol * pscale)
        & (mu <= 1e-3 * tol)
    )


def scaled_error(rd, rp, mu, dscale, pscale):
    """Scaled KKT error: `converged` holds iff it is <= tol (inf where non-finite)."""
    err = jnp.maximum(jnp.max(jnp.abs(rd)) / dscale, jnp.max(jnp.abs(rp)) / pscale)
    err = jnp.maximum(err, 1e3 * mu)
    return jnp.where(jnp.isfinite(err), err, jnp.inf)


def max_step(v, dv):
    """Largest alpha in (0, 1] with v + alpha dv >= 0 (v > 0)."""
    ratio = jnp.where(dv < 0, -v / jnp.where(dv < 0, dv, -1.0), jnp.inf)
    return jnp.minimum(1.0, jnp.min(ratio))


def floor_of(dtype):
    """The floor of slacks and multipliers: they stay positive, and W = lam / s finite."""
    return 1e3 * jnp.finfo(dtype).tiny ** 0.5 if dtype == jnp.float64 else 1e-20


@dataclasses.dataclass(frozen=True)
class KKT:
    """A backend's problem as the driver sees it (closures over the backend's data).

    Attributes:
        residuals: (z, s, lam) -> (rd (n,), rp (m,), mu (), aux): the dual residual H z + g + G^T lam,
            the primal residual G z + s - h, the mean complementarity s^T lam / m, and whatever the
            backend reuses in its Newton solve (a pytree; e.g. the point's states).
        judge: (rd, rp, mu, aux) -> (converged () bool, err ()): the stopping test and the scaled
            error of a point from its residuals.
        factor: W (m,) -> a factorisation of H + G^T diag(W) G (a pytree).
        newton: (fac, rd, rp, aux, rc, s, lam) -> (dz, ds, dlam): the Newton step of the KKT system
            with complementarity residual rc (the linearisation of s * lam = rc's target).
    """

    residuals: Callable[..., Any]
    judge: Callable[..., Any]
    factor: Callable[..., Any]
    newton: Callable[..., Any]


def start(h_minus_Gz, warm, g_max, G_max, dtype):
    """(s0 (m,), lam0 (m,)): the starting slacks and multipliers for a primal start z0 with residual
    h - G z0 = `h_minus_Gz`.

    The slacks are pushed into the interior: s0 >= 1, or >= 1e-2 for a warm start (`warm`, traced).
    Measured in the closed loop (walking push, Herdt size): a floor of 1 gave no fewer iterations than
    a cold start, 1e-2 about 11 % fewer, 1e-4 fewer on walking but more on recovery (with multipliers
    at the dual scale below, 1e-2 and 1e-3 remain the fastest floors, by 0-15 % over cold; 1 and
    1e-1 no faster than cold).

    The multipliers start at the problem's dual scale: G^T lam balances g, so
    |lam| ~ 0.1 (1 + |g|_inf) / (1 + |G|_max) (`g_max`, `G_max`). The flexjax QPs have
    |g| ~ 1e5..1e6 and |G| ~ 1 (paper coordinates), optimal multipliers ~1e2..1e5. Measured
    (float64, cold, bench QPs): a start at lam = 1 took 22.7 iterations on average at the Herdt size
    and 18.8 at the paper size; this start 14.3 and 15.4 (0.01 instead of 0.1 gives the same counts,
    so the factor is not tuned to the problem).
    """
    s0 = jnp.maximum(h_minus_Gz, jnp.where(warm, 1e-2, 1.0))
    lam0 = jnp.full(h_minus_Gz.shape, 0.1 * (1.0 + g_max) / (1.0 + G_max), dtype)
    return s0, lam0


def iterate(kkt: KKT, z0, s0, lam0, *, iterations: int, fraction: float = 0.99, centrality: bool = False):
    """Mehrotra's predictor-corrector from (z0, s0, lam0), at most `iterations` (static) iterations.

    Args:
        kkt: the backend's `KKT`.
        fraction: static fraction of the step to the boundary of s, lam >= 0 that is taken.
        centrality: static; keep every s_i lam_i >= 1e-2 mu after each step (float32: else a few
            products collapse long before mu does and W = lam / s overflows the factorisation).

    Returns:
        ((z, s, lam, err): the iterate of smallest scaled KKT error, lam_last (m,): the last
        iterate's multipliers, which diverge on infeasible problems (`infeasible`)).
    """
    floor = floor_of(s0.dtype)
    m = s0.shape[0]

    def body(carry):
        i, z, s, lam, _, best, (rd, rp, mu, aux) = carry  # residuals of the current iterate
        fac = kkt.factor(lam / s)
        # predictor (affine scaling)
        dz_a, ds_a, dl_a = kkt.newton(fac, rd, rp, aux, s * lam, s, lam)
        a_aff = jnp.minimum(max_step(s, ds_a), max_step(lam, dl_a))
        mu_aff = jnp.dot(s + a_aff * ds_a, lam + a_aff * dl_a) / m
        sigma = jnp.clip((mu_aff / jnp.maximum(mu, floor)) ** 3, 0.0, 1.0)
        # corrector
        rc = s * lam + ds_a * dl_a - sigma * mu
        dz, ds, dl = kkt.newton(fac, rd, rp, aux, rc, s, lam)
        alpha = fraction * jnp.minimum(max_step(s, ds), max_step(lam, dl))
        z_n = z + alpha * dz
        s_n = jnp.maximum(s + alpha * ds, floor)
        lam_n = jnp.maximum(lam + alpha * dl, floor)
        if centrality:
            lam_n = jnp.maximum(lam_n, 1e-2 * (jnp.dot(s_n, lam_n) / m) / s_n)
        ok = jnp.all(jnp.isfinite(z_n)) & jnp.all(jnp.isfinite(s_n)) & jnp.all(jnp.isfinite(lam_n))
        # A non-finite step ends the loop at the current iterate (done, but not converged).
        z_n, s_n, lam_n = (jnp.where(ok, a, b) for a, b in zip((z_n, s_n, lam_n), (z, s, lam)))
        res_n = kkt.residuals(z_n, s_n, lam_n)
        conv, err = kkt.judge(*res_n)
        better = err < best[3]
        best = tuple(jnp.where(better, a, b) for a, b in zip((z_n, s_n, lam_n, err), best))
        return i + 1, z_n, s_n, lam_n, conv | ~ok, best, res_n

    def cond(carry):
        return (carry[0] < iterations) & ~carry[4]

    res0 = kkt.residuals(z0, s0, lam0)
    conv0, err0 = kkt.judge(*res0)
    carry = (jnp.array(0, jnp.int32), z0, s0, lam0, conv0, (z0, s0, lam0, err0), res0)
    _, _, _, lam_last, _, best, _ = jax.lax.while_loop(cond, body, carry)
    return best, lam_last


def infeasible(lam_last, Gt, h, G_max):
    """() bool: a Farkas certificate of primal infeasibility from the last IPM multipliers:
    lam >= 0, G^T lam ~ 0, h^T lam < 0 with lam normalised to max 1. `Gt`: v -> G^T v (n,);
    `G_max`: max |G| (polishing cannot produce a certificate: it comes from the IPM alone)."""
    lam_n = lam_last / jnp.maximum(jnp.max(lam_last), floor_of(lam_last.dtype))
    gnorm = jnp.max(jnp.abs(Gt(lam_n))) / (1.0 + G_max)
    return (jnp.dot(h, lam_n) < -1e-6) & (gnorm < 1e-5)


def status(finite, solved, certificate):
    """() int32 `Status`: BAD_INPUT for non-finite data, else SOLVED, else PRIMAL_INFEASIBLE where
    there is a certificate, else MAX_ITERATIONS."""
    return jnp.where(
        ~finite,
        Status.BAD_INPUT,
        jnp.where(solved, Status.SOLVED, jnp.where(certificate, Status.PRIMAL_INFEASIBLE, Status.MAX_ITERATIONS)),
    ).astype(jnp.int32)
