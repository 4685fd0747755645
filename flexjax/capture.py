"""Capturability of the LIP: the physical limit that no controller can beat.

Koolen et al. 2012 (IJRR, Part 1, eq. 26): with CoP reach r, maximum step L and minimum step time
T_min, a LIP is N-step capturable iff its capture point xi = c + c_dot / omega lies within
d_N = r + L sum_{i=1..N} exp(-i omega T_min) of the stance ankle, and d_inf = r + L / (exp(omega T_min) - 1).

Here in 2-D with the project's limits, as a support function h_C(e) of the infinite-step viable set
C of capture points relative to the stance foot, in a unit direction e. With the CoP held in R for a
step of duration tau >= T_min (xi' - p = exp(omega tau) (xi - p)), one step maps the next foot's set
back by C_0 = U_tau [(1 - q_tau) R + q_tau (S_1 + C_1)] U R, q_tau = exp(-omega tau) (the last R:
no more steps). Its support is the best schedule per direction, V_i = h_{C_i} - h_R:

    V_i(e) = max(0, q (h_{S_i}(e) + V_{i+1}(e))),   q = exp(-omega T_min),

each step either as early as it may be, or never if it only pulls the capture point back (a step
forced towards -e, such as the first lateral step when pushed towards the stance side, is put off:
no maximum step time is assumed). R is the CoP region (the hull of both feet, widened by the largest
CoP margin of any form, so it bounds every double-support form) and S_i the reachable displacement
of step i: |dx| <= Delta_dx, and laterally s_i dy in [Delta_min, Delta_dy], the side s_i alternating
(no crossing, eq. 24), so V takes two stationary values, one per side (`_alternating_values`). Where
every step helps (h_{S_i} > 0), V_1 = sum_{i>=1} q^i h_{S_i}: Koolen's d_inf along x. Until session 26
the code summed q^i h_{S_i} over all steps, also those that pull back, which made the region too small
towards the stance side (the default sweep's 0 and 10 deg rows ended in false falls).

A capture point with e . (xi - f_0) > h_C(e) for some e cannot be brought back by any sequence of
steps: the robot falls. A push dv along e moves xi by dv / omega along the ray xi_0 + s e, which leaves
the (convex hull of the) region at s* = min over u with u . e > 0 of (h_C(u) - u . (xi_0 - f_0)) / (u . e),
so the largest push any controller can recover from is omega s* (`capture_limit`). s* <= h_C(e) -
e . (xi_0 - f_0), the distance to the region's supporting line along e, which the limit was until
session 26 (up to 1.3x the exit, at 30-45 deg in the default sweep).

These bounds are necessary conditions (upper bounds): they relax the swing foot's position during
single support, allow the first step after T_min and every later one T_min after the previous,
allow any step to be put off for ever, and take the first stance's double-support hull for R.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from flexjax import support
from flexjax.config import Params


def cop_reach(e, params: Params):
    """Support function of the CoP region around one foot, in direction e (..., 2) [m].

    The largest of the single-support box (eq. 14) and the double-support margins (eqs. 17, 22;
    the rotated box bounded by the disc of radius sqrt(perp^2 + along^2) around its foot line).
    """
    ex, ey = e[..., 0], e[..., 1]
    h_ss = support.box_support(e, *support.foot_box(params))
    h_rot = jnp.sqrt(jnp.sum(params.ds_rotated**2)) * jnp.sqrt(ex**2 + ey**2)
    h_mid = params.ds_midpoint[0] * jnp.abs(ex) + params.ds_midpoint[1] * jnp.abs(ey)
    return jnp.maximum(h_ss, jnp.maximum(h_rot, h_mid))


def viable_support(e, other_rel, side, params: Params, t_elapsed=0.0):
    """h_C(e): support function of the infinite-step viable capture region, relative to f_0 [m].

    Args:
        e: (..., 2) unit directions.
        other_rel: (2,) the other foot relative to the stance foot [m] (in double support).
        side: +1 if the next step goes to +y (the other foot is on the +y side), else -1.
        params: limits (cop_margins, ds margins, step_max, lateral_min, t_step_min, omega2).
        t_elapsed: time since the current step started [s]; the next foot can land after
            max(t_step_min - t_elapsed, 0), the later ones t_step_min apart.
    """
    omega = params.omega
    q = jnp.exp(-omega * params.t_step_min)
    first = jnp.exp(omega * jnp.minimum(t_elapsed, params.t_step_min))  # e^{-w tau_1} / q
    ex, ey = e[..., 0], e[..., 1]
    feet = jnp.maximum(0.0, ex * other_rel[0] + ey * other_rel[1])
    h_R = feet + cop_reach(e, params)
    L = params.step_max
    s_odd = side * ey  # lateral component towards the side of odd steps
    h_odd = L[0] * jnp.abs(ex) + jnp.maximum(s_odd * params.lateral_min, s_odd * L[1])  # h_{S_i}, i odd
    h_even = L[0] * jnp.abs(ex) + jnp.maximum(-s_odd * params.lateral_min, -s_odd * L[1])
    _, v_even = _alternating_values(h_odd, h_even, q)  # the steps after the first (V_2)
    return h_R + jnp.maximum(0.0, first * q * (h_odd + v_even))  # V_1, the first step after T_min - t_elapsed


def _alternating_values(a, b, q):
    """The fixed point (V_a, V_b) of V_a = max(0, q (a + V_b)), V_b = max(0, q (b + V_a)) [m].

    The values of an endless alternation of steps whose supports are a and b (any shape), q in (0, 1):
    the map is a contraction, so the fixed point is unique. Either both are positive, the geometric
    sums q (a + q b) / (1 - q^2) and q (b + q a) / (1 - q^2), or one is 0 and the other max(0, q a)
    (resp. q b); the case that satisfies its own conditions is the one.
    """
    both_a = q * (a + q * b) / (1.0 - q**2)
    both_b = q * (b + q * a) / (1.0 - q**2)
    only_a = jnp.maximum(0.0, q * a)  # V_b = 0: valid where b + V_a <= 0
    only_b = jnp.maximum(0.0, q * b)  # V_a = 0: valid where a + V_b <= 0
    both = (both_a > 0) & (both_b > 0)
    b_zero = b + only_a <= 0
    v_a = jnp.where(both, both_a, jnp.where(b_zero, only_a, 0.0))
    v_b = jnp.where(both, both_b, jnp.where(b_zero, 0.0, only_b))
    return v_a, v_b


VIABLE_DIRECTIONS = 16  # directions of the polygon that bounds the viable region in `outside_viable`


def outside_viable(xi_rel, other_rel, side, params: Params, t_elapsed=0.0):
    """() bool: the capture point xi_rel (2,) (relative to f_0 [m]) is outside the viable region,
    e . xi_rel > h_C(e) in one of `VIABLE_DIRECTIONS` equally spaced unit directions e: then no
    sequence of steps can capture it (the robot falls). The polygon of those half-planes holds the
    region; where the region's boundary is smooth it is within 1 / cos(pi / 16) - 1 = 2 % of its
    support, near its corners up to 3.5 % (2.2 mm, measured in session 26 0.2 s into a step) (the
    axis-aligned box of the four axis directions, used before session 23, was up to 1.6x its support
    on the diagonals). Arguments as `viable_support`."""
    th = jnp.arange(VIABLE_DIRECTIONS) * (2.0 * jnp.pi / VIABLE_DIRECTIONS)
    e = jnp.stack([jnp.cos(th), jnp.sin(th)], axis=-1).astype(jnp.result_type(xi_rel, float))
    return jnp.any(e @ xi_rel > viable_support(e, other_rel, side, params, t_elapsed))


def push_direction(direction_deg):
    """Unit push vector for the paper's angle convention: 90 deg = +x (forward), 0 deg = -y."""
    th = jnp.deg2rad(direction_deg)
    return jnp.stack([jnp.sin(th), -jnp.cos(th)], axis=-1)


