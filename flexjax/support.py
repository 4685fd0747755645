"""The support region the realised CoP must lie in, for the current feet (eqs. 14, 17, 22, Fig. 6).

Used by the closed loop to saturate the commanded CoP physically (a foot cannot push outside
itself) and to check that the realised CoP stayed in the support region.
"""

from __future__ import annotations

import jax.numpy as jnp

from flexjax.config import Params


def _box_project(p, lo, hi):
    return jnp.clip(p, lo, hi)


def _rotated_frame(a, b):
    d = b - a
    length = jnp.sqrt(jnp.sum(d * d) + 1e-12)
    t_hat = jnp.where(length > 1e-6, d / length, jnp.array([0.0, 1.0], d.dtype))
    n_hat = jnp.stack([-t_hat[1], t_hat[0]])
    return t_hat, n_hat, length


def project_cop(p, stance, other, double, params: Params, ds_form: str):
    """Project the CoP p (2,) [m] onto the current support region.

    Single support (or the "coincide" form): the stance-foot box of eq. (14). Double support:
    the midpoint box of eq. (22) or the rotated box of eq. (17) between `other` and `stance`.

    Returns:
        (2,) the closest point of the support region (p itself when inside).
    """
    m = params.cop_margins
    ss = _box_project(p, stance + jnp.stack([-m[0], -m[2]]), stance + jnp.stack([m[1], m[3]]))
    if ds_form == "coincide":
        return ss
    if ds_form == "midpoint":
        mid = 0.5 * (stance + other)
        ds = _box_project(p, mid - params.ds_midpoint, mid + params.ds_midpoint)
    else:
        t_hat, n_hat, length = _rotated_frame(other, stance)
        mid = 0.5 * (stance + other)
        r = p - mid
        a_t = jnp.clip(jnp.dot(r, t_hat), -(0.5 * length + params.ds_rotated[1]), 0.5 * length + params.ds_rotated[1])
        a_n = jnp.clip(jnp.dot(r, n_hat), -params.ds_rotated[0], params.ds_rotated[0])
        ds = mid + a_t * t_hat + a_n * n_hat
    return jnp.where(double, ds, ss)
