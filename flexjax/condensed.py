"""Affine maps from one axis's decision vector to the predicted trajectory and footholds.

Per axis the decision vector (eq. 13) is z_a = [u (N), f (M), T_step] with n_a = N + M + 1 entries.
`axis_maps_dcm` builds the same maps over the equivalent vector y_a = [xi (N), f (M), T_step], with
xi_j the divergent component of motion (DCM, the unstable mode of the LIP) at t = jT; u is affine
in y_a (`du_A`, `du_b`), so the two QPs have the same optimum.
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

    Shapes: cop, com, vel, acc, du: A (N, n_a), b (N,); feet: A (M + 2, n_a), b (M + 2,).
    du is the CoP change u_j = p_j - p_{j-1} (p_{-1} the CoP applied before the solve): the first N
    entries of the paper's decision vector (eq. 13), whatever the coordinates of z_a.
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
    du_A: jax.Array
    du_b: jax.Array


def _feet_maps(f_other, f_stance, N: int, M: int, dtype):
    """(E (M + 2, n_a), F0 (M + 2,)): F = [f_{-1}, f_0, f_1..f_M] = E z_a + F0, in both coordinates
    (the footholds are the entries N..N+M-1 of z_a)."""
    E = jnp.zeros((M + 2, N + M + 1), dtype).at[2:, N : N + M].set(jnp.eye(M, dtype=dtype))
    F0 = jnp.zeros((M + 2,), dtype).at[0].set(f_other).at[1].set(f_stance)
    return E, F0


def _acc_and_du(com_A, com_b, cop_A, cop_b, p_prev, omega2):
    """(acc_A, acc_b, du_A, du_b) from the CoM and CoP maps (row j: t_{j+1} = (j + 1) T): the
    acceleration at t_{j+1} as the left limit omega^2 (c_{j+1} - p_j) (eq. 1 with the CoP p_j held
    on [jT, (j+1)T)) and the CoP change u_j = p_j - p_{j-1}, with p_{-1} = p_prev (in the paper's
    coordinates du is exactly [I 0])."""
    prev_A = jnp.concatenate([jnp.zeros_like(cop_A[:1]), cop_A[:-1]], axis=0)
    prev_b = jnp.concatenate([jnp.reshape(p_prev, (1,)).astype(cop_b.dtype), cop_b[:-1]])
    return omega2 * (com_A - cop_A), omega2 * (com_b - cop_b), cop_A - prev_A, cop_b - prev_b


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
    zero_f = jnp.zeros((N, M + 1), dtype)
    # p = p_prev + L u
    cop_A = jnp.concatenate([pred["L"].astype(dtype), zero_f], axis=1)
    cop_b = jnp.full((N,), p_prev, dtype)
    com_A = pred["Qc"] @ cop_A
    com_b = pred["Pc"] @ x0 + pred["Qc"] @ cop_b
    vel_A = pred["Qv"] @ cop_A
    vel_b = pred["Pv"] @ x0 + pred["Qv"] @ cop_b
    acc_A, acc_b, du_A, du_b = _acc_and_du(com_A, com_b, cop_A, cop_b, p_prev, pred["omega2"])
    feet_A, feet_b = _feet_maps(f_other, f_stance, N, M, dtype)
    return AxisMaps(cop_A, cop_b, com_A, com_b, vel_A, vel_b, acc_A, acc_b, feet_A, feet_b, du_A, du_b)


def axis_maps_dcm(x0, p_prev, f_other, f_stance, omega, T: float, N: int, M: int, method: str) -> AxisMaps:
    """`axis_maps` over y_a = [xi_1..xi_N, f (M), T_step]: xi_j is the unstable mode of the sampled LIP.

    Why: in the paper's coordinates (CoP changes u) the CoM at t_j grows like e^{omega t_j} in u,
    so the condensed Hessian has condition ~1e10 and |g| ~1e5 (Herdt size); rounding the QP to
    float32 alone moves the optimum by ~1e-4 relative. Here the sampled state is split into its
    modes (left eigenvectors of the 2x2 transition A): the unstable mode xi becomes the variable,
    the CoP is a bidiagonal function of it, p_j = (xi_{j+1} - lambda_u xi_j) / kappa_u, and the stable
    mode is a decaying filter of p. Every map then has O(1) entries (no exponential growth, no
    cancellation), and the rounded QP is ~50x less sensitive (measured: 1e-6 median, 7e-6 max).

    Args, differentiability: as `axis_maps` (both discretisations: the modes come from A itself).
    """
    dtype = jnp.result_type(x0, p_prev, float)
    A, B = lip.discretise(omega, T, method)
    A, B = A.astype(dtype), B.astype(dtype)
    # eigenvalues of A (real, lambda_u > 1 > lambda_s > 0) and left eigenvectors [1, beta]
    half_tr = 0.5 * (A[0, 0] + A[1, 1])
    det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    root = jnp.sqrt(half_tr**2 - det)
    lam_u, lam_s = half_tr + root, det / (half_tr + root)  # det / lam_u: no cancellation
    beta_u, beta_s = (lam_u - A[0, 0]) / A[1, 0], (lam_s - A[0, 0]) / A[1, 0]
    kap_u, kap_s = B[0] + beta_u * B[1], B[0] + beta_s * B[1]
    xi0 = x0[0] + beta_u * x0[1]
    zeta0 = x0[0] + beta_s * x0[1]
    n_a = N + M + 1
    j = jnp.arange(N)
    zero_f = jnp.zeros((N, M + 1), dtype)
    # p_j = (xi_{j+1} - lambda_u xi_j) / kappa_u, j = 0..N-1 (xi_0 known)
    P = (jnp.eye(N, dtype=dtype) - lam_u * jnp.eye(N, k=-1, dtype=dtype)) / kap_u
    cop_A = jnp.concatenate([P, zero_f], axis=1)
    cop_b = jnp.zeros((N,), dtype).at[0].set(-lam_u * xi0 / kap_u)
    # zeta_{j+1} = lambda_s zeta_j + kappa_s p_j: zeta = F p + lambda_s^{j+1} zeta_0
    lag = j[:, None] - j[None, :]
    F = jnp.where(lag >= 0, kap_s * lam_s ** jnp.maximum(lag, 0).astype(dtype), 0.0)
    zeta_A = F @ cop_A
    zeta_b = F @ cop_b + lam_s ** (j + 1).astype(dtype) * zeta0
    xi_A = jnp.eye(N, n_a, dtype=dtype)
    # [xi; zeta] = [[1, beta_u], [1, beta_s]] [c; c_dot]
    vel_A = (xi_A - zeta_A) / (beta_u - beta_s)
    vel_b = -zeta_b / (beta_u - beta_s)
    com_A = xi_A - beta_u * vel_A
    com_b = -beta_u * vel_b
    acc_A, acc_b, du_A, du_b = _acc_and_du(com_A, com_b, cop_A, cop_b, p_prev, omega**2)
    feet_A, feet_b = _feet_maps(f_other, f_stance, N, M, dtype)
    return AxisMaps(cop_A, cop_b, com_A, com_b, vel_A, vel_b, acc_A, acc_b, feet_A, feet_b, du_A, du_b)


def step_time_row(N: int, M: int, dtype) -> jax.Array:
    """Row selecting T_step from z_a, (n_a,)."""
    return jnp.zeros((N + M + 1,), dtype).at[N + M].set(1.0)
