"""flexjax.qp.interior_point, the driver both backends share, on problems whose KKT solve is written
out here (a separable QP with box rows, whose Newton matrix is diagonal) and whose solutions are
known in closed form: it converges to them, keeps its best iterate, certifies infeasibility and maps
outcomes to statuses. The backends' own solves are checked against reference solvers in
test_qp.py and test_riccati.py."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flexjax.qp import interior_point
from flexjax.qp.status import Status


def _box_kkt(d, g, lo, hi, tol=1e-10):
    """The `KKT` of  min 1/2 z^T diag(d) z + g^T z  s.t.  lo <= z <= hi  (G = [I; -I], h = [hi; -lo])."""
    h = jnp.concatenate([hi, -lo])
    G = lambda z: jnp.concatenate([z, -z])
    Gt = lambda v: v[: d.shape[0]] - v[d.shape[0]:]

    def residuals(z, s, lam):
        return d * z + g + Gt(lam), G(z) + s - h, jnp.dot(s, lam) / s.shape[0], None

    def judge(rd, rp, mu, _):
        scales = 1.0 + jnp.max(jnp.abs(g)), 1.0 + jnp.max(jnp.abs(h))
        return interior_point.converged(rd, rp, mu, *scales, tol), interior_point.scaled_error(rd, rp, mu, *scales)

    def factor(W):
        return d + Gt(W * jnp.concatenate([jnp.ones_like(d), -jnp.ones_like(d)]))  # diag(H + G^T W G)

    def newton(K, rd, rp, _, rc, s, lam):
        dz = (-rd + Gt((rc - lam * rp) / s)) / K
        ds = -rp - G(dz)
        return dz, ds, (-rc - lam * ds) / s

    return interior_point.KKT(residuals, judge, factor, newton), G, Gt, h


def _solve(d, g, lo, hi, iterations=40):
    kkt, G, Gt, h = _box_kkt(d, g, lo, hi)
    z0 = -g / d
    s0, lam0 = interior_point.start(h - G(z0), jnp.array(False), jnp.max(jnp.abs(g)), 1.0, d.dtype)
    (z, s, lam, err), lam_last = interior_point.iterate(kkt, z0, s0, lam0, iterations=iterations)
    return z, s, lam, err, interior_point.infeasible(lam_last, Gt, h, 1.0)


def test_converges_to_the_clipped_minimiser():
    """Separable: the solution is clip(-g / d, lo, hi), with multipliers on the clipped coordinates
    only; a batch under vmap gives each instance's single solve."""
    rng = np.random.default_rng(0)
    n, batch = 6, 16
    d = rng.uniform(0.1, 10.0, (batch, n))
    g = rng.uniform(-5.0, 5.0, (batch, n))
    lo, hi = -rng.uniform(0.1, 1.0, (batch, n)), rng.uniform(0.1, 1.0, (batch, n))
    z, s, lam, err, cert = jax.jit(jax.vmap(_solve))(*map(jnp.asarray, (d, g, lo, hi)))
    exact = np.clip(-g / d, lo, hi)
    np.testing.assert_allclose(z, exact, atol=1e-8)
    assert np.all(np.asarray(err) <= 1e-10) and not np.asarray(cert).any()
    # multipliers: stationarity d z + g + lam_hi - lam_lo = 0 holds at the exact solution
    lam = np.asarray(lam)
    np.testing.assert_allclose(lam[:, :n] - lam[:, n:], -(d * exact + g), atol=1e-6)
    for i in (0, 7):
        one = jax.jit(_solve)(*(jnp.asarray(a[i]) for a in (d, g, lo, hi)))
        np.testing.assert_allclose(one[0], z[i], rtol=0, atol=1e-12)


def test_the_iteration_cap_keeps_the_best_iterate():
    """Stopped after 2 iterations: the returned error is the smallest seen, and larger than at
    convergence."""
    d, g = jnp.array([1.0, 2.0]), jnp.array([-3.0, 1.0])
    lo, hi = jnp.array([-1.0, -1.0]), jnp.array([1.0, 1.0])
    err2 = float(_solve(d, g, lo, hi, iterations=2)[3])
    err40 = float(_solve(d, g, lo, hi)[3])
    assert err40 <= 1e-10 < err2 < np.inf


def test_an_infeasible_box_is_certified():
    """lo > hi: no point satisfies the rows; the last multipliers give the Farkas certificate."""
    _, _, _, err, cert = _solve(jnp.array([1.0]), jnp.array([0.0]), jnp.array([1.0]), jnp.array([-1.0]))
    assert bool(cert) and float(err) > 1e-10


@pytest.mark.parametrize("finite, solved, certificate, expected", [
    (False, True, False, Status.BAD_INPUT), (True, True, True, Status.SOLVED),
    (True, False, True, Status.PRIMAL_INFEASIBLE), (True, False, False, Status.MAX_ITERATIONS)])
def test_status(finite, solved, certificate, expected):
    assert int(interior_point.status(jnp.array(finite), jnp.array(solved), jnp.array(certificate))) == expected
