"""`solve_stage_qp`: the Riccati solve of a `StageQP` with implicit gradients.

`jax.custom_vjp` by the implicit function theorem on the solution's active set, stage-wise
(`_solve_bwd`): the adjoint system is itself an equality-constrained QP on that set, solved by the
polish's exact O(N) EQP (`flexjax.qp.stage_eqp`), and its solution is pulled back to the stage data
through one `jax.vjp` of the stage-wise KKT residual, except for x0, whose cotangent is the adjoint
EQP's costate at stage 0 from its Riccati recursion (the vjp's open-loop sum amplifies float32
rounding as e^{omega t}). No condensed matrix is formed. Against a backward pass on the condensed QP (an
LU of its linearised KKT system): the same float64 gradients to 3e-11 (relative), 4.8x faster at
the paper size (value and gradient of a batch of 4 plans, 2-core CPU: 0.085 against 0.407 s), and
float32 gradients in the weights, step limits and CoP margins within 1.1e-4 of float64 where the
dense pass's are up to 8.7e-2 off, and in the initial CoM state within 7.9e-4 of the group's size
(up to 4.6e-2 with the vjp's sum).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from flexjax.qp.riccati import solve
from flexjax.qp import implicit
from flexjax.qp.rows import Layout
from flexjax.qp.solve import kkt_cotangents
from flexjax.qp.stage_eqp import refined_eqp
from flexjax.qp.stage_qp import (SEQUENTIAL, Recursion, StageQP, blocked, condense, lagrangian_gradient, rollout,
                                 row_bounds, row_values, split_rows, split_z)
from flexjax.qp.status import Status


@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3, 4))
def _solve(qp, init, iterations, tol, rec):
    return solve(qp, iterations=iterations, tol=tol, init=init, rec=rec)


def _solve_fwd(qp, init, iterations, tol, rec):
    out = solve(qp, iterations=iterations, tol=tol, init=init, rec=rec)
    return out, (qp, out, init)


def _active_sides(qp: StageQP, lam, s):
    """(up, low) (r,) bool: the rows active on their upper / lower side at (lam, s), the sides whose
    net multiplier exceeds its slack (as `polish` starts from)."""
    r = qp.n_rows
    net = lam[:r] - lam[r:]
    return net > s[:r], -net > s[r:]


def _kkt_residual(qp: StageQP, z, y, up, low, rec: Recursion = SEQUENTIAL):
    """F(z, y; qp) of the equality-constrained QP on the active set (up, low): the condensed
    stationarity H z + g + G_A^T y (n,) and the active rows' residual G_A z - b_A (r,) (zero on
    inactive rows), computed stage-wise (no condensed matrix). y (r,): net multipliers."""
    act = up | low
    u, f = split_z(qp, z)
    x = rollout(qp, u, f, rec)
    rd = lagrangian_gradient(qp, x, u, f, jnp.where(act, y, 0.0), rec=rec)
    hi, lo = row_bounds(qp)
    return rd, jnp.where(act, row_values(qp, x, u, f) - jnp.where(up, hi, lo), 0.0)


def _solution_outputs(qp: StageQP, z, y, up, low, rec: Recursion = SEQUENTIAL):
    """(z, lam (2 r,), s (2 r,)) in `solve`'s layout from z and the net multipliers y on (up, low),
    s = h - G z of the condensed rows."""
    u, f = split_z(qp, z)
    a = row_values(qp, rollout(qp, u, f, rec), u, f)
    hi, lo = row_bounds(qp)
    lam = jnp.concatenate([jnp.where(up, y, 0.0), jnp.where(low, -y, 0.0)])
    return z, lam, jnp.concatenate([hi - a, a - lo])


def _solve_bwd(iterations, tol, rec, res, cts):
    """Implicit-function-theorem VJP on the solution's active set (`flexjax.qp.implicit`), stage-wise
    in O(N): the outputs are `_solution_outputs`, the residual F is `_kkt_residual`, and the
    adjoint K w = (v_z, v_y) is an EQP on A (the same Q, S, R, Hf; linear terms -v_z, zero initial
    state, active bounds v_y), solved by the same exact Riccati EQP as the polish (`refined_eqp`,
    with its float32 refinement round). (dF/dqp)^T w is one `jax.vjp` of the stage-wise residual,
    except in x0, where it is the adjoint EQP's Riccati costate at stage 0 (the same number, through
    the closed loop): no condensed matrix is formed, and float32 keeps the stage data's conditioning
    (see the module docstring for what was measured). x0's direct part (through s) is the vjp's
    open-loop sum. An instance whose adjoint the stage-wise EQP cannot solve exactly takes the
    dense cotangents (`_dense_cotangents`)."""
    qp, (z, lam, s, status), init = res
    v_z, v_lam, v_s, _ = cts
    dtype = qp.Q.dtype
    rec = dataclasses.replace(rec, block=1)  # the stage QP's adjoint (`solve_stage_qp`: float32 blocks only in the forward)
    up, low = _active_sides(qp, lam, s)
    act = up | low
    y = jnp.where(act, lam[:qp.n_rows] - lam[qp.n_rows:], 0.0)
    solved = status == Status.SOLVED

    def adjoint(vz, vy):
        vu, vf = split_z(qp, vz)
        vy_s, vy_f = split_rows(qp, vy)
        adj = dataclasses.replace(qp, x0=jnp.zeros_like(qp.x0), q=jnp.zeros_like(qp.q), r=-vu, gf=-vf,
                                  hi=vy_s, lo=vy_s, hif=vy_f, lof=vy_f)
        wz, wy, _, wpsi0 = refined_eqp(adj, up, low, 1 if dtype != jnp.float64 else 0, rec)
        wy = jnp.where(act, wy, 0.0)
        # The EQP meets each active row through its own stage's input; a row it cannot meet so (no
        # input coefficient, or more active rows than inputs at a stage: not in flexjax's MPC QPs) is
        # met in the least-squares sense only, and w would be wrong: such an instance (adjoint
        # residual above ADJOINT_TOL of the right-hand side) is not exact.
        rd_w, rp_w = _kkt_residual(adj, wz, wy, up, low, rec)
        rhs = jnp.maximum(jnp.maximum(jnp.max(jnp.abs(vz)), jnp.max(jnp.abs(vy))), jnp.finfo(dtype).tiny)
        exact = jnp.maximum(jnp.max(jnp.abs(rd_w)), jnp.max(jnp.abs(rp_w))) <= ADJOINT_TOL[dtype == jnp.float64] * rhs
        # x0 enters F only through the rollout, so its part is the adjoint's costate at stage 0: the
        # vjp sums it through the open-loop LIP (sum_j (A^T)^j g_j, float32 rounding amplified as
        # e^{omega t}); the adjoint EQP's Riccati value gradient is the same number through the closed
        # loop (float64: equal to 6.6e-13; float32 gradients in the initial CoM state 5.1e-4 off, against
        # 4.6e-2 through the vjp's sum)
        return wz, wy, exact, lambda ct: dataclasses.replace(ct, x0=wpsi0)

    ct, ok = implicit.cotangents(qp, z, y, act, solved, (v_z, v_lam, v_s),
                                 outputs=lambda q_, z_, y_: _solution_outputs(q_, z_, y_, up, low, rec),
                                 residual=lambda q_, z_, y_: _kkt_residual(q_, z_, y_, up, low, rec),
                                 adjoint=adjoint)

    # A while_loop of at most one pass, so that the dense cotangents are computed only when some
    # instance needs them (under vmap: when any instance of the batch does), not at every call. The
    # optimization barrier ties the body's inputs to the loop's flag: without it XLA hoists the
    # loop-invariant dense computation out of the loop (measured: value and gradient of 4
    # paper-size plans 0.49 s instead of 0.07 s, the fallback never taken).
    def fallback(carry):
        need, ct_ = carry
        need, args = jax.lax.optimization_barrier((need, (qp, z, lam, s, status, v_z, v_lam, v_s)))
        return jnp.zeros_like(need), jax.tree_util.tree_map(lambda a, b: jnp.where(need, b, a), ct_,
                                                            _dense_cotangents(*args))

    ct = jax.lax.while_loop(lambda carry: carry[0], fallback, (solved & ~ok, ct))[1]
    return ct, jnp.zeros_like(init)


#: Relative residual of the adjoint EQP (to its right-hand side) above which `_solve_bwd` takes the
#: dense cotangents, indexed by dtype == float64: (float32, float64). Measured on 63
#: solved MPC stage QPs (every test config, the hull form, the paper size): float64 at most 3.3e-10,
#: float32 at most 1.9e-2; with an active pure-state row (D_j = 0; 4 Herdt-size QPs) 2.1e-4 to 2.3e-3
#: in float64 and 2e-5 to 3e-4 in float32. So float64 detects such rows; float32 cannot tell them
#: from its rounding, and only gross failures reach its bound.
ADJOINT_TOL = (1e-1, 1e-6)


def _dense_cotangents(qp: StageQP, z, lam, s, status, v_z, v_lam, v_s):
    """The cotangents of qp by the dense backward pass on the condensed QP (`condense`, then
    `flexjax.qp.solve.kkt_cotangents`, pulled back through `condense`): its EQP meets any set of
    independent active rows, at the dense cost. `_solve_bwd`'s fallback."""
    dense, pullback = jax.vjp(condense, qp)
    (ct,) = pullback(kkt_cotangents(*dense, z, lam, s, status, v_z, v_lam, v_s, layout=Layout(mirrored=True)))
    return ct


