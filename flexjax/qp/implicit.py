"""The implicit VJP of every flexjax QP solve, over a pluggable adjoint solve.

At a solution with strict complementarity, the solution z and the multipliers y of its active rows A
solve the equality-constrained QP on A: F(z, y; data) = 0 with

    F = (H z + g + G_A^T y,  G_A z - h_A),

whose Jacobian in (z, y) is the symmetric K = [[H, G_A^T], [G_A, 0]]. The cotangents (v_z, v_y) of
(z, y) (those of the solve's outputs pulled back through `outputs`, which also gives the outputs'
direct dependence on the data, e.g. of the slacks s = h - G z) then give the data's as

    direct - (dF/d data)^T w,   K w = (v_z, v_y),

and K w = (v_z, v_y) is itself an EQP on A (linear term -v_z, active bounds v_y), which each backend
solves with the EQP of its own polish (`flexjax.qp.ipm.equality_qp` on the condensed problem,
`flexjax.qp.stage_eqp.refined_eqp` stage-wise in O(N)). `cotangents` owns the rest, once: the
pull-back through the outputs, the vjp of the residual, and what an unsolved instance or a
non-finite cotangent gets. Where complementarity is not strict (a row active with a zero
multiplier) the derivative is that of the active set, one of the one-sided derivatives.
"""

from __future__ import annotations

import functools
from typing import Callable

import jax
import jax.numpy as jnp


def downstream_nan(*cotangents):
    """() bool: some cotangent of a solution is not finite. The implicit VJPs zero the gradients of a
    solve that failed, but a NaN arriving from the caller's side is the caller's (e.g. the gradient of
    a norm at zero): they pass it on as NaN instead, so that zeroing cannot hide it."""
    return ~functools.reduce(jnp.logical_and, [jnp.all(jnp.isfinite(c)) for c in cotangents])


def cotangents(data, z, y, active, solved, cts, *, outputs: Callable, residual: Callable, adjoint: Callable):
    """The cotangent of a QP's data from those of its solve's outputs.

    Args:
        data: the QP's data, a pytree (the dense (H, g, G, h), or a `StageQP`).
        z: (n,) the solution; y: (rows,) the multipliers of the active rows (zero elsewhere);
            active: (rows,) bool, the active set A; solved: () bool, the solve succeeded.
        cts: the cotangents of `outputs(data, z, y)`.
        outputs: (data, z, y) -> the solve's outputs as the caller differentiates them.
        residual: (data, z, y) -> F = (rd (n,), rp (rows,)) of the module docstring (rp zero off A).
        adjoint: (v_z (n,), v_y (rows,)) -> (w_z, w_y, exact, amend): the solution of K w = (v_z, v_y)
            on A, whether it is exact (else the instance gets zeros), and `amend`, a function of
            the implicit part (dF/d data)^T w returning it as the backend computes it better (or None).

    Returns:
        (cotangent of data (the pytree of `data`), ok () bool). Zero where not `solved` or the
        adjoint is not exact and finite (ok False); NaN where a cotangent in `cts` is not finite
        (`downstream_nan`).
    """
    _, out_vjp = jax.vjp(outputs, data, z, y)
    ct_direct, vz, vy = out_vjp(cts)
    vy = jnp.where(active, vy, 0.0)  # only the active rows' multipliers vary
    wz, wy, exact, amend = adjoint(vz, vy)
    ok = solved & exact & jnp.all(jnp.isfinite(wz)) & jnp.all(jnp.isfinite(wy))
    wz, wy = jnp.where(ok, wz, 0.0), jnp.where(ok & active, wy, 0.0)
    _, res_vjp = jax.vjp(lambda d: residual(d, z, y), data)
    (ct_implicit,) = res_vjp((wz, wy))
    if amend is not None:
        ct_implicit = amend(ct_implicit)
    ct = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a - b, 0.0), ct_direct, ct_implicit)
    bad = downstream_nan(*jax.tree_util.tree_leaves(cts))
    return jax.tree_util.tree_map(lambda c: jnp.where(bad, jnp.nan, c), ct), ok
