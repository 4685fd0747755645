"""The MJX biped as a plant of the flexjax closed loop (`flexjax.simulate`, the sweep's trials).

`BipedPlant` implements the plant methods of `flexjax.plants`: each sample of the planner runs T / dt
physics steps of MuJoCo MJX (`impl='jax'`, so gradients remain possible) under the walking controller of
`sims.walker`, re-planning from the measured CoM state at the next sample. Everything is pure JAX and
vmaps over instances; the model's arrays are constants of the compiled program.

Measured CoM: the whole robot's CoM (`subtree_com` of the trunk) and its velocity, the mass-weighted
velocity of every body's CoM (from `cvel`). A push is a change dv of the floating base's linear velocity,
which changes every body's velocity, and so the CoM velocity, by exactly dv: the LIP's push.

A fall is a trunk frame lower than half its height with straight legs, tilted more than 45 deg, or a state that is no longer
finite; a physics step that produces a non-finite state is not kept (the instance keeps its last finite
state and is marked fallen), so one bad instance never puts NaN into a batch.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import ClassVar

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from flexjax.plants import Command
from sims import robot
from sims.kinematics import leg_ik
from sims.walker import Measured, Reference, control


@functools.lru_cache(maxsize=8)
def _models(spec: robot.BipedSpec, path: str | None):
    m = robot.load(spec, path)
    with jax.ensure_compile_time_eval():  # concrete arrays even when first asked for inside a trace
        return m, mjx.put_model(m, impl="jax")


def _body_velocities(m, d):
    """Every body's angular velocity (nbody - 1, 3) [rad/s] and the linear velocity of its CoM (nbody - 1, 3)
    [m/s], in world axes, from MJX data `d`'s `cvel` (spatial velocities about the root's subtree CoM)."""
    rot, lin = d.cvel[1:, :3], d.cvel[1:, 3:]
    return rot, lin + jnp.cross(rot, d.xipos[1:] - d.subtree_com[m.body_rootid[1:]])


def com_state(m, d):
    """Whole-robot CoM (3,) [m] and CoM velocity (3,) [m/s] of MJX data `d` (after its forward pass)."""
    mass = m.body_mass[1:]
    _, v = _body_velocities(m, d)
    return d.subtree_com[1], jnp.sum(mass[:, None] * v, axis=0) / jnp.sum(mass)


def angular_momentum(m, d):
    """Centroidal angular momentum (3,) [kg m^2/s] of MJX data `d` (after its forward pass): the sum over the
    bodies of R_i I_i R_i^T w_i + m_i (x_i - c) x v_i about the whole-robot CoM c (`com_state`). The LIP has none;
    its rate moves the centroidal moment pivot away from the CoP by (-dL_y, dL_x) / (m g)."""
    c = d.subtree_com[1]
    mass, inertia = m.body_mass[1:], m.body_inertia[1:]
    rot, v = _body_velocities(m, d)
    R = d.ximat[1:].reshape(-1, 3, 3)
    spin = jnp.einsum("bij,bj,bkj,bk->bi", R, inertia, R, rot)  # R diag(I) R^T w
    return jnp.sum(spin + mass[:, None] * jnp.cross(d.xipos[1:] - c, v), axis=0)


def tilt(quat):
    """Roll and pitch (2,) [rad] of a unit quaternion (w, x, y, z) (rotations about world x and y)."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    roll = jnp.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = jnp.arcsin(jnp.clip(2 * (w * y - z * x), -1.0, 1.0))
    return jnp.stack([roll, pitch])


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class BipedState:
    """One robot: its MJX data, the controller's `Reference`, the mean measured CoP over the last sample
    (2,) [m] (NaN while airborne), and whether a non-finite physics step was refused (() bool)."""

    data: object
    ref: Reference
    cop: jax.Array
    broken: jax.Array