_solve.defvjp(_solve_fwd, _solve_bwd)


def solve_stage_qp(qp: StageQP, *, iterations: int = 40, tol: float = 1e-9, init=None, rec: Recursion = SEQUENTIAL):
    """`solve` with implicit gradients: reverse-mode differentiable in every leaf of `qp` (through
    z, lam and s), zero gradients for unsolved instances; `init` gets none. Returns
    (z, lam, s, status) as `solve`."""
    init = jnp.full((qp.n_var,), jnp.nan, qp.Q.dtype) if init is None else jax.lax.stop_gradient(
        jnp.asarray(init, qp.Q.dtype))
    if qp.Q.dtype == jnp.float64:
        # blocked before the custom VJP: the implicit gradients are the blocked QP's (1 / block the
        # sequential depth), pulled back through `blocked` by autodiff; equal to the stage QP's to
        # 1.7e-8 at blocks of 4 and 8 (Herdt size)
        qp, rec = blocked(qp, rec.block), dataclasses.replace(rec, block=1)
    # float32: `solve` blocks inside the forward pass, and the adjoint runs on the stage QP
    # (`_solve_bwd`): on the blocked QP it is off in float32 (measured, 24 Herdt-size states, blocks
    # of 4: com 1.1e-1 and cop_margins 2.7e-2 against float64, where the stage QP's gives 5.1e-4 and
    # 4.5e-6)
    z, lam, s, status = _solve(qp, init, iterations, tol, rec)
    return z, lam, s, jax.lax.stop_gradient(status)
