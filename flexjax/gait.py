"""The gait state the MPC measures, and the per-axis references and limits that both QP forms
(`flexjax.mpc.build_qp`, condensed; `flexjax.stagewise.build`, stage-wise) are built from."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from flexjax.config import MPCConfig, Params, step_samples
from flexjax.exceptions import StateError


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class GaitState:
    """What the MPC measures at a solve. Lengths in [m], velocities in [m/s], world frame.

    Attributes:
        com: (2,) CoM position (x, y).
        com_vel: (2,) CoM velocity.
        cop: (2,) CoP applied during the last sample.
        stance: (2,) stance foot f_0 (the newest foot on the ground).
        other: (2,) the other foot f_{-1} (on the ground in double support, then swinging).
        k: () int, samples elapsed in the current step.
        n_step: () int, current step duration in samples.
        feet_plan: (M, 2) footholds f_1..f_M of the previous plan (they fix the rotation of the
            rotated double-support box, eq. 20).
    """

    com: jax.Array
    com_vel: jax.Array
    cop: jax.Array
    stance: jax.Array
    other: jax.Array
    k: jax.Array
    n_step: jax.Array
    feet_plan: jax.Array

    def replace(self, **kw) -> "GaitState":
        return dataclasses.replace(self, **kw)


def sample_counts(params: Params, T: float):
    """Integer sample counts (nominal step, double support, minimum and maximum step) at period T
    (`flexjax.config.step_samples`: the limits round inwards)."""
    return step_samples(params, T)


def nominal_feet_plan(stance, other, params: Params, M: int):
    """Footholds of a nominal gait from the current feet: (M, 2) [m].

    Stride v_ref * t_step on both axes plus the alternating lateral width (eq. 12's references),
    starting on the side of the other foot.
    """
    side = jnp.where(other[1] >= stance[1], 1.0, -1.0)
    i = jnp.arange(1, M + 1)
    stride = params.v_ref * params.t_step
    x = stance[0] + stride[0] * i
    # lateral: alternate between the stance line and stance + side * width
    y = stance[1] + stride[1] * i + params.step_width * side * (i % 2 == 1)
    return jnp.stack([x, y], axis=-1)


def initial_state(params: Params, config: MPCConfig, *, com=(0.0, 0.0), com_vel=(0.0, 0.0),
                  stance=(0.0, -0.1), other=(0.0, 0.1), cop=None, dtype=None) -> GaitState:
    """A gait state at the start of a step (double support), with a nominal previous plan.

    The paper's walking scenario starts from x0 = [0, 0.2, 0, 0, 0 | 0, 0, 0, 0.1, -0.1]:
    CoM at rest at the origin except c_dot_x = 0.2 m/s, feet at y = +-0.1.
    """
    dtype = dtype or jnp.result_type(float)
    f = lambda v: jnp.asarray(v, dtype)
    stance_, other_ = f(stance), f(other)
    cop_ = f(cop) if cop is not None else 0.5 * (stance_ + other_)
    n_step = sample_counts(params, config.T)[0]
    return GaitState(
        com=f(com), com_vel=f(com_vel), cop=cop_, stance=stance_, other=other_,
        k=jnp.asarray(0, jnp.int32), n_step=jnp.asarray(n_step, jnp.int32),
        feet_plan=nominal_feet_plan(stance_, other_, params.astype(dtype), config.M).astype(dtype),
    )


def validate_state(state: GaitState, config: MPCConfig, *, batched: bool = True) -> None:
    """Checks before compilation: shapes (with leading batch dimensions unless `batched` is
    False), integer k and n_step, and (concrete values only) finiteness, k >= 0 and n_step >= 1.
    Raises `StateError` naming the field."""
    if not isinstance(state, GaitState):
        raise StateError(f"state must be a flexjax.GaitState, got {type(state).__name__}")
    shapes = {"com": (2,), "com_vel": (2,), "cop": (2,), "stance": (2,), "other": (2,), "k": (),
              "n_step": (), "feet_plan": (config.M, 2)}
    for name, shape in shapes.items():
        a = getattr(state, name)
        s = tuple(np.shape(a))
        if s[len(s) - len(shape):] != shape or len(s) < len(shape) or (not batched and s != shape):
            extra = " (plus batch dims)" if batched else " (one instance: batch with jax.vmap)"
            raise StateError(f"state.{name} must have shape {shape}{extra}, got {s}")
        if not isinstance(a, jax.core.Tracer) and not np.all(np.isfinite(np.asarray(a, dtype=float))):
            raise StateError(f"state.{name} contains NaN or inf")
    for name, least in (("k", 0), ("n_step", 1)):
        a = getattr(state, name)
        if not np.issubdtype(jnp.result_type(a), np.integer):
            raise StateError(f"state.{name} must be an integer (samples), got dtype {jnp.result_type(a)}")
        if not isinstance(a, jax.core.Tracer) and np.any(np.asarray(a) < least):
            raise StateError(f"state.{name} must be >= {least} samples, got {np.asarray(a)}")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class AxisLimits:
    """The references and limits of one axis that both QP forms (`flexjax.build_qp`,
    `flexjax.stagewise.build`) use. Lengths [m], times [s].

    Attributes:
        offsets: (M,) foothold reference offsets f_i - f_{i-1} (eq. 12).
        rec_off: () the recovery foothold offset (eq. 26).
        lo_step, hi_step: (M,) step bounds on f_i - f_{i-1} (eqs. 23, 24).
        ss_lo, ss_hi: () the single-support CoP box around the stance foot (eqs. 14-16).
        ds_half: () the midpoint double-support half-width (eq. 22).
        t_hi: () the step-duration bound of eq. (25), |c_dot_0| T_step <= Delta_d, within
            [t_step_min, t_step_max].
    """

    offsets: jax.Array
    rec_off: jax.Array
    lo_step: jax.Array
    hi_step: jax.Array
    ss_lo: jax.Array
    ss_hi: jax.Array
    ds_half: jax.Array
    t_hi: jax.Array


def axis_setup(state: GaitState, params: Params, config: MPCConfig, a: int) -> AxisLimits:
    """The `AxisLimits` of axis `a` (0: x, 1: y) in `state`."""
    M = config.M
    m = params.cop_margins
    side = jnp.where(state.other[1] >= state.stance[1], 1.0, -1.0)  # sign(y_s0 - y_f0)
    steps = jnp.arange(1, M + 1)
    step_side = side * jnp.where(steps % 2 == 1, 1.0, -1.0)  # side of f_i relative to f_{i-1}
    # eq. (25): |c_dot_0| T_step <= Delta_d, with t_min <= T_step <= t_max
    t_hi = jnp.clip(params.step_max[a] / jnp.maximum(jnp.abs(state.com_vel[a]), 1e-9),
                    params.t_step_min, params.t_step_max)
    if a == 0:
        return AxisLimits(offsets=jnp.full((M,), params.v_ref[0] * params.t_step), rec_off=0.0,
                          lo_step=jnp.full((M,), -params.step_max[0]), hi_step=jnp.full((M,), params.step_max[0]),
                          ss_lo=-m[0], ss_hi=m[1], ds_half=params.ds_midpoint[0], t_hi=t_hi)
    return AxisLimits(offsets=params.v_ref[1] * params.t_step + params.step_width * step_side,
                      rec_off=params.step_width * side,
                      lo_step=jnp.where(step_side > 0, params.lateral_min, -params.step_max[1]),
                      hi_step=jnp.where(step_side > 0, params.step_max[1], -params.lateral_min),
                      ss_lo=-m[2], ss_hi=m[3], ds_half=params.ds_midpoint[1], t_hi=t_hi)
