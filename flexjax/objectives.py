"""Quadratic costs of one axis: walking (eq. 12) and push recovery (eq. 26, Fig. 7).

Each cost is a weighted sum of squared affine residuals r = R @ z_a - t, so that
H_a = R^T diag(w) R and g_a = -R^T diag(w) t (eqs. 5-7 in the decision vector of eq. 13).

Weights keep the meaning of eq. (12) in every mode: a1 CoM position, a2 CoM velocity,
a3 CoM acceleration, a4 CoP change, a5 footholds, a6 step duration. (Eq. 26 renumbers them; it has
no acceleration term, so a3 is unused there, and we keep the a6 step-duration term so that T_step
stays well defined.)

Normalisation (`cost_scaling`): "sample" sums the N-sample terms literally, as the paper writes
them; "time" multiplies the state terms by T / 0.01 s and the CoP-change term by 0.01 s / T, so the
weights of Table 2 weigh the same physical trajectory equally at any sample period (the two agree
at the paper's T = 0.01 s).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from flexjax.condensed import AxisMaps, step_time_row
from flexjax.config import PAPER_SAMPLE_PERIOD


def sample_scales(T: float, cost_scaling: str):
    """(state_scale, cop_change_scale) multiplying the N-sample terms."""
    if cost_scaling == "time":
        return T / PAPER_SAMPLE_PERIOD, PAPER_SAMPLE_PERIOD / T
    return 1.0, 1.0


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class AxisTerms:
    """The residuals of one axis's cost, independent of how the trajectory is parametrised (the
    condensed `axis_cost` and the stage-wise `flexjax.stagewise` both assemble from them).

    With F = [f_{-1}, f_0, f_1..f_M] (M + 2,) the extended footholds and, at the N samples j:
      position  w_pos (c_{j+1} - pos_feet . F - pos_target_j)^2
      velocity  w_vel (c_dot_{j+1} - vel_target_j)^2
      accel.    w_acc (acc_j)^2     (omega^2 (c_{j+1} - p_j), the left limit at t_{j+1})
      CoP chg.  w_du  (u_j)^2
    and once: footholds w_feet |feet_rows @ F - feet_target|^2 (M rows), step duration
    w_T (T_step - t_target)^2. Each weighted term is w r^2 with the 1/2 of the QP's 1/2 z^T H z.
    """

    pos_feet: jax.Array
    pos_target: jax.Array
    vel_target: jax.Array
    feet_rows: jax.Array
    feet_target: jax.Array
    t_target: jax.Array
    w_pos: jax.Array
    w_vel: jax.Array
    w_acc: jax.Array
    w_du: jax.Array
    w_feet: jax.Array
    w_T: jax.Array


def axis_terms(*, weights, v_ref, foot_offsets, recovery_offset, t_step, T: float, N: int, M: int,
               objective: str, cost_scaling: str, dtype) -> AxisTerms:
    """`AxisTerms` of one axis.

    Args:
        weights: (6,) a1..a6.
        v_ref: reference CoM velocity of this axis [m/s].
        foot_offsets: (M,) walking reference f_i - f_{i-1} [m] (v_ref t_step, plus the alternating
            lateral width d on y; references after eq. 12).
        recovery_offset: push-recovery foothold reference relative to f_0 [m] (0 on x,
            0.2 sign(y_s0 - y_f0) on y; eq. 26).
        t_step: target step duration [s].
        T, N, M, objective, cost_scaling: static; dtype: the terms' float dtype.

    Differentiable in every array argument."""
    ws, wu = sample_scales(T, cost_scaling)
    a1, a2, a3, a4, a5, a6 = (weights[i] for i in range(6))
    t = T * jnp.arange(1, N + 1, dtype=dtype)
    walk = objective == "walk"
    # CoM position target (a linear combination of the feet, plus a ramp when walking).
    if walk:  # (x_s0 + x_f0) / 2 + v_ref t
        w_pos = jnp.zeros((M + 2,), dtype).at[0].set(0.5).at[1].set(0.5)
        ramp = v_ref * t
    elif objective == "recover_one":  # over the next foothold x_f1 (Fig. 7a)
        w_pos = jnp.zeros((M + 2,), dtype).at[2].set(1.0)
        ramp = jnp.zeros_like(t)
    else:  # between the stance foot and the next foothold (Fig. 7b)
        w_pos = jnp.zeros((M + 2,), dtype).at[1].set(0.5).at[2].set(0.5)
        ramp = jnp.zeros_like(t)
    # Footholds: walking tracks the stride f_i - f_{i-1} - offset_i; recovery tracks f_0 + offset.
    i = jnp.arange(M)
    rows = jnp.zeros((M, M + 2), dtype).at[i, i + 2].set(1.0)
    if walk:
        rows = rows.at[i, i + 1].add(-1.0)
        feet_target = jnp.asarray(foot_offsets, dtype) * jnp.ones((M,), dtype)
    else:
        rows = rows.at[:, 1].add(-1.0)
        feet_target = recovery_offset * jnp.ones((M,), dtype)
    as_w = lambda v: jnp.asarray(v, dtype)
    return AxisTerms(
        pos_feet=w_pos, pos_target=ramp, vel_target=(v_ref if walk else 0.0) * jnp.ones_like(t),
        feet_rows=rows, feet_target=feet_target, t_target=as_w(t_step),
        w_pos=as_w(a1 * ws), w_vel=as_w(a2 * ws), w_acc=as_w(a3 * ws if walk else 0.0 * a3),
        w_du=as_w(a4 * wu), w_feet=as_w(a5), w_T=as_w(a6),
    )


def axis_cost(maps: AxisMaps, tm: AxisTerms, *, N: int, M: int):
    """Hessian and gradient of one axis's cost: the residuals `tm` (`axis_terms`: eq. 12 or 26) in the
    axis' decision variables z_a through `maps` (this axis' `AxisMaps`). N, M static.

    Returns:
        H_a (n_a, n_a), g_a (n_a,). Differentiable in maps and tm.
    """
    dtype = maps.cop_A.dtype
    E, F0 = maps.feet_A, maps.feet_b
    R_pos = maps.com_A - jnp.outer(jnp.ones((N,), dtype), tm.pos_feet @ E)
    t_pos = tm.pos_target + tm.pos_feet @ F0 - maps.com_b
    R_f = tm.feet_rows @ E
    t_f = tm.feet_target - tm.feet_rows @ F0
    R_T = step_time_row(N, M, dtype)[None, :]
    R = jnp.concatenate([R_pos, maps.vel_A, maps.acc_A, maps.du_A, R_f, R_T], axis=0)
    tt = jnp.concatenate([t_pos, tm.vel_target - maps.vel_b, -maps.acc_b, -maps.du_b, t_f,
                          jnp.reshape(tm.t_target, (1,))])
    w = jnp.concatenate([jnp.full((N,), tm.w_pos, dtype), jnp.full((N,), tm.w_vel, dtype),
                         jnp.full((N,), tm.w_acc, dtype), jnp.full((N,), tm.w_du, dtype),
                         jnp.full((M,), tm.w_feet, dtype), jnp.reshape(tm.w_T, (1,))])
    Rw = R * w[:, None]
    H = R.T @ Rw
    g = -(Rw.T @ tt)
    return 0.5 * (H + H.T), g