@jax.tree_util.register_static
@dataclasses.dataclass(frozen=True)
class BipedPlant:
    """The 12-DoF biped of `sims.robot` under the controller of `sims.walker` (static, hashable).

    Attributes:
        spec: `sims.robot.BipedSpec` (dimensions, gains, physics settings).
        model_path: an MJCF file to load instead of the built-in model (same names; `sims.robot.load`).
        swing_height: swing foot lift [m]. k_dcm: the controller's DCM feedback gain (`sims.walker`;
            docs/results/mjx_dcm_gain/ compares gains).
    """

    version: ClassVar[int] = 2  # part of an MJX sweep's key: a new version whenever the plant computes something else
    spec: robot.BipedSpec = robot.BipedSpec()
    model_path: str | None = None
    swing_height: float = 0.05
    k_dcm: float = 2.0

    @property
    def feet(self):
        """Body ids of the left and right foot."""
        m = self.models[0]
        return np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{side}_foot") for side in robot.SIDES])

    @property
    def models(self):
        """(mujoco.MjModel, mjx.Model) of the plant (loaded once, checked by `sims.robot.load`)."""
        return _models(self.spec, self.model_path)

    def init_data(self, com, com_vel, left, right, z_c):
        """MJX data of the robot with its soles flat at `left`, `right` (2,) [m], its CoM at (com, z_c) and
        CoM velocity (com_vel, 0), trunk upright, feet at rest."""
        m, mx = self.models
        s = self.spec
        dtype = jnp.result_type(float)
        com, com_vel = jnp.asarray(com, dtype), jnp.asarray(com_vel, dtype)
        feet = jnp.stack([jnp.append(left, 0.0), jnp.append(right, 0.0)]).astype(dtype)
        hips = jnp.array([[0.0, s.hip_width / 2, -s.hip_drop], [0.0, -s.hip_width / 2, -s.hip_drop]], dtype)
        up = jnp.array([0.0, 0.0, s.ankle_height], dtype)
        target = jnp.append(com, z_c)

        def legs(base):
            return jax.vmap(lambda f, h: leg_ik(f + up - (base + h), s.thigh, s.shank))(feet, hips).reshape(-1)

        def posed(base, v_base):
            qpos = jnp.concatenate([base, jnp.array([1.0, 0, 0, 0], dtype), legs(base)])
            qdot_legs = jax.jvp(legs, (base,), (v_base,))[1]
            qvel = jnp.concatenate([v_base, jnp.zeros(3, dtype), qdot_legs])
            d = mjx.make_data(mx).replace(qpos=qpos, qvel=qvel)
            return mjx.forward(mx, d)

        base = target + jnp.array([0.0, 0.0, 0.05], dtype)
        v_base = jnp.append(com_vel, 0.0)
        for _ in range(4):  # fixed point: the legs carry a small part of the mass
            d = posed(base, v_base)
            c, v = com_state(m, d)
            base = base + (target - c)
            v_base = v_base + (jnp.append(com_vel, 0.0) - v)
        return posed(base, v_base)

    # ---- the flexjax plant methods ----------------------------------------------------------------
    def init(self, gait) -> BipedState:
        left_is_stance = gait.stance[1] > gait.other[1]
        left = jnp.where(left_is_stance, gait.stance, gait.other)
        right = jnp.where(left_is_stance, gait.other, gait.stance)
        d = self.init_data(gait.com, gait.com_vel, left, right, 1.0)
        ref = Reference(com=gait.com, com_vel=gait.com_vel, swing=gait.other, swing_vel=jnp.zeros_like(gait.other))
        return BipedState(data=d, ref=ref, cop=jnp.full((2,), jnp.nan, gait.com.dtype), broken=jnp.asarray(False))

    def measure(self, ps: BipedState):
        c, v = com_state(self.models[0], ps.data)
        return c[:2], v[:2]

    def push(self, ps: BipedState, dv):
        """Adds dv (2,) [m/s] to the floating base's horizontal velocity: the whole robot's CoM velocity changes
        by dv. The bodies' spatial velocities (`cvel`, which `measure` reads) get the same change, so the push is
        measured at once rather than after the next physics step."""
        d = ps.data
        return dataclasses.replace(ps, data=d.replace(qvel=d.qvel.at[:2].add(dv), cvel=d.cvel.at[1:, 3:5].add(dv)))

    def landed(self, ps: BipedState, planned):
        """The swing foot's sole (x, y) at the end of the sample: the stance foot of the next step."""
        m = self.models[0]
        left = ps.data.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "left_sole"), :2]
        right = ps.data.site_xpos[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "right_sole"), :2]
        # the swing foot is the one nearer the planned foothold
        return jnp.where(jnp.sum((left - planned) ** 2) < jnp.sum((right - planned) ** 2), left, right)

    def fallen(self, ps: BipedState):
        d = ps.data
        up_z = 1.0 - 2.0 * (d.qpos[4] ** 2 + d.qpos[5] ** 2)  # trunk z axis . world z, from the quaternion
        return ps.broken | (d.qpos[2] < 0.5 * self.spec.height) | (up_z < np.cos(np.pi / 4))

    def step(self, ps: BipedState, cmd: Command, params, T: float) -> BipedState:
        m, mx = self.models
        dt = float(m.opt.timestep)
        n_sub = int(round(T / dt))
        if abs(n_sub * dt - T) > 1e-9 * T:
            raise ValueError(f"the planner's sample time {T} s is not a multiple of the physics step {dt} s")
        c0, v0 = self.measure(ps)
        ref = dataclasses.replace(ps.ref, com=c0, com_vel=v0)

        def physics(carry, j):
            d, ref, cop_sum, w_sum = carry
            c, v = com_state(m, d)
            meas = Measured(com=c, com_vel=v[:2], trunk=d.qpos[:3], tilt=tilt(d.qpos[3:7]), joints=d.qpos[7:], rates=d.qvel[6:],
                            feet_tilt=jax.vmap(tilt)(d.xquat[self.feet]))
            q, ref = control(ref, meas, cmd, cmd.t + j * dt, params, self.spec, dt=dt,
                             swing_height=self.swing_height, k_dcm=self.k_dcm)
            d = mjx.step(mx, d.replace(ctrl=q))
            p, w = contact_cop(mx, d)
            return (d, ref, cop_sum + w * p, w_sum + w), None

        zero = jnp.zeros((), c0.dtype)
        (d, ref, cop_sum, w_sum), _ = jax.lax.scan(physics, (ps.data, ref, jnp.zeros(2, c0.dtype), zero),
                                                   jnp.arange(n_sub))
        ok = jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
        new = BipedState(data=d, ref=ref, cop=cop_sum / jnp.where(w_sum > 0, w_sum, jnp.nan), broken=ps.broken)
        keep = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), new, ps)
        return dataclasses.replace(keep, broken=ps.broken | ~ok)


def contact_cop(mx, d):
    """The CoP (2,) [m] of the feet's contact forces in MJX data `d` and their total normal force [N].

    Each foot sphere has one pyramidal contact of dimension 3, four constraint rows whose forces sum to
    its normal force; the CoP is the normal-force-weighted mean of the contact points."""
    con = d._impl.contact
    rows = con.efc_address[:, None] + jnp.arange(4)[None, :]
    fn = jnp.where(con.efc_address[:, None] >= 0, d._impl.efc_force[jnp.maximum(rows, 0)], 0.0).sum(axis=1)
    fn = jnp.where(con.dist <= 1e-3, jnp.maximum(fn, 0.0), 0.0)
    total = jnp.sum(fn)
    return jnp.sum(fn[:, None] * con.pos[:, :2], axis=0) / jnp.maximum(total, 1e-9), total
