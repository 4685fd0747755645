"""Analytic inverse kinematics of the biped's 6-DoF leg (pure JAX: jittable, vmappable, differentiable).

The leg's three hip axes (yaw z, roll x, pitch y) meet at the hip point and its two ankle axes (pitch y,
roll x) at the ankle point, a thigh and a shank apart. With the hip yaw at zero and the foot kept parallel to
the trunk, the ankle point r relative to the hip point, in the trunk frame, fixes every joint:

    hip roll  = atan2(r_y, -r_z)                    (the leg's plane)
    knee      = acos((|r|^2 - l1^2 - l2^2) / (2 l1 l2))   (>= 0: the knee bends forward)
    hip pitch = atan2(-r_x, sqrt(r_y^2 + r_z^2)) - atan2(l2 sin knee, l1 + l2 cos knee)
    ankle pitch = -(hip pitch + knee),  ankle roll = -hip roll   (the sole stays parallel to the trunk)

A positive pitch moves the foot backwards (rotation about +y), as in the MJCF of `sims.robot`.
"""

from __future__ import annotations

import jax.numpy as jnp


def leg_ik(r, thigh: float, shank: float):
    """Joint angles (6,) [rad] (hip yaw, hip roll, hip pitch, knee, ankle pitch, ankle roll) that put the
    ankle point at r (..., 3) [m] from the hip point (trunk frame) with the sole parallel to the trunk.

    A target beyond the leg's reach is pulled in to 0.999 of the stretched leg (the knee then stays just
    bent), so the angles stay finite; differentiable in r elsewhere.
    """
    rx, ry, rz = r[..., 0], r[..., 1], r[..., 2]
    roll = jnp.arctan2(ry, -rz)
    zp = jnp.sqrt(ry ** 2 + rz ** 2)  # the leg's length in its plane below the hip
    length2 = rx ** 2 + zp ** 2
    reach = 0.999 * (thigh + shank)
    scale = jnp.minimum(1.0, reach / jnp.sqrt(jnp.maximum(length2, 1e-12)))
    rx, zp, length2 = rx * scale, zp * scale, length2 * scale ** 2
    cos_knee = (length2 - thigh ** 2 - shank ** 2) / (2 * thigh * shank)
    knee = jnp.arccos(jnp.clip(cos_knee, -1.0, 1.0))
    pitch = jnp.arctan2(-rx, zp) - jnp.arctan2(shank * jnp.sin(knee), thigh + shank * jnp.cos(knee))
    zero = jnp.zeros_like(roll)
    return jnp.stack([zero, roll, pitch, knee, -(pitch + knee), -roll], axis=-1)


def leg_fk(q, thigh: float, shank: float):
    """The ankle point (..., 3) [m] from the hip point for joint angles q (..., 6) with zero hip yaw
    (the inverse of `leg_ik` within reach)."""
    roll, pitch, knee = q[..., 1], q[..., 2], q[..., 3]
    xp = -thigh * jnp.sin(pitch) - shank * jnp.sin(pitch + knee)
    zp = -thigh * jnp.cos(pitch) - shank * jnp.cos(pitch + knee)
    return jnp.stack([xp, -jnp.sin(roll) * zp, jnp.cos(roll) * zp], axis=-1)
