"""The paper's robot as a 12-DoF MJCF biped built from primitives, and loading of model files.

What the paper gives (the text around Table 2 and Fig. 3): 25.5 kg, 12 DoF (per leg hip yaw / roll / pitch,
knee pitch, ankle pitch / roll), a LIP of omega^2 = 9.81 1/s^2, i.e. a CoM 1.0 m above the floor. What it does
not give is taken from the Unitree G1 as modelled in MuJoCo Menagerie (`unitree_g1/g1_mjx.xml`), a humanoid of
similar size: the joint ranges and actuator torque limits (hip pitch / yaw 88 N m, hip roll and knee 139 N m,
ankle 50 N m). Link lengths and masses are chosen so that the standing CoM is 1.0 m high with the knees bent
about 40 deg, and most of the mass is in the trunk (as the LIP assumes).

Each leg's three hip axes meet in one point and its two ankle axes in another, so the leg has the analytic
inverse kinematics of `sims.kinematics`. Each foot touches the floor through four small spheres at the
corners of its sole (one contact each); the planner's single-support CoP margins (Table 2: 0.06 m ahead and
behind, 0.04 m to the sides) lie inside the spheres' rectangle. Nothing else collides.

Physics settings follow the fast MJX bipeds: 2 ms steps, Euler without implicit damping, Newton with few
iterations, a dense Jacobian, position servos with joint armature and damping.
"""

from __future__ import annotations

import dataclasses
import os

from flexjax.exceptions import ConfigError

LEG_JOINTS = ("hip_yaw", "hip_roll", "hip_pitch", "knee", "ankle_pitch", "ankle_roll")
SIDES = ("left", "right")


@dataclasses.dataclass(frozen=True)
class BipedSpec:
    """Dimensions [m], masses [kg], servo gains and physics settings of the biped (static).

    The trunk's body frame is the floating base; the hips sit `hip_width / 2` to either side of it and
    `hip_drop` below it. A leg is a thigh of `thigh` and a shank of `shank` from the hip point to the ankle
    point, which is `ankle_height` above the sole.
    """

    trunk_mass: float = 17.5
    trunk_size: tuple = (0.20, 0.26, 0.50)  # box x, y, z
    trunk_com_height: float = 0.27  # trunk CoM above the base frame
    hip_width: float = 0.20  # equal to the planner's step width d
    hip_drop: float = 0.05
    hip_mass: float = 0.25  # each of the yaw and roll links
    thigh: float = 0.46
    thigh_mass: float = 1.5
    shank: float = 0.46
    shank_mass: float = 1.2
    ankle_mass: float = 0.05
    foot_mass: float = 0.75
    ankle_height: float = 0.08
    sole: tuple = (0.16, 0.10)  # visual sole, length x width
    contacts: tuple = (0.16, 0.10)  # contact spheres' rectangle (centres), length x width
    contact_radius: float = 0.01
    # servo gains [N m / rad], [N m s / rad]; torque limits [N m] (Unitree G1)
    kp: tuple = (300.0, 1500.0, 1500.0, 1500.0, 600.0, 600.0)
    kv: tuple = (6.0, 20.0, 20.0, 20.0, 8.0, 8.0)
    torque: tuple = (88.0, 139.0, 88.0, 139.0, 50.0, 50.0)
    armature: float = 0.02
    damping: float = 0.5
    timestep: float = 0.002
    iterations: int = 2
    ls_iterations: int = 5
    friction: float = 1.0

    @property
    def height(self) -> float:
        """Height of the trunk frame above the soles with straight legs [m]."""
        return self.hip_drop + self.thigh + self.shank + self.ankle_height

    @property
    def mass(self) -> float:
        return self.trunk_mass + 2 * (2 * self.hip_mass + self.thigh_mass + self.shank_mass + self.ankle_mass
                                      + self.foot_mass)


# joint ranges [rad] in the order of LEG_JOINTS (Unitree G1; left leg, the right mirrors roll and yaw)
RANGES_LEFT = ((-2.7576, 2.7576), (-0.5236, 2.9671), (-2.5307, 2.8798), (-0.087267, 2.8798),
               (-0.87267, 0.5236), (-0.2618, 0.2618))
