"""Backend dispatch and implicit differentiation of the QP solve.

Gradients: at the solution (z, lam, s) the KKT conditions
    H z + g + G^T lam = 0,   lam_i s_i = 0 (relaxed: = mu),   s = h - G z
are differentiated (implicit function theorem). The linearised system
    [[H, G^T], [-diag(lam) G, diag(s)]] [dz; dlam] = [-(dH z + dg + dG^T lam); -diag(lam)(dh - dG z)]
is solved (transposed) in the backward pass with an LU factorisation of the (n + m) system, which
stays well conditioned when complementarity is nearly exact (no 1/s blow-up).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from flexjax.qp import ipm
from flexjax.qp.rows import Layout
from flexjax.qp.status import Status


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class QPSolution:
    """Solution of one QP. z: (n,), lam: (m,) multipliers of G z <= h, s: (m,) slacks,
    status: () int32 `Status` code."""

    z: jax.Array
    lam: jax.Array
    s: jax.Array
    status: jax.Array


def _backend_solve(H, g, G, h, cfg, layout: Layout, init=None):
    if cfg.backend in ("ipm", "auto"):  # "auto" (`flexjax.SolverConfig`'s default): the dense QP's interior point
        return ipm.solve(H, g, G, h, iterations=cfg.iterations, tol=cfg.tol, init=init, layout=layout)
    if cfg.backend == "osqp":
        from flexjax.qp import osqp

        return osqp.solve(H, g, G, h, iterations=cfg.iterations, tol=cfg.tol, init=init, layout=layout)
    if cfg.backend == "riccati":
        raise ValueError("the riccati backend solves stage-wise QPs (flexjax.qp.stage_solve.solve_stage_qp, used by "
                         "flexjax.plan); solve_qp takes a dense QP: use backend 'ipm' or 'osqp'")
    raise ValueError(f"unknown backend {cfg.backend!r}")


@functools.partial(jax.custom_vjp, nondiff_argnums=(5, 6))
def _solve(H, g, G, h, init, cfg, layout):
    z, lam, s, status = _backend_solve(H, g, G, h, cfg, layout, init)
    return z, lam, s, status


def _solve_fwd(H, g, G, h, init, cfg, layout):
    z, lam, s, status = _backend_solve(H, g, G, h, cfg, layout, init)
    return (z, lam, s, status), (H, G, z, lam, s, status, init)


def kkt_cotangents(H, G, z, lam, s, status, v_z, v_lam, v_s):
    """Cotangents (dH, dg, dG, dh) of the QP data from those of the solution (v_z (n,), v_lam (m,),
    v_s (m,)) at (z, lam, s): the transposed linearised KKT system of the module docstring, by LU.
    Zero where the solve did not succeed (status not SOLVED) or the system is singular; NaN where a
    cotangent of the solution is not finite (`downstream_nan`)."""
    n = z.shape[0]
    bad = downstream_nan(v_z, v_lam, v_s)
    # The slack is s = h - G z at the solution: its cotangent enters through z and directly.
    v_z = v_z - jnp.matmul(G.T, v_s, precision=jax.lax.Precision.HIGHEST)
    K = jnp.block([[H, G.T], [-lam[:, None] * G, jnp.diag(s)]])
    rhs = jnp.concatenate([v_z, v_lam])
    w = jnp.linalg.solve(K.T, rhs)
    ok = (status == Status.SOLVED) & jnp.all(jnp.isfinite(w))
    w = jnp.where(ok, w, 0.0)
    v_s = jnp.where(ok, v_s, 0.0)
    wz, wl = w[:n], w[n:]
    lw = lam * wl
    dg = -wz
    dH = -0.5 * (jnp.outer(wz, z) + jnp.outer(z, wz))
    dh = -lw + v_s
    dG = -jnp.outer(lam, wz) + jnp.outer(lw, z) - jnp.outer(v_s, z)
    return tuple(jnp.where(bad, jnp.nan, c) for c in (dH, dg, dG, dh))


def downstream_nan(*cotangents):
    """() bool: some cotangent of a solution is not finite. The implicit VJPs zero the gradients of a
    solve that failed, but a NaN arriving from the caller's side is the caller's (e.g. the gradient of
    a norm at zero): they pass it on as NaN instead, so that zeroing cannot hide it."""
    return ~functools.reduce(jnp.logical_and, [jnp.all(jnp.isfinite(c)) for c in cotangents])


def _solve_bwd(cfg, layout, res, cts):
    H, G, z, lam, s, status, init = res
    v_z, v_lam, v_s, _ = cts
    dH, dg, dG, dh = kkt_cotangents(H, G, z, lam, s, status, v_z, v_lam, v_s)
    return dH, dg, dG, dh, jnp.zeros_like(init)  # the solution does not depend on the start


_solve.defvjp(_solve_fwd, _solve_bwd)


@dataclasses.dataclass(frozen=True)
class Settings:
    """Static solver settings of `solve_qp`: backend "ipm" (interior point, `flexjax.qp.ipm`) or
    "osqp" (jaxopt's OSQP, an optional reference), the iteration cap and the tolerance.
    `flexjax.SolverConfig` has the same fields and can be passed instead."""

    backend: str = "ipm"
    iterations: int = 40
    tol: float = 1e-9


def solve_qp(H, g, G, h, cfg=Settings(), *, layout: Layout = Layout(), init=None) -> QPSolution:
    """Solve  min 1/2 z^T H z + g^T z  s.t.  G z <= h  for one instance (vmap for batches).

    Args:
        H: (n, n) symmetric positive definite; g: (n,); G: (m, n); h: (m,).
        cfg: static, hashable settings with `backend`, `iterations` and `tol` (`Settings`, or a
            `flexjax.SolverConfig`).
        layout: static `flexjax.qp.rows.Layout` of G (two-sided rows [A; -A], column blocks), as
            `flexjax.mpc.qp_layout(config)` describes build_qp's G: the solver's products with G
            then cost a fraction of the dense ones. A G without that layout makes the instance
            BAD_INPUT.
        init: optional (n,) starting guess of z (e.g. the previous solution); ignored where not
            finite. It changes where the solver starts, not the solution, and gets no gradient.

    Returns:
        `QPSolution`; outputs are finite even for infeasible or non-finite input (see `status`).
        Differentiable (reverse mode) in H, g, G, h through z, lam and s (= h - G z) by the
        implicit function theorem; gradients of unsolved instances are zero.
    """
    init = jnp.full_like(g, jnp.nan) if init is None else jax.lax.stop_gradient(jnp.asarray(init, g.dtype))
    z, lam, s, status = _solve(H, g, G, h, init, cfg, layout)
    return QPSolution(z=z, lam=lam, s=s, status=jax.lax.stop_gradient(status))
