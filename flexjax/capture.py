"""Capturability of the LIP: the physical limit that no controller can beat.

Koolen et al. 2012 (IJRR, Part 1, eq. 26): with CoP reach r, maximum step L and minimum step time
T_min, a LIP is N-step capturable iff its capture point xi = c + c_dot / omega lies within
d_N = r + L sum_{i=1..N} exp(-i omega T_min) of the stance ankle, and d_inf = r + L / (exp(omega T_min) - 1).

Here in 2-D with the project's limits, as a support function h_C(e) of the infinite-step viable set
C of capture points relative to the stance foot, in a unit direction e. A capture point is capturable
iff xi_0 = integral_0^inf omega exp(-omega t) p(t) dt for a CoP path p(t) the feet allow (then xi stays
bounded), so h_C(e) is the largest e . xi_0 over CoP paths and step schedules. The CoP lies in R, the
stance foot's box (eq. 14: the plant realises no other CoP, `support.project_cop`, whatever the
planner's double-support form), and in each double support (the first t_double of every step, the
one under way included) anywhere in the hull of the two feet's boxes, R + conv{0, f_prev - f}. Step i
moves the foot by s_i in S_i: |dx| <= Delta_dx, and laterally s_i dy in [Delta_min, Delta_dy], the side
alternating (no crossing, eq. 24). A step landing at t_i weighs exp(-omega t_i): it adds
exp(-omega t_i) e . s_i, less (1 - q_ds) exp(-omega t_i) e . s_i if its double support keeps the CoP
on the foot it left, q_ds = exp(-omega t_double); so the best s_i adds g_i = max(h_{S_i}, q_ds h_{S_i})
(a step that pulls the capture point back, h_{S_i} < 0, costs only q_ds of it). With the steps'
value V_i = h_{C_i} - h_R (relative to the time the previous foot landed),

    V_i(e) = max(0, q (g_i(e) + V_{i+1}(e))),   q = exp(-omega T_min),

each step either as early as it may be, or never if it only pulls the capture point back (a step
forced towards -e, such as the first lateral step when pushed towards the stance side, is put off:
no maximum step time is assumed). V takes two stationary values, one per side
(`_alternating_values`). Where every step helps (h_{S_i} > 0), V_1 = sum_{i>=1} q^i h_{S_i}: Koolen's
d_inf along x. The double support under way adds (1 - exp(-omega t_left)) max(0, e . (f_other - f_0))
for the t_left of it that remains (0 in single support).

Each of these terms matters. Summing q^i h_{S_i} over all steps, also those that pull back, makes
the region too small towards the stance side (false falls in the default sweep's 0 and 10 deg rows);
leaving out the later double supports makes it too small where steps pull back. Giving the double
support under way the whole future (max(0, e . (f_other - f_0)) with weight 1, also in single
support, when the other foot is in the air), or taking for R the largest CoP region of any planner
form (the rotated box's disc of radius 0.072 m, beyond the feet), makes it too large.

A capture point with e . (xi - f_0) > h_C(e) for some e cannot be brought back by any sequence of
steps: the robot falls. A push dv along e moves xi by dv / omega along the ray xi_0 + s e, which leaves
the (convex hull of the) region at s* = min over u with u . e > 0 of (h_C(u) - u . (xi_0 - f_0)) / (u . e),
so the largest push any controller can recover from is omega s* (`capture_limit`). s* <= h_C(e) -
e . (xi_0 - f_0), the distance to the region's supporting line along e, which can be up to 1.3x the
exit (at 30-45 deg in the default sweep), so the limit takes the exit.

These bounds are necessary conditions (upper bounds): they relax the swing foot's position during
single support, allow the first step after T_min and every later one T_min after the previous, and
allow any step to be put off for ever (no t_step_max). They assume the footholds keep the step sets
S_i, as every solved plan does; after failed solves the closed loop may land on its nominal plan,
which need not. A sampled loop's double support lasts its whole number of samples (`sampled`), which
the bound must use.

A controller that keeps every step at t_step (fixed timing, Herdt et al.) has a tighter limit of its
own: the same bound with t_step as the minimum step time (`sampled(params, T, "fixed")`), since it can
never step sooner. The sweep reports both: a fixed-timing result that reached its own
limit could not be bettered by any placement of its steps, only by stepping sooner.
"""

from __future__ import annotations

import jax.numpy as jnp

from flexjax import support
from flexjax.config import TIMINGS, Params, step_samples
from flexjax.exceptions import ConfigError