AXES = ("0 0 1", "1 0 0", "0 1 0", "0 1 0", "0 1 0", "1 0 0")


def joint_range(side: str, j: int) -> tuple:
    lo, hi = RANGES_LEFT[j]
    if side == "right" and LEG_JOINTS[j] in ("hip_yaw", "hip_roll"):
        lo, hi = -hi, -lo
    return lo, hi


def _box_inertia(m, sx, sy, sz):
    return (m * (sy ** 2 + sz ** 2) / 12, m * (sx ** 2 + sz ** 2) / 12, m * (sx ** 2 + sy ** 2) / 12)


def _rod(m, length, r=0.04):
    """Diagonal inertia of a rod of `length` along z, centred on its CoM."""
    return _box_inertia(m, 2 * r, 2 * r, length)


def _fmt(v):
    return " ".join(f"{x:.6g}" for x in v)


def mjcf(spec: BipedSpec = BipedSpec()) -> str:
    """The biped's MJCF text, with a floor. Base pose: standing straight, soles on the floor."""
    s = spec
    base_z = s.height
    lx, ly = s.contacts[0] / 2, s.contacts[1] / 2
    r = s.contact_radius
    legs = []
    for side in SIDES:
        sign = 1.0 if side == "left" else -1.0
        j = [f'<joint name="{side}_{n}" axis="{AXES[i]}" range="{_fmt(joint_range(side, i))}"/>'
             for i, n in enumerate(LEG_JOINTS)]
        spheres = "\n".join(
            f'<geom name="{side}_toe{k}" class="contact" pos="{_fmt((x, y, -s.ankle_height + r))}"/>'
            for k, (x, y) in enumerate(((lx, ly), (lx, -ly), (-lx, ly), (-lx, -ly))))
        legs.append(f"""
    <body name="{side}_hip_yaw" pos="0 {sign * s.hip_width / 2:.6g} {-s.hip_drop:.6g}">
      <inertial pos="0 0 0" mass="{s.hip_mass}" diaginertia="{_fmt(_box_inertia(s.hip_mass, .06, .06, .06))}"/>
      {j[0]}
      <body name="{side}_hip_roll">
        <inertial pos="0 0 0" mass="{s.hip_mass}" diaginertia="{_fmt(_box_inertia(s.hip_mass, .06, .06, .06))}"/>
        {j[1]}
        <body name="{side}_thigh">
          <inertial pos="0 0 {-s.thigh / 2:.6g}" mass="{s.thigh_mass}" diaginertia="{_fmt(_rod(s.thigh_mass, s.thigh))}"/>
          {j[2]}
          <geom class="visual" type="capsule" size="0.035" fromto="0 0 0 0 0 {-s.thigh:.6g}"/>
          <body name="{side}_shank" pos="0 0 {-s.thigh:.6g}">
            <inertial pos="0 0 {-s.shank / 2:.6g}" mass="{s.shank_mass}" diaginertia="{_fmt(_rod(s.shank_mass, s.shank))}"/>
            {j[3]}
            <geom class="visual" type="capsule" size="0.03" fromto="0 0 0 0 0 {-s.shank:.6g}"/>
            <body name="{side}_ankle" pos="0 0 {-s.shank:.6g}">
              <inertial pos="0 0 0" mass="{s.ankle_mass}" diaginertia="1e-5 1e-5 1e-5"/>
              {j[4]}
              <body name="{side}_foot">
                <inertial pos="0 0 {-s.ankle_height / 2:.6g}" mass="{s.foot_mass}"
                  diaginertia="{_fmt(_box_inertia(s.foot_mass, s.sole[0], s.sole[1], s.ankle_height))}"/>
                {j[5]}
                <geom class="visual" type="box" size="{_fmt((s.sole[0] / 2, s.sole[1] / 2, 0.01))}"
                  pos="0 0 {-s.ankle_height + 0.01:.6g}"/>
                <site name="{side}_sole" pos="0 0 {-s.ankle_height:.6g}"/>
                {spheres}
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>""")
    actuators = "\n".join(
        f'<position name="{side}_{n}" joint="{side}_{n}" kp="{s.kp[i]}" kv="{s.kv[i]}" '
        f'forcerange="{-s.torque[i]} {s.torque[i]}" ctrlrange="{_fmt(joint_range(side, i))}"/>'
        for side in SIDES for i, n in enumerate(LEG_JOINTS))
    tx, ty, tz = s.trunk_size
    return f"""<mujoco model="flexjax_biped">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{s.timestep}" integrator="Euler" solver="Newton" iterations="{s.iterations}"
    ls_iterations="{s.ls_iterations}" jacobian="dense">
    <flag eulerdamp="disable"/>
  </option>
  <default>
    <joint armature="{s.armature}" damping="{s.damping}" limited="true"/>
    <geom contype="0" conaffinity="0" condim="3" friction="{s.friction} 0.005 0.0001"/>
    <default class="visual"><geom density="0" rgba=".7 .7 .75 1"/></default>
    <default class="contact"><geom type="sphere" size="{r}" contype="1" conaffinity="0" rgba=".2 .2 .2 1"/></default>
  </default>
  <worldbody>
    <light pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="0 0 0.05" contype="0" conaffinity="1" rgba=".8 .85 .8 1"/>
    <body name="trunk" pos="0 0 {base_z:.6g}">
      <freejoint name="root"/>
      <inertial pos="0 0 {s.trunk_com_height:.6g}" mass="{s.trunk_mass}" diaginertia="{_fmt(_box_inertia(s.trunk_mass, tx, ty, tz))}"/>
      <geom class="visual" type="box" size="{_fmt((tx / 2, ty / 2, tz / 2))}" pos="0 0 {s.trunk_com_height:.6g}"/>
      {''.join(legs)}
    </body>
  </worldbody>
  <actuator>
{actuators}
  </actuator>
</mujoco>
"""