LIMIT_DIRECTIONS = 3600  # directions of the polygon whose exit `capture_limit` takes (measured: 3e-5 m/s above
# the exit through 100,000 directions in the default sweep's state at 15 deg; 720 gave 4e-4 m/s)


def capture_limit(direction_deg, xi_rel, other_rel, side, params: Params):
    """Largest push velocity [m/s] from which any controller can recover, per direction: omega times
    the distance along the push from the capture point to where it leaves the viable region, taken
    over the polygon of the region's support in `LIMIT_DIRECTIONS` directions and the push's own
    direction (a polygon that holds the region, so the limit stays an upper bound).

    Args:
        direction_deg: (D,) push directions [deg] (90 = +x, 0 = -y).
        xi_rel: (2,) capture point relative to the stance foot just before the push [m].
        other_rel: (2,) other foot relative to the stance foot [m].
        side: +1 / -1, side of the next step.
        params: `Params`.

    Returns:
        (D,) limits >= 0 (0 where the ray leaves the region before the capture point). Differentiable
        in params and xi_rel (almost everywhere: the exit's side of the polygon is chosen by a min).
    """
    e = push_direction(jnp.asarray(direction_deg))  # (D, 2)
    th = jnp.arange(LIMIT_DIRECTIONS) * (2.0 * jnp.pi / LIMIT_DIRECTIONS)
    ring = jnp.stack([jnp.cos(th), jnp.sin(th)], axis=-1).astype(e.dtype)
    u = jnp.concatenate([jnp.broadcast_to(ring, e.shape[:-1] + ring.shape), e[..., None, :]], axis=-2)  # (D, U, 2)
    slack = viable_support(u, other_rel, side, params) - u @ xi_rel  # (D, U) [m]: < 0 outside already
    ue = jnp.sum(u * e[..., None, :], axis=-1)
    ahead = ue > 1e-9  # the sides the ray can leave through (e itself among them)
    exit_s = jnp.min(jnp.where(ahead, slack / jnp.where(ahead, ue, 1.0), jnp.inf), axis=-1)
    return params.omega * jnp.maximum(exit_s, 0.0)  # (from outside, a push may still bring xi in: no larger one)


def standing_limit(params: Params):
    """Koolen's d_inf * omega for a standing robot along x with r = Delta_2 and L = Delta_dx [m/s]."""
    omega = params.omega
    d_inf = params.cop_margins[1] + params.step_max[0] / (jnp.exp(omega * params.t_step_min) - 1.0)
    return omega * d_inf


__all__ = ["capture_limit", "LIMIT_DIRECTIONS", "viable_support", "outside_viable", "push_direction", "cop_reach", "standing_limit"]
_ = jax
