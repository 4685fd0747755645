"""The flexjax closed loop on the MJX biped, with a record of the robot beside the planner's `Trajectory`."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from flexjax.closed_loop import Push, Trajectory, loop_init, loop_step
from flexjax.config import MPCConfig, Params, validate_params
from flexjax.exceptions import ConfigError
from flexjax.gait import GaitState, validate_state
from sims.plant import BipedPlant, angular_momentum, com_state, tilt


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class BodyRecord:
    """The robot at the end of each sample (K samples).

    Attributes:
        cop: (K, 2) mean measured CoP of the feet's contact forces over the sample [m] (NaN if airborne).
        trunk: (K, 3) trunk frame position [m]. tilt: (K, 2) trunk roll and pitch [rad].
        bodies: (K, nbody, 3) every body's frame position [m] (for a stick figure).
        joints: (K, 12) joint angles [rad]. qpos: (K, 19) the whole MuJoCo position (for its renderer).
        com_height: (K,) the whole-robot CoM's height [m]. angular_momentum: (K, 3) its centroidal angular
            momentum [kg m^2/s] (`sims.plant.angular_momentum`). actuator_force: (K, 12) the joint servos'
            torques [N m] (each within the model's forcerange).
    """

    cop: jax.Array
    trunk: jax.Array
    tilt: jax.Array
    bodies: jax.Array
    joints: jax.Array
    qpos: jax.Array
    com_height: jax.Array
    angular_momentum: jax.Array
    actuator_force: jax.Array


def _run(init: GaitState, params: Params, config: MPCConfig, n_samples: int, push: Push, plant: BipedPlant):
    def one(s, i):
        s, rec = loop_step(s, i, params, config, push, plant)
        d = s.plant.data
        m = plant.models[0]
        body = BodyRecord(cop=s.plant.cop, trunk=d.qpos[:3], tilt=tilt(d.qpos[3:7]), bodies=d.xpos,
                          joints=d.qpos[7:], qpos=d.qpos, com_height=com_state(m, d)[0][2],
                          angular_momentum=angular_momentum(m, d), actuator_force=d.actuator_force)
        return s, (rec, body)

    _, (rec, body) = jax.lax.scan(one, loop_init(init, config, plant), jnp.arange(n_samples))
    return Trajectory(**rec), body


_run_compiled = jax.jit(_run, static_argnums=(2, 3, 5))


def simulate(init: GaitState, params: Params, config: MPCConfig, n_samples: int, push: Push | None = None,
             plant: BipedPlant = BipedPlant()) -> tuple[Trajectory, BodyRecord]:
    """`flexjax.simulate` with the biped as the plant: (`Trajectory`, `BodyRecord`) of K = n_samples samples.

    The trajectory's com / com_vel are the robot's measured CoM state at each sample's start, its stance
    feet where the robot's feet landed, and `fallen` also holds the robot's own falls (`BipedPlant.fallen`).
    One instance, compiled (config, n_samples and plant static); batch with `jax.vmap` over `_run`'s
    arguments through `simulate_batch`. Bad shapes, NaN or contradictory limits raise `flexjax.FlexjaxError`
    before compilation."""
    validate_params(params, config, batch_ndim=0)
    validate_state(init, config, batched=False)
    if int(n_samples) != n_samples or n_samples < 1:
        raise ConfigError(f"n_samples must be a positive integer, got {n_samples!r}")
    _check_sample_time(config, plant)
    push = Push.none(init.com.dtype) if push is None else push
    return _run_compiled(init, params, config, n_samples, push, plant)


@functools.partial(jax.jit, static_argnums=(2, 3, 5))
def _run_batch(init, params, config, n_samples, push, plant):
    return jax.vmap(lambda i, p, u: _run(i, p, config, n_samples, u, plant))(init, params, push)


def simulate_batch(init: GaitState, params: Params, config: MPCConfig, n_samples: int, push: Push,
                   plant: BipedPlant = BipedPlant()) -> tuple[Trajectory, BodyRecord]:
    """`simulate` for B robots at once: init, params and push with a leading batch axis B; results (B, K, ...)."""
    validate_params(params, config, batch_ndim=1)
    validate_state(init, config, batched=True)
    _check_sample_time(config, plant)
    return _run_batch(init, params, config, n_samples, push, plant)


def _check_sample_time(config: MPCConfig, plant: BipedPlant) -> None:
    dt = plant.spec.timestep
    if abs(round(config.T / dt) * dt - config.T) > 1e-9:
        raise ConfigError(f"the planner's sample time T = {config.T} s must be a multiple of the physics step "
                          f"{dt} s")
