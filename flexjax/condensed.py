"""Affine maps from one axis's decision vector to the predicted trajectory and footholds.

Per axis the decision vector (eq. 13) is z_a = [u (N), f (M), T_step] with n_a = N + M + 1 entries.
Every predicted quantity is affine in z_a: q = A_q @ z_a + b_q. The footholds are collected in the
extended vector F = [f_{-1}, f_0, f_1, ..., f_M] (M + 2,) = E @ z_a + F0, where f_{-1} (the other
foot) and f_0 (the stance foot) are known, and f_1..f_M are decision variables.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from flexjax import lip


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class AxisMaps:
    """Affine maps (A, b) of one axis: quantity = A @ z_a + b.

    Shapes: cop, com, vel, acc: A (N, n_a), b (N,); feet: A (M + 2, n_a), b (M + 2,).
    """

    cop_A: jax.Array
    cop_b: jax.Array
    com_A: jax.Array
    com_b: jax.Array
    vel_A: jax.Array
    vel_b: jax.Array
    acc_A: jax.Array
    acc_b: jax.Array
    feet_A: jax.Array
    feet_b: jax.Array


def axis_maps(x0, p_prev, f_other, f_stance, omega, T: float, N: int, M: int, method: str) -> AxisMaps:
    """Affine maps for one axis (eqs. 4, 15).

    Args:
        x0: (2,) CoM position [m] and velocity [m/s] at the start of the horizon.
        p_prev: CoP applied before this solve [m].
        f_other, f_stance: positions of the other foot f_{-1} and of the stance foot f_0 [m].
        omega: sqrt(g / z_c) [1/s].
        T, N, M, method: static sample period, horizon, planned steps, discretisation.

    Differentiable with respect to x0, p_prev, the feet and omega.
    """
    dtype = jnp.result_type(x0, p_prev, float)
    pred = lip.prediction(omega, T, N, method)
    n_a = N + M + 1
    zero_f = jnp.zeros((N, M + 1), dtype)
    # p = p_prev + L u
    cop_A = jnp.concatenate([pred["L"].astype(dtype), zero_f], axis=1)
    cop_b = jnp.full((N,), p_prev, dtype)
    com_A = pred["Qc"] @ cop_A
    com_b = pred["Pc"] @ x0 + pred["Qc"] @ cop_b
    vel_A = pred["Qv"] @ cop_A
    vel_b = pred["Pv"] @ x0 + pred["Qv"] @ cop_b
    # acceleration at t_j (left limit): omega^2 (c_j - p_{j-1}), with p_{-1} = p_prev
    prev_A = jnp.concatenate([jnp.zeros((1, n_a), dtype), cop_A[:-1]], axis=0)
    acc_A = pred["omega2"] * (com_A - prev_A)
    acc_b = pred["omega2"] * (com_b - cop_b)
    feet_A = jnp.zeros((M + 2, n_a), dtype).at[2:, N : N + M].set(jnp.eye(M, dtype=dtype))
    feet_b = jnp.zeros((M + 2,), dtype).at[0].set(f_other).at[1].set(f_stance)
    return AxisMaps(cop_A, cop_b, com_A, com_b, vel_A, vel_b, acc_A, acc_b, feet_A, feet_b)


def step_time_row(N: int, M: int, dtype) -> jax.Array:
    """Row selecting T_step from z_a, (n_a,)."""
    return jnp.zeros((N + M + 1,), dtype).at[N + M].set(1.0)