def cop_reach(e, params: Params):
    """Support function of the CoP region around one foot, in direction e (..., 2) [m]: the foot's
    box of eq. (14), the only CoP the plant realises (`support.project_cop`; in double support the
    hull of both boxes, which `viable_support` adds). The planner's rotated double-support box
    (eq. 17) reaches beyond the feet (up to its disc of radius 0.072 m with the default margins);
    the plant cuts such a CoP back to the feet, so that region would make the bound too large."""
    return support.box_support(e, *support.foot_box(params))


def sampled(params: Params, T: float, timing: str = "variable") -> Params:
    """`params` with the double support a closed loop of period T [s] keeps: its whole number of
    samples (`flexjax.config.step_samples`: t_double rounds to the nearest sample, so it can last
    longer than t_double; the minimum step rounds up, which only tightens the bound, and is left).

    timing: the loop's step timing (`MPCConfig.timing`). "variable" (and "search", "exact") may step as soon as t_step_min
    allows: the limit any controller with these step limits has. "fixed" steps exactly every
    t_step (rounded to its samples, as the loop does), so its own limit takes that duration as the
    minimum step time: the bound no controller that keeps its steps at t_step can beat, however it
    places them (the bound still allows any step to be put off, so it holds a fortiori)."""
    if timing not in TIMINGS:
        raise ConfigError(f"timing must be one of {TIMINGS}, got {timing!r}")
    n_step, n_ds, _, _ = step_samples(params, T)
    dt = jnp.asarray(T, jnp.result_type(params.t_double, float))
    out = params.replace(t_double=n_ds * dt)
    return out.replace(t_step_min=n_step * dt) if timing == "fixed" else out


def viable_support(e, other_rel, side, params: Params, t_elapsed=0.0):
    """h_C(e): support function of the infinite-step viable capture region, relative to f_0 [m].

    Args:
        e: (..., 2) unit directions.
        other_rel: (2,) the other foot relative to the stance foot [m] (the foot the stance foot's
            double support shares the CoP with; unused once that double support is over).
        side: +1 if the next step goes to +y (the other foot is on the +y side), else -1.
        params: limits (cop_margins, step_max, lateral_min, t_step_min, t_double, omega2); for a
            sampled loop `sampled(params, T)`.
        t_elapsed: time since the current step started [s]; the double support under way lasts
            max(t_double - t_elapsed, 0) more, the next foot can land after max(t_step_min -
            t_elapsed, 0), the later ones t_step_min apart.

    Differentiable in e, other_rel and params (almost everywhere).
    """
    omega = params.omega
    q = jnp.exp(-omega * params.t_step_min)
    q_ds = jnp.exp(-omega * params.t_double)
    first = jnp.exp(omega * jnp.minimum(t_elapsed, params.t_step_min))  # e^{-w tau_1} / q
    ds_left = jnp.maximum(params.t_double - t_elapsed, 0.0)
    ex, ey = e[..., 0], e[..., 1]
    feet = -jnp.expm1(-omega * ds_left) * jnp.maximum(0.0, ex * other_rel[0] + ey * other_rel[1])
    h_R = feet + cop_reach(e, params)
    L = params.step_max
    s_odd = side * ey  # lateral component towards the side of odd steps
    h_odd = L[0] * jnp.abs(ex) + jnp.maximum(s_odd * params.lateral_min, s_odd * L[1])  # h_{S_i}, i odd
    h_even = L[0] * jnp.abs(ex) + jnp.maximum(-s_odd * params.lateral_min, -s_odd * L[1])
    g_odd, g_even = (jnp.maximum(h, q_ds * h) for h in (h_odd, h_even))  # a step's gain, its double support's included
    _, v_even = _alternating_values(g_odd, g_even, q)  # the steps after the first (V_2)
    return h_R + jnp.maximum(0.0, first * q * (g_odd + v_even))  # V_1, the first step after T_min - t_elapsed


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


VIABLE_DIRECTIONS = 64  # directions of the polygon that bounds the viable region in `outside_viable`


def viable_margins(xi_rel, other_rel, side, params: Params, t_elapsed=0.0):
    """(U,) h_C(u) - u . xi_rel [m] in the U = `VIABLE_DIRECTIONS` equally spaced unit directions u of
    the fall test's polygon (`outside_viable`): positive where the capture point xi_rel (2,)
    (relative to f_0 [m]) is inside that side of the polygon, negative beyond it. Arguments as
    `viable_support`; differentiable in xi_rel, other_rel and params (almost everywhere)."""
    th = jnp.arange(VIABLE_DIRECTIONS) * (2.0 * jnp.pi / VIABLE_DIRECTIONS)
    u = jnp.stack([jnp.cos(th), jnp.sin(th)], axis=-1).astype(jnp.result_type(xi_rel, float))
    return viable_support(u, other_rel, side, params, t_elapsed) - u @ xi_rel