def load(spec: BipedSpec = BipedSpec(), path: str | os.PathLike | None = None):
    """A `mujoco.MjModel` of the biped: from `spec`, or from an MJCF file at `path` that must have the same
    joints, actuators, sole sites and contact spheres (named as in `mjcf`).

    Raises `flexjax.ConfigError` for a missing or broken file or a model without those elements.
    """
    import mujoco

    try:
        model = (mujoco.MjModel.from_xml_string(mjcf(spec)) if path is None
                 else mujoco.MjModel.from_xml_path(os.fspath(path)))
    except (ValueError, FileNotFoundError, OSError) as e:  # mujoco raises ValueError on parse errors
        raise ConfigError(f"cannot load the biped model {path or '(built-in)'}: {e}") from None
    check_model(model)
    return model


def check_model(model) -> None:
    """Raise `flexjax.ConfigError` unless `model` has a free root joint, the 12 leg joints in order with
    one position actuator each, and both sole sites."""
    import mujoco

    def has(kind, name):
        return mujoco.mj_name2id(model, kind, name) >= 0

    missing = [f"{side}_{n}" for side in SIDES for n in LEG_JOINTS if not has(mujoco.mjtObj.mjOBJ_JOINT, f"{side}_{n}")]
    missing += [f"{side}_sole (site)" for side in SIDES if not has(mujoco.mjtObj.mjOBJ_SITE, f"{side}_sole")]
    if missing:
        raise ConfigError(f"the biped model lacks {', '.join(missing)}")
    if model.njnt != 13 or model.jnt_type[0] != mujoco.mjtJoint.mjJNT_FREE or model.nu != 12:
        raise ConfigError("the biped model needs a free root joint, 12 leg joints and 12 actuators "
                          f"(got {model.njnt} joints, {model.nu} actuators)")
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, model.actuator_trnid[a, 0]) for a in range(12)]
    expected = [f"{side}_{n}" for side in SIDES for n in LEG_JOINTS]
    if names != expected:
        raise ConfigError(f"the biped's actuators must drive {expected} in that order, got {names}")
