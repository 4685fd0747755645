"""flexjax.qp.small: closed-form inverse, pseudo-inverse and null projector of the stage blocks,
against numpy's eigendecomposition in float64."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flexjax.qp import small

CUT = 1e-10


def _reference(M, cut):
    w, V = np.linalg.eigh(0.5 * (M + M.T))
    keep = w > cut * (1.0 + np.max(np.abs(w)))
    inv = np.where(keep, 1.0 / np.where(keep, w, 1.0), 0.0)
    return (V * inv) @ V.T, (V * ~keep) @ V.T


def _cases(n, rng):
    """PSD matrices of every rank, scaled from 1e-6 to 1e6, with exact rank deficiency built from
    rows as the solver's D_A^T D_A is (rank-1 from one row, zero from none)."""
    out = [np.zeros((n, n)), np.eye(n), 1e6 * np.eye(n)]
    for scale in (1e-6, 1.0, 1e6):
        for rank in range(1, n + 1):
            for _ in range(4):
                D = rng.normal(size=(rank, n)) * np.sqrt(scale)
                out.append(D.T @ D)
    D = rng.normal(size=(1, n))
    out.append(np.concatenate([D, 2 * D]).T @ np.concatenate([D, 2 * D]))  # two parallel rows: rank 1
    return out


@pytest.mark.parametrize("n", [1, 2, 3])
def test_pinv_and_null_projector_match_eigh(n):
    rng = np.random.default_rng(n)
    cases = _cases(n, rng)
    Mp, Pn = jax.jit(jax.vmap(lambda M: small.pinv_and_null_projector(M, CUT)))(jnp.asarray(np.stack(cases)))
    for M, mp, pn in zip(cases, np.asarray(Mp), np.asarray(Pn)):
        mp_ref, pn_ref = _reference(M, CUT)
        scale = 1.0 + np.max(np.abs(mp_ref))
        np.testing.assert_allclose(mp, mp_ref, atol=1e-9 * scale, rtol=0)
        np.testing.assert_allclose(pn, pn_ref, atol=1e-9, rtol=0)
        # the defining properties: Pn projects onto the null space, Mp M is the range projector
        np.testing.assert_allclose(pn @ pn, pn, atol=1e-9)
        np.testing.assert_allclose(mp @ M + pn, np.eye(n), atol=1e-8)


@pytest.mark.parametrize("n", [1, 2, 3])
@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_spd_inverse(n, dtype):
    rng = np.random.default_rng(10 + n)
    mats = []
    for scale in (1e-3, 1.0, 1e3):
        for _ in range(8):
            D = rng.normal(size=(n + 2, n))
            mats.append(scale * (D.T @ D + 0.1 * np.eye(n)))
    inv = np.asarray(jax.jit(jax.vmap(small.spd_inverse))(jnp.asarray(np.stack(mats), dtype)))
    assert inv.dtype == np.dtype(dtype)
    tol = 1e-12 if dtype == "float64" else 2e-5
    for M, Mi in zip(mats, inv):
        ref = np.linalg.inv(M)
        assert np.max(np.abs(Mi - ref)) <= tol * np.linalg.cond(M) * np.max(np.abs(ref))


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_solve_matches_numpy_and_pivots(dtype):
    """Gauss-Jordan `solve` against numpy's LU on random and badly scaled matrices, matrices
    I + C J (C, J positive semi-definite, up to 1e6) and KKT matrices with zero
    diagonal blocks (which need the row exchanges)."""
    rng = np.random.default_rng(3)
    mats = []
    for n in (1, 2, 5, 12):
        for _ in range(6):
            mats.append((n, rng.normal(size=(n, n))))
            U, V = rng.normal(size=(2, n, n))
            s = 10.0 ** rng.uniform(-6, 6)
            mats.append((n, np.eye(n) + s * (U @ U.T) @ (V @ V.T)))
        if n > 1:
            H, G = rng.normal(size=(n, n)), rng.normal(size=(1, n))
            mats.append((n + 1, np.block([[H @ H.T + np.eye(n), G.T], [G, np.zeros((1, 1))]])))
            mats.append((n, np.roll(np.eye(n), 1, axis=0)))  # a permutation: every pivot starts at 0
    tol = 1e-12 if dtype == "float64" else 1e-5
    for n, M in mats:
        B = rng.normal(size=(n, 3))
        X = np.asarray(jax.jit(small.solve)(jnp.asarray(M, dtype), jnp.asarray(B, dtype)), np.float64)
        # backward error, normwise: |M X - B| <= tol (|M| |X| + |B|)
        res = np.max(np.abs(M @ X - B))
        assert res <= tol * (np.max(np.abs(M)) * np.max(np.abs(X)) + np.max(np.abs(B))) * n, (n, res)
        ref = np.linalg.solve(M, B)
        assert np.max(np.abs(X - ref)) <= 10 * tol * np.linalg.cond(M) * np.max(np.abs(ref)), n


def test_lower_solve_single_and_batched_match_numpy():
    """`lower_solve` for one instance (on the CPU one LAPACK triangular solve) and under vmap (the
    unrolled `lower_substitution`, bit for bit) against numpy's solve, on lower factors of SPD matrices
    from well to badly conditioned (n = 20: a paper-size block of 10 stages), several right-hand sides;
    also with L shared by the batch."""
    rng = np.random.default_rng(7)
    Ls, Bs = [], []
    for scale in (1e-4, 1.0, 1e6):
        for _ in range(6):
            D = rng.normal(size=(24, 20)) * rng.uniform(0.1, 10.0, size=20)
            Ls.append(np.linalg.cholesky(scale * (D.T @ D) + 1e-3 * np.eye(20)))
            Bs.append(rng.normal(size=(20, 7)))
    L, B = jnp.asarray(np.stack(Ls)), jnp.asarray(np.stack(Bs))
    batched = np.asarray(jax.jit(jax.vmap(small.lower_solve))(L, B))
    np.testing.assert_array_equal(batched, np.asarray(jax.jit(jax.vmap(small.lower_substitution))(L, B)))
    single = jax.jit(small.lower_solve)
    shared = np.asarray(jax.jit(jax.vmap(small.lower_solve, in_axes=(None, 0)))(L[0], B))
    for i, (Li, Bi) in enumerate(zip(Ls, Bs)):
        ref = np.linalg.solve(Li, Bi)
        tol = 1e-13 * np.linalg.cond(Li) * np.max(np.abs(ref))
        for x in (batched[i], np.asarray(single(L[i], B[i]))):
            assert np.max(np.abs(x - ref)) <= tol, np.max(np.abs(x - ref))
        ref0 = np.linalg.solve(Ls[0], Bi)
        assert np.max(np.abs(shared[i] - ref0)) <= 1e-13 * np.linalg.cond(Ls[0]) * np.max(np.abs(ref0))