def outside_viable(xi_rel, other_rel, side, params: Params, t_elapsed=0.0):
    """() bool: the capture point xi_rel (2,) (relative to f_0 [m]) is outside the viable region,
    e . xi_rel > h_C(e) in one of `VIABLE_DIRECTIONS` equally spaced unit directions e: then no
    sequence of steps can capture it (the robot falls). The polygon of those half-planes holds the
    region, so a fall is never declared too early, but it may be declared late: with the default
    limits, the next step to +y and the other foot at (0.2, 0.2) m, the 64-gon reaches up to
    1.7 mm beyond the region at a step's start and 4.3 mm 0.3 s into it, towards the stance side,
    where the region is a narrow corner (measured: each polygon vertex against the region's
    support in 7,200 directions); a 16-gon reaches 10.5 and 27.0 mm (measured the same way, and
    by linear programming). A capture point that is not finite (NaN, inf) is outside too.
    Arguments as `viable_support`."""
    return jnp.any(viable_margins(xi_rel, other_rel, side, params, t_elapsed) < 0) | ~jnp.all(jnp.isfinite(xi_rel))


def push_direction(direction_deg):
    """Unit push vector for the paper's angle convention: 90 deg = +x (forward), 0 deg = -y."""
    th = jnp.deg2rad(direction_deg)
    return jnp.stack([jnp.sin(th), -jnp.cos(th)], axis=-1)


LIMIT_DIRECTIONS = 3600  # directions of the polygon whose exit `capture_limit` takes (measured: 3e-5 m/s above
# the exit through 100,000 directions in the default sweep's state at 15 deg; 720 gave 4e-4 m/s)


def capture_limit(direction_deg, xi_rel, other_rel, side, params: Params, t_elapsed=0.0):
    """Largest push velocity [m/s] from which any controller can recover, per direction: omega times
    the distance along the push from the capture point to where it leaves the viable region, taken
    over the polygon of the region's support in `LIMIT_DIRECTIONS` directions and the push's own
    direction (a polygon that holds the region, so the limit stays an upper bound).

    Args:
        direction_deg: (D,) push directions [deg] (90 = +x, 0 = -y).
        xi_rel: (2,) capture point relative to the stance foot just before the push [m].
        other_rel: (2,) other foot relative to the stance foot [m].
        side: +1 / -1, side of the next step.
        params: `Params` (for a sampled loop `sampled(params, T)`).
        t_elapsed: time since the current step started when the push comes [s] (0: at its start,
            the whole double support ahead, as in the sweep).

    Returns:
        (D,) limits >= 0 (0 where the ray leaves the region before the capture point). Differentiable
        in params and xi_rel (almost everywhere: the exit's side of the polygon is chosen by a min).
    """
    e = push_direction(jnp.asarray(direction_deg))  # (D, 2)
    th = jnp.arange(LIMIT_DIRECTIONS) * (2.0 * jnp.pi / LIMIT_DIRECTIONS)
    ring = jnp.stack([jnp.cos(th), jnp.sin(th)], axis=-1).astype(e.dtype)
    u = jnp.concatenate([jnp.broadcast_to(ring, e.shape[:-1] + ring.shape), e[..., None, :]], axis=-2)  # (D, U, 2)
    slack = viable_support(u, other_rel, side, params, t_elapsed) - u @ xi_rel  # (D, U) [m]: < 0 outside already
    ue = jnp.sum(u * e[..., None, :], axis=-1)
    ahead = ue > 1e-9  # the sides the ray can leave through (e itself among them)
    exit_s = jnp.min(jnp.where(ahead, slack / jnp.where(ahead, ue, 1.0), jnp.inf), axis=-1)
    return params.omega * jnp.maximum(exit_s, 0.0)  # (from outside, a push may still bring xi in: no larger one)


def standing_limit(params: Params):
    """Koolen's d_inf * omega for a standing robot along x with r = Delta_2 and L = Delta_dx [m/s]."""
    omega = params.omega
    d_inf = params.cop_margins[1] + params.step_max[0] / (jnp.exp(omega * params.t_step_min) - 1.0)
    return omega * d_inf


__all__ = ["capture_limit", "LIMIT_DIRECTIONS", "viable_support", "viable_margins", "outside_viable", "push_direction", "cop_reach",
           "sampled", "standing_limit"]
