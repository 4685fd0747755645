"""The support region the realised CoP can lie in, for the current feet (eq. 14 and the feet's hull).

Used by the closed loop to saturate the commanded CoP physically (a foot cannot push outside
itself) and to check that the realised CoP stayed in the support region. In single support that is
the stance foot's box (eq. 14); in double support it is the convex hull of the two feet's boxes,
whatever constraint form the planner uses there (eqs. 17-22, Fig. 6): the midpoint box (eq. 22) and
the "coincide" form lie inside that hull, but the rotated box (eq. 17) does not where the feet are
diagonal (its corners reach 3.2 cm outside the hull at a (0.3, 0.2) m foot offset with the default
margins), and a CoP there cannot be realised by the feet.
"""

from __future__ import annotations

import jax.numpy as jnp

from flexjax.config import Params


def foot_box(params: Params):
    """(lo (2,), hi (2,)) [m]: the CoP box of eq. (14) around a foot, as offsets from the foot
    (x behind / ahead, y right / left from `params.cop_margins`)."""
    m = params.cop_margins
    return jnp.stack([-m[0], -m[2]]), jnp.stack([m[1], m[3]])


def box_support(e, lo, hi):
    """Support function of the box [lo, hi] (2,): max over its points q of e . q, for directions
    e (..., 2). Differentiable in e, lo and hi (almost everywhere)."""
    return jnp.sum(jnp.maximum(e * lo, e * hi), axis=-1)


def hull_project(p, a, b, lo, hi):
    """Project p (2,) [m] onto the convex hull of the boxes a + [lo, hi] and b + [lo, hi].

    The hull is the segment [a, b] swept by the box: {a + t (b - a) + q : t in [0, 1], q in [lo, hi]}.
    Its squared distance phi(t) = |r(t) - clip(r(t), lo, hi)|^2, r(t) = p - a - t (b - a), is convex and
    piecewise quadratic in t, so its minimum over [0, 1] is an end, a breakpoint (a component of r
    meets lo or hi) or the stationary point of one piece (each component below, inside or above its
    bounds); all 15 candidates are evaluated and the best taken (exact, no iteration).

    Args: p, a, b, lo, hi: (2,) [m]; lo <= hi are the box's offsets from its foot.
    Returns: (2,) the closest point of the hull (p itself when inside). Differentiable almost everywhere.
    """
    d = b - a
    r0 = p - a
    dd = jnp.where(jnp.abs(d) > 1e-12, d, 1.0)
    breaks = jnp.concatenate([(r0 - lo) / dd, (r0 - hi) / dd])
    sides = jnp.array([(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1)], r0.dtype)  # (9, 2)
    bound = jnp.where(sides < 0, lo, hi)  # the bound a component outside its box sits at
    out = sides != 0
    num = jnp.sum(jnp.where(out, d * (r0 - bound), 0.0), axis=1)
    den = jnp.sum(jnp.where(out, d * d, 0.0), axis=1)
    stationary = num / jnp.where(den > 1e-12, den, 1.0)
    t = jnp.clip(jnp.concatenate([jnp.array([0.0, 1.0], r0.dtype), breaks, stationary]), 0.0, 1.0)
    r = r0[None, :] - t[:, None] * d[None, :]
    phi = jnp.sum((r - jnp.clip(r, lo, hi)) ** 2, axis=1)
    t_best = t[jnp.argmin(phi)]
    r_best = r0 - t_best * d
    return a + t_best * d + jnp.clip(r_best, lo, hi)


def project_cop(p, stance, other, double, params: Params):
    """Project the CoP p (2,) [m] onto the current support region: in single support the stance
    foot's box of eq. (14); in double support the convex hull of both feet's boxes (`hull_project`).

    Returns:
        (2,) the closest point of the support region (p itself when inside).
    """
    lo, hi = foot_box(params)
    ss = jnp.clip(p, stance + lo, stance + hi)
    return jnp.where(double, hull_project(p, other, stance, lo, hi), ss)
