"""Closed-form linear algebra of the per-stage input blocks of the stage-wise solver.

Every stage of the Riccati recursions in `flexjax.qp.riccati` inverts or eigen-decomposes one
nu x nu block (nu = 2 for the LIP MPC: one input per axis). Under `vmap` inside a `lax.scan`, a
LAPACK or cuSOLVER call per stage is a separate library call (on a GPU a separate kernel and,
for `eigh`, a batched iterative Jacobi solver with its own tolerance). For nu <= 2 the closed
forms below are a few elementwise operations that XLA fuses with the rest of the stage; larger
blocks (nu = 2 b with the stages merged in blocks of b, `stage_qp.blocked`) fall back to the library
routines. All functions take a single (n, n) matrix (vmap for
batches). They are not meant to be differentiated (the pseudo-inverse's square root has no
derivative at repeated eigenvalues, e.g. M = 0 or M = I): the solver differentiates its solutions
by the implicit function theorem instead (`stage_solve.solve_stage_qp`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import custom_batching


def _sym(M):
    return 0.5 * (M + M.T)


def _det2(M):
    return M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]


def _adj2(M):
    """Adjugate of a 2 x 2 matrix: trace(M) I - M (Cayley-Hamilton)."""
    return jnp.trace(M) * jnp.eye(2, dtype=M.dtype) - M


def spd_inverse(M):
    """Inverse of a symmetric positive definite matrix M (n, n) (its symmetric part is used).

    n <= 2: the adjugate over the determinant (for 2 x 2 the determinant a c - b^2 = a (c - b^2 / a)
    has the cancellation of the Cholesky factor's second pivot, no more); otherwise Cholesky and
    two triangular solves."""
    n = M.shape[-1]
    M = _sym(M)
    if n == 1:
        return 1.0 / M
    if n == 2:
        return _adj2(M) / _det2(M)
    L = jnp.linalg.cholesky(M)
    return jax.scipy.linalg.cho_solve((L, True), jnp.eye(n, dtype=M.dtype))


def pinv_and_null_projector(M, cut):
    """(Mp, Pn) for a symmetric positive semi-definite M (n, n): Mp its pseudo-inverse and Pn the
    orthogonal projector onto its numerical null space, with eigenvalues at or below
    cut * (1 + the largest |eigenvalue|) counted as zero (`cut` a static float).

    n = 2, eigenvalues l1 >= l2 with half-gap s = sqrt(((a - c) / 2)^2 + b^2): l1 = tr / 2 + s and,
    for the rank test, l2 = det / l1 (no cancellation beyond det's own). With only l1 kept, the
    projector onto its eigenvector is (M - l2 I) / (l1 - l2) = (I + (M - tr / 2 I) / s) / 2 (the
    second form exact to rounding even when the eigenvalues nearly coincide), Mp = that / l1 and
    Pn = I minus it; with both kept, Mp = M^-1 and Pn = 0; with neither, 0 and I. n = 1 likewise;
    otherwise `jnp.linalg.eigh`.
    """
    n = M.shape[-1]
    M = _sym(M)
    eye = jnp.eye(n, dtype=M.dtype)
    if n == 1:
        keep = M[0, 0] > cut * (1.0 + jnp.abs(M[0, 0]))
        return jnp.where(keep, 1.0 / jnp.where(keep, M, 1.0), 0.0), jnp.where(keep, 0.0, eye)
    if n == 2:
        det = _det2(M)
        half = 0.5 * jnp.trace(M)
        s = jnp.sqrt((0.5 * (M[0, 0] - M[1, 1])) ** 2 + M[0, 1] ** 2)
        l1 = half + s
        l2 = det / jnp.where(l1 > 0, l1, 1.0)
        thr = cut * (1.0 + jnp.maximum(jnp.abs(l1), jnp.abs(l2)))
        k1, k2 = l1 > thr, l2 > thr  # k2 takes precedence below (k2 without k1 only by rounding)
        one = k1 & ~k2
        P1 = 0.5 * (eye + (M - half * eye) / jnp.where(one & (s > 0), s, 1.0))
        Mp = jnp.where(k2, _adj2(M) / jnp.where(k2, det, 1.0), jnp.where(k1, P1 / jnp.where(k1, l1, 1.0), 0.0))
        Pn = jnp.where(k2, 0.0, jnp.where(k1, eye - P1, eye))
        return Mp, Pn
    w, V = jnp.linalg.eigh(M)
    keep = w > cut * (1.0 + jnp.max(jnp.abs(w)))
    inv = jnp.where(keep, 1.0 / jnp.where(keep, w, 1.0), 0.0)
    hp = jax.lax.Precision.HIGHEST
    return (jnp.matmul(V * inv[None, :], V.T, precision=hp),
            jnp.matmul(V * (~keep).astype(M.dtype)[None, :], V.T, precision=hp))


def solve(M, B):
    """M^-1 B for a nonsingular M (n, n) and B (n, m), by Gauss-Jordan elimination with partial
    pivoting in n unrolled steps of elementwise operations (no LAPACK / cuSOLVER call).

    For the EQP's parameter KKT system (`flexjax.qp.stage_eqp`) and other small batched systems: on the CPU,
    jaxlib's batched LU custom call splits its batch over the same thread pool that runs the
    program's independent operations concurrently, and two such calls at once can deadlock it
    (measured on a 2-core machine: batches of 64 and 256 float32 Herdt-size stage-wise solves
    hung at 0 % CPU, every pool thread waiting inside `LuDecomposition::Kernel`); on a
    GPU the elimination fuses with the surrounding stage arithmetic instead of being a library
    call. Meant for small n: the cost is n^2 (n + m) per matrix, as LU's, in n sequential steps."""
    n = M.shape[-1]
    rows = jnp.arange(n)
    W = jnp.concatenate([M, B], axis=-1)
    for k in range(n):
        p = k + jnp.argmax(jnp.abs(W[k:, k]))
        swap = jnp.where(rows == k, p, jnp.where(rows == p, k, rows))
        W = W[swap]
        pivot_row = W[k] / W[k, k]
        W = W - W[:, k:k + 1] * pivot_row[None, :]
        W = W.at[k].set(pivot_row)
    return W[:, n:]


def lower_substitution(L, B):
    """L^-1 B for a lower-triangular L (n, n) with a nonzero diagonal and B (n, m), by forward
    substitution in n unrolled steps of elementwise operations (no LAPACK / cuSOLVER call); the cost
    is n^2 m / 2 per matrix, as trsm's, in n sequential steps."""
    X = B
    for k in range(L.shape[-1]):  # rows k..n-1 of X still hold B's
        X = X.at[k].set((X[k] - jnp.matmul(L[k, :k], X[:k], precision=jax.lax.Precision.HIGHEST)) / L[k, k])
    return X


def _trsm(L, B):
    return jax.lax.linalg.triangular_solve(L, B, left_side=True, lower=True)


@custom_batching.custom_vmap
def lower_solve(L, B):
    """L^-1 B for a lower-triangular L (n, n) with a nonzero diagonal and B (n, m): one LAPACK triangular
    solve for a single instance on the CPU, `lower_substitution` under `vmap` and on other platforms.

    For the sequential Riccati factorisation's square-root form (`riccati._factor`), which needs
    L^-1 of two right-hand sides per stage. Batched, two `trsm` custom calls that do not depend on each
    other run concurrently on the CPU and, like the batched LU of `solve`, can deadlock the thread pool
    (measured on a 2-core machine: every thread waiting, two of them inside `lapack_dtrsm_ffi`'s
    `ParallelBatchMap`), so batches substitute in unrolled steps. A single instance (a real-time
    controller's one plan per sample) has no batch to split, and there the call is faster than the
    unrolled steps (one paper-size solve, blocks of 10, 2-core CPU, 9 interleaved runs of 40 solves:
    median 7.8 ms against 10.5 ms, fastest 4.8 against 6.4 ms). On a GPU the unrolled steps stay (one
    `trsm` per stage measured slower on an H100)."""
    return jax.lax.platform_dependent(L, B, cpu=_trsm, default=lower_substitution)


@lower_solve.def_vmap
def _lower_solve_batched(axis_size, in_batched, L, B):
    L, B = (x if batched else jnp.broadcast_to(x, (axis_size,) + x.shape) for x, batched in zip((L, B), in_batched))
    return jax.vmap(lower_substitution)(L, B), True
