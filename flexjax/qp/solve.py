"""Backend dispatch and implicit differentiation of the dense QP solve.

Gradients: the implicit function theorem on the solution's active set (`flexjax.qp.implicit`), whose
adjoint system is solved by the polish's equality-constrained solve (`flexjax.qp.ipm.equality_qp`,
in the polish's equilibrated space).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp

from flexjax.qp import implicit, ipm
from flexjax.qp.rows import Layout, Rows
from flexjax.qp.status import Status


#: KKT residual, relative to 1 + the data's largest entry, at which a float64 adjoint solve of the backward
#: pass counts as exact (float32's LU keeps its own test)
_ADJOINT_TOL64 = 1e-10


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
    return (z, lam, s, status), (H, g, G, h, z, lam, s, status, init)


def kkt_cotangents(H, g, G, h, z, lam, s, status, v_z, v_lam, v_s, *, layout: Layout = Layout()):
    """Cotangents (dH, dg, dG, dh) of the QP data from those of the solution (v_z (n,), v_lam (m,),
    v_s (m,)) at (z, lam, s) (s = h - G z), by `flexjax.qp.implicit.cotangents` on the active set
    {lam > s}. Zero where the solve did not succeed (status not SOLVED) or the adjoint system
    could not be solved; NaN where a cotangent of the solution is not finite."""
    active = lam > s
    y = jnp.where(active, lam, 0.0)
    mv = lambda A, x: jnp.matmul(A, x, precision=jax.lax.Precision.HIGHEST)

    def outputs(data, z_, y_):
        _, _, G_, h_ = data
        return z_, jnp.where(active, y_, 0.0), h_ - mv(G_, z_)

    def residual(data, z_, y_):  # dense products: every entry of G gets its cotangent; H's is symmetric
        H_, g_, G_, h_ = data
        return (mv(0.5 * (H_ + H_.T), z_) + g_ + mv(G_.T, jnp.where(active, y_, 0.0)),
                jnp.where(active, mv(G_, z_) - h_, 0.0))

    def adjoint(vz, vy):
        # K w = (vz, vy) is the EQP with linear term -vz and active bounds vy, solved in the polish's
        # scaled space (`ipm.equilibrated`: w_z = d x, w_y = e y_s)
        (Hs, gs, Gs, hs), (d, e) = ipm.equilibrated(H, -vz, G, vy)
        tries = 1 + round(math.log10(ipm.EQP_DELTA_MAX / ipm.EQP_DELTA))
        rows, a = Rows(Gs, layout), active.astype(H.dtype)
        scale = 1.0 + jnp.maximum(jnp.max(jnp.abs(gs)), jnp.max(jnp.abs(hs)))

        def attempt(carry):  # delta ten times larger while the solution is not accurate
            i, _, _, _ = carry
            x, ys, conv = ipm.equality_qp(Hs, gs, Gs, hs, active, ipm.EQP_DELTA * 10.0 ** i.astype(H.dtype),
                                          layout=layout)
            # accurate also where the refinement's own stop test (a correction at rounding level, or
            # stalled) did not fire: its KKT residual within _ADJOINT_TOL64 of the data (a well-conditioned
            # adjoint can reach 1e-13 and still run into the refinement's cap at every delta)
            r = jnp.maximum(jnp.max(jnp.abs(gs + mv(Hs, x) + rows.rmv(a * ys))), jnp.max(jnp.abs(a * (rows.mv(x) - hs))))
            accurate = (r <= _ADJOINT_TOL64 * scale) if H.dtype == jnp.float64 else False
            return i + 1, x, ys, conv | accurate

        zero = jnp.zeros((), jnp.int32)
        init = (zero, jnp.zeros_like(vz), jnp.zeros_like(vy), jnp.array(False))
        _, x, ys, conv = jax.lax.while_loop(lambda c: (c[0] < tries) & ~c[3], attempt, init)
        return d * x, e * ys, conv, None

    return implicit.cotangents((H, g, G, h), z, y, active, status == Status.SOLVED, (v_z, v_lam, v_s),
                               outputs=outputs, residual=residual, adjoint=adjoint)[0]


def _solve_bwd(cfg, layout, res, cts):
    H, g, G, h, z, lam, s, status, init = res
    v_z, v_lam, v_s, _ = cts
    dH, dg, dG, dh = kkt_cotangents(H, g, G, h, z, lam, s, status, v_z, v_lam, v_s, layout=layout)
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
