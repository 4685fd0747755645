"""Linear inverted pendulum for one axis: discretisation (eqs. 1, 3) and condensed prediction (eq. 4).

The x and y axes obey the same equation, c_ddot = omega^2 (c - p) (eq. 1), so everything here is
written for one axis and used for both.

Sampling convention: the CoP p_j is held constant on [jT, (j+1)T), j = 0..N-1, and
p_j = p_prev + sum_{k<=j} u_k, where u is the decision vector of CoP changes (eq. 13) and p_prev
the CoP applied before the solve. The predicted CoM state (c, c_dot) is sampled at t_j = jT,
j = 1..N, and the acceleration at t_j is the left limit omega^2 (c_j - p_{j-1}).
"""

from __future__ import annotations

import jax.numpy as jnp


def discretise(omega, T: float, method: str = "exact"):
    """State transition of the LIP over one sample with the CoP held constant.

    x_{k+1} = A x_k + B p_k with x = [c, c_dot].

    Args:
        omega: sqrt(g / z_c) [1/s], scalar (may be traced; A, B are differentiable in it).
        T: sample period [s].
        method: "exact" (matrix exponential of the LIP) or "taylor" (the paper's truncated eq. 3).

    Returns:
        A: (2, 2), B: (2,).
    """
    if method == "exact":
        ch, sh = jnp.cosh(omega * T), jnp.sinh(omega * T)
        A = jnp.stack([jnp.stack([ch, sh / omega]), jnp.stack([omega * sh, ch])])
        B = jnp.stack([1.0 - ch, -omega * sh])
    elif method == "taylor":
        w2 = omega**2
        one = jnp.ones_like(w2)
        A = jnp.stack(
            [jnp.stack([1.0 + 0.5 * T**2 * w2, T * one]), jnp.stack([T * w2, one])]
        )
        B = jnp.stack([-0.5 * T**2 * w2, -T * w2])
    else:
        raise ValueError(f"discretisation {method!r} unknown; choose 'exact' or 'taylor'")
    return A, B


def prediction(omega, T: float, N: int, method: str = "exact"):
    """Condensed prediction matrices (eq. 4) for one axis.

    With x0 = [c, c_dot] (2,), the CoP p (N,) and p = p_prev + L u (L lower-triangular ones):

        c     = Pc  @ x0 + Qc  @ p        (N,)  at t = T..NT        [m]
        c_dot = Pv  @ x0 + Qv  @ p        (N,)                      [m/s]
        c_ddot = omega^2 (c - p)          (N,)  row j: the left limit at t_{j+1}, c_{j+1} - p_j [m/s^2]

    Returns:
        dict with Pc, Pv (N, 2), Qc, Qv (N, N), L (N, N) and omega2.
    """
    A, B = discretise(omega, T, method)
    # Powers A^j, j = 0..N, by a short scan-free loop (N is static and small enough).
    powers = [jnp.eye(2, dtype=A.dtype)]
    for _ in range(N):
        powers.append(A @ powers[-1])
    P = jnp.stack(powers[1:])  # (N, 2, 2): A^{j}, j = 1..N
    # State after sample j (1-based): A^j x0 + sum_{k<j} A^{j-1-k} B p_k.
    AB = jnp.stack([powers[i] @ B for i in range(N)])  # (N, 2): A^i B
    j = jnp.arange(N)[:, None]
    k = jnp.arange(N)[None, :]
    idx = jnp.clip(j - k, 0, N - 1)
    Q = jnp.where((k <= j)[..., None], AB[idx], 0.0)  # (N, N, 2)
    L = jnp.tril(jnp.ones((N, N), dtype=A.dtype))
    return {
        "Pc": P[:, 0, :],
        "Pv": P[:, 1, :],
        "Qc": Q[..., 0],
        "Qv": Q[..., 1],
        "L": L,
        "omega2": omega**2,
    }


def step(x, p, omega, T: float, method: str = "exact"):
    """One sample of the LIP plant for one axis: x = [c, c_dot] (2,), CoP p held for T."""
    A, B = discretise(omega, T, method)
    return A @ x + B * p
