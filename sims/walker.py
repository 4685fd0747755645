"""The walking controller that executes flexjax plans on the biped, one physics step at a time (pure JAX).

Between two planner samples (the paper's Fig. 1 loop: the planner re-plans from the measured CoM state every
T), the controller turns the sample's `flexjax.plants.Command` into joint position targets:

1. **CoM reference.** At the sample's start the reference (c_r, c_r_dot) is the measured CoM state. It then
   follows the LIP of eq. (1), c_r_ddot = omega^2 (c_r - p_cmd), with the plan's CoP corrected by the measured
   DCM's error, p_cmd = p + k_dcm (xi - xi_r), xi = c + c_dot / omega, and kept in the support region: a robot
   ahead of its reference gets its CoP moved ahead, which brakes it.
2. **Trunk.** The trunk is servoed so that the CoM follows the reference: its target is the reference plus the
   measured trunk-to-CoM offset (horizontally; vertically the CoM is held at the LIP height g / omega^2), kept
   upright with zero yaw.
3. **Feet.** The stance foot stays where it is. The swing foot stays on the floor in double support, then
   follows a cubic from its current position and velocity to the plan's foothold, re-aimed every physics step
   (so a foothold that moves mid-swing is followed smoothly), arriving at rest at the planned landing time,
   with a parabolic lift of `swing_height` at mid-swing.
4. **Joints.** Analytic leg inverse kinematics (`sims.kinematics`) from the trunk target to each foot target
   gives the 12 servo targets, and their rates, given to the servos so that they damp rate errors, not the
   legs' motion. A leg carrying the share w of the weight (by where the CoP lies between the feet in double
   support) takes the trunk's target height with weight w and its measured height with 1 - w, so that the
   servos' push against a height error is split between the feet as the weight is.
5. **Forces.** The loaded ankles are torque-controlled to put the CoP at p_cmd; the loaded legs' hips and
   knee get the feed-forward torques -J^T f of their share f of the ground reaction plus the reaction of the
   ankle torque, which the joints parallel to the ankle's axes carry up to the trunk.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from flexjax import lip, support
from flexjax.plants import Command
from sims.kinematics import leg_fk, leg_ik
from sims.robot import BipedSpec


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Reference:
    """The controller's memory between physics steps: CoM reference c (2,), c_dot (2,) [m, m/s]; swing foot
    reference position (2,) and velocity (2,) on the floor plane [m, m/s]."""

    com: jax.Array
    com_vel: jax.Array
    swing: jax.Array
    swing_vel: jax.Array


@dataclasses.dataclass(frozen=True)
class Measured:
    """What the controller reads from the robot at a physics step: CoM (3,), CoM velocity (2,), trunk
    position (3,) [m, m/s], trunk roll and pitch (2,) [rad], the 12 joint angles [rad] and their rates [rad/s], and the roll and pitch of each
    foot (2 [left, right], 2) [rad]."""

    com: jax.Array
    com_vel: jax.Array
    trunk: jax.Array
    tilt: jax.Array
    joints: jax.Array
    rates: jax.Array
    feet_tilt: jax.Array


def swing_cubic(x, v, target, remaining, dt: float):
    """One step of dt along the cubic from (x, v) (..., 2) to (target, 0) in `remaining` seconds:
    the new position and velocity. At or past the landing time it returns (target, 0)."""
    tau = jnp.maximum(remaining, dt)
    d = target - x
    a2 = (3 * d - 2 * v * tau) / tau ** 2
    a3 = (-2 * d + v * tau) / tau ** 3
    x_new = x + v * dt + a2 * dt ** 2 + a3 * dt ** 3
    v_new = v + 2 * a2 * dt + 3 * a3 * dt ** 2
    done = remaining <= dt
    return jnp.where(done, target, x_new), jnp.where(done, 0.0, v_new)


def control(ref: Reference, meas: Measured, cmd: Command, t, params, spec: BipedSpec, *, dt: float,
            swing_height: float, k_dcm: float):
    """Servo targets (12,) [rad] (left leg, then right, in `sims.robot.LEG_JOINTS` order) and the next
    `Reference`, at time t [s] since the current step started.

    Differentiable in the measurement, the command and params (the support projection is piecewise)."""
    omega = params.omega
    z_c = 9.81 / params.omega2
    # 1. CoM reference: the LIP under the plan's CoP, corrected by the DCM error
    xi = meas.com[:2] + meas.com_vel / omega
    xi_r = ref.com + ref.com_vel / omega
    double = t < cmd.t_double
    p_cmd = support.project_cop(cmd.cop + k_dcm * (xi - xi_r), cmd.stance, cmd.other, double, params)
    A, B = lip.discretise(omega, dt)
    x = A @ jnp.stack([ref.com, ref.com_vel]) + B[:, None] * p_cmd[None, :]
    # 2. trunk target
    trunk = jnp.concatenate([x[0] + meas.trunk[:2] - meas.com[:2], meas.trunk[2:] + z_c - meas.com[2:]])
    # 3. feet
    swinging = ~double
    sw, sw_v = swing_cubic(ref.swing, ref.swing_vel, cmd.target, cmd.t_land - t, dt)
    sw = jnp.where(swinging, sw, cmd.other)
    sw_v = jnp.where(swinging, sw_v, 0.0)
    phase = jnp.clip((t + dt - cmd.t_double) / jnp.maximum(cmd.t_land - cmd.t_double, dt), 0.0, 1.0)
    lift = jnp.where(swinging, swing_height * 4 * phase * (1 - phase), 0.0)
    lift_rate = jnp.where(swinging & (phase > 0) & (phase < 1),
                          swing_height * 4 * (1 - 2 * phase) / jnp.maximum(cmd.t_land - cmd.t_double, dt), 0.0)
    stance3 = jnp.concatenate([cmd.stance, jnp.zeros(1, cmd.stance.dtype)])
    swing3 = jnp.concatenate([sw, lift[None]])
    swing3_v = jnp.concatenate([sw_v, lift_rate[None]])
    left_foot = jnp.where(cmd.left, stance3, swing3)
    right_foot = jnp.where(cmd.left, swing3, stance3)
    left_v = jnp.where(cmd.left, 0.0, swing3_v)
    right_v = jnp.where(cmd.left, swing3_v, 0.0)
    # the weight's split between the feet: by where p_cmd lies between them in double support
    a_left, a_right = left_foot[:2], right_foot[:2]
    axis = a_left - a_right
    w_left = jnp.clip(jnp.dot(p_cmd - a_right, axis) / jnp.maximum(jnp.dot(axis, axis), 1e-9), 0.0, 1.0)
    w_left = jnp.where(double, w_left, jnp.where(cmd.left, 1.0, 0.0))
    # 4. joints: the ankle point above each sole, relative to its hip point. A leg that carries the share w
    # of the weight servos that share of the trunk's height error: its IK starts from the target height
    # weighted by w and the measured height by 1 - w. Both feet on the floor then push against a height
    # error as the weight is split, rather than equally, which would move the weight (and the CoP)
    # towards the foot the plan unloads; the swing foot moves relative to the trunk's measured height.
    up = jnp.array([0.0, 0.0, spec.ankle_height])
    hips = (jnp.array([0.0, spec.hip_width / 2, -spec.hip_drop]), jnp.array([0.0, -spec.hip_width / 2, -spec.hip_drop]))
    trunk_v = jnp.concatenate([x[1], jnp.zeros(1, x.dtype)])

    def ik(foot, foot_v, hip, w):
        # the joint targets and their rates (the trunk target moves with the CoM reference, the swing foot
        # along its cubic and lift, the stance foot not at all)
        base = trunk.at[2].set(w * trunk[2] + (1 - w) * meas.trunk[2])
        return jax.jvp(lambda r: leg_ik(r, spec.thigh, spec.shank), (foot + up - (base + hip),), (foot_v - trunk_v,))

    (q_left, qd_left), (q_right, qd_right) = ik(left_foot, left_v, hips[0], w_left), ik(right_foot, right_v, hips[1],
                                                                                         1 - w_left)
    # 5. the forces: ankle torques that put the feet's centre of pressure at p_cmd under the robot's weight,
    # given to the position servos as target offsets (torque / kp)
    offset = p_cmd - (w_left * a_left + (1 - w_left) * a_right)
    weight = spec.mass * 9.81
    kp = jnp.asarray(spec.kp, q_left.dtype)
    kv = jnp.asarray(spec.kv, q_left.dtype)

    accel = jnp.concatenate([omega ** 2 * (x[0] - p_cmd), jnp.array([9.81])])  # the CoM's, plus gravity

    def ankle_torque(w):
        # the moment about the ankle of the foot's share of the ground reaction, acting at p_cmd on the sole:
        # the torque (pitch, roll) the ankle puts on the foot
        fz, fx, fy = w * weight, w * spec.mass * accel[0], w * spec.mass * accel[1]
        return jnp.array([fz * offset[0] + spec.ankle_height * fx, -(fz * offset[1] + spec.ankle_height * fy)])

    def legs(q, qd, measured, w):
        # a loaded leg's hip roll and pitch keep the trunk upright (its measured tilt turned back); its
        # hips and knee get the torques that carry the foot's share of the ground reaction, tau = -J^T f,
        # and the ankle torque's reaction on the shank, which the joints parallel to the ankle's axes carry
        # up to the trunk (hip pitch and knee that of the ankle pitch, the hip roll that of the ankle roll,
        # the sole being parallel to the trunk)
        q = jnp.where(w > 0, q.at[1:3].set(measured[1:3] + meas.tilt), q)
        J = jax.jacfwd(lambda qq: leg_fk(qq, spec.thigh, spec.shank))(q)
        t_pitch, t_roll = ankle_torque(w)
        tau = -J.T @ (w * spec.mass * accel) + jnp.stack([0.0, t_roll, t_pitch, t_pitch, 0.0, 0.0])
        # the servos damp the joint rates: the targets' rates, as offsets kv / kp, make them damp the rate
        # errors instead, so that a leg following its targets gets no damping torque against its motion
        return q + tau / kp * jnp.array([0, 1, 1, 1, 0, 0], q.dtype) + kv * qd / kp

    q_left = legs(q_left, qd_left, meas.joints[:6], w_left)
    q_right = legs(q_right, qd_right, meas.joints[6:], 1 - w_left)

    def ankle(q, measured, rates, foot_tilt, w):
        # a loaded foot: torque control (the servo's position and damping terms cancelled, leaving the CoP
        # torque); the swing foot: turned back parallel to the floor from its measured tilt
        held = measured[4:6] + ankle_torque(w) / kp[4:6] + rates[4:6] * kv[4:6] / kp[4:6]
        flat = measured[4:6] - foot_tilt[::-1]
        return q.at[4:6].set(jnp.where(w > 0, held, flat))

    q = jnp.concatenate([ankle(q_left, meas.joints[:6], meas.rates[:6], meas.feet_tilt[0], w_left),
                         ankle(q_right, meas.joints[6:], meas.rates[6:], meas.feet_tilt[1], 1 - w_left)])
    return q, Reference(com=x[0], com_vel=x[1], swing=sw, swing_vel=sw_v)
