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

import jax.numpy as jnp

from flexjax.condensed import AxisMaps, step_time_row
from flexjax.config import PAPER_SAMPLE_PERIOD


def sample_scales(T: float, cost_scaling: str):
    """(state_scale, cop_change_scale) multiplying the N-sample terms."""
    if cost_scaling == "time":
        return T / PAPER_SAMPLE_PERIOD, PAPER_SAMPLE_PERIOD / T
    return 1.0, 1.0


def axis_cost(
    maps: AxisMaps,
    *,
    weights,
    v_ref,
    foot_offsets,
    recovery_offset,
    t_step,
    T: float,
    N: int,
    M: int,
    objective: str,
    cost_scaling: str,
):
    """Hessian and gradient of one axis's cost.

    Args:
        maps: `AxisMaps` of this axis.
        weights: (6,) a1..a6.
        v_ref: reference CoM velocity of this axis [m/s].
        foot_offsets: (M,) walking reference f_i - f_{i-1} [m] (v_ref t_step, plus the alternating
            lateral width d on y; references after eq. 12).
        recovery_offset: push-recovery foothold reference relative to f_0 [m] (0 on x,
            0.2 sign(y_s0 - y_f0) on y; eq. 26).
        t_step: target step duration [s].
        T, N, M, objective, cost_scaling: static.

    Returns:
        H_a (n_a, n_a), g_a (n_a,). Differentiable in every array argument.
    """
    dtype = maps.cop_A.dtype
    ws, wu = sample_scales(T, cost_scaling)
    a1, a2, a3, a4, a5, a6 = (weights[i] for i in range(6))
    t = T * jnp.arange(1, N + 1, dtype=dtype)
    E, F0 = maps.feet_A, maps.feet_b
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
    R_pos = maps.com_A - jnp.outer(jnp.ones_like(t), w_pos @ E)
    t_pos = ramp + w_pos @ F0 - maps.com_b

    R_vel = maps.vel_A
    t_vel = (v_ref if walk else 0.0) * jnp.ones_like(t) - maps.vel_b

    R_acc = maps.acc_A
    t_acc = -maps.acc_b

    R_du = maps.du_A
    t_du = -maps.du_b

    # Footholds: walking tracks the stride f_i - f_{i-1} - offset_i; recovery tracks f_0 + offset.
    sel_new = E[2:]  # f_1..f_M
    if walk:
        R_f = sel_new - E[1:-1]
        t_f = foot_offsets - (F0[2:] - F0[1:-1])
    else:
        R_f = sel_new - E[1][None, :]
        t_f = recovery_offset * jnp.ones((M,), dtype) - (F0[2:] - F0[1])

    R_T = step_time_row(N, M, dtype)[None, :]
    t_T = jnp.reshape(t_step, (1,)).astype(dtype)

    acc_w = a3 * ws if walk else 0.0 * a3
    R = jnp.concatenate([R_pos, R_vel, R_acc, R_du, R_f, R_T], axis=0)
    tt = jnp.concatenate([t_pos, t_vel, t_acc, t_du, t_f, t_T])
    w = jnp.concatenate(
        [
            jnp.full((N,), a1 * ws, dtype),
            jnp.full((N,), a2 * ws, dtype),
            jnp.full((N,), acc_w, dtype),
            jnp.full((N,), a4 * wu, dtype),
            jnp.full((M,), a5, dtype),
            jnp.reshape(a6, (1,)).astype(dtype),
        ]
    )
    Rw = R * w[:, None]
    H = R.T @ Rw
    g = -(Rw.T @ tt)
    return 0.5 * (H + H.T), g
