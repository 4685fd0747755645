"""Plants the closed loop drives. A plant maps (state, `Command` for one sample) -> next state.

The exact LIP is built in; any other plant (such as the MuJoCo MJX biped of `sims.plant`) is a static,
hashable object with the same methods:

    init(gait: GaitState) -> plant_state
    step(plant_state, cmd: Command, params, T) -> plant_state
    measure(plant_state) -> (com (2,), com_vel (2,))
    push(plant_state, dv (2,)) -> plant_state           (a CoM velocity change [m/s])
    landed(plant_state, planned (2,)) -> (2,)           (where the swing foot is once it has landed)
    fallen(plant_state) -> () bool                      (a fall the capture test cannot see)

A plant that integrates a landing inside a sample (`Command.touchdown`, `MPCConfig.landing = "exact"`)
says so with a true class attribute `lands_inside_sample`; the closed loop refuses exact landing on others.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from flexjax import lip


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Command:
    """What the closed loop asks of the plant for one sample of T (one instance).

    Attributes:
        cop: (2,) the CoP to hold [m] (the plan's first CoP, inside the support region).
        stance, other: (2,) the stance foot and the other foot at the sample's start [m]; the other foot
            is the swing foot once the double support is over.
        target: (2,) the plan's next foothold, where the swing foot lands [m].
        t: () time since the current step started [s]. t_double: () its double-support duration [s].
        t_land: () the planned landing time since the step started [s] (the end of this sample when
            the swing foot lands in it on the sample grid).
        left: () bool, the stance foot is the left foot.
        touchdown: () time from the sample's start to the swing foot's landing inside it [s]; T where
            it lands at the sample's end or not at all (`MPCConfig.landing`).
        cop_after: (2,) the CoP to hold from the touchdown to the sample's end [m] (in the new double
            support; unused where touchdown = T).
    """

    cop: jax.Array
    stance: jax.Array
    other: jax.Array
    target: jax.Array
    t: jax.Array
    t_double: jax.Array
    t_land: jax.Array
    left: jax.Array
    touchdown: jax.Array
    cop_after: jax.Array


@jax.tree_util.register_static
@dataclasses.dataclass(frozen=True)
class LIPPlant:
    """The linear inverted pendulum of eq. (1), integrated exactly: the CoP is `cmd.cop` up to the
    touchdown and `cmd.cop_after` from it to the sample's end (a landing inside the sample).

    Attributes:
        method: "exact" (default) or "taylor" (the paper's truncated eq. 3, for comparison).
    """

    method: str = "exact"
    lands_inside_sample = True

    def init(self, gait):
        return (jnp.asarray(gait.com), jnp.asarray(gait.com_vel))

    def step(self, plant_state, cmd: Command, params, T: float):
        com, vel = plant_state
        x = jnp.stack([com, vel])  # (2 [pos, vel], 2 [axis])
        # two pieces of constant CoP; the second lasts 0 where the foot does not land inside the
        # sample (A = I and B = 0 exactly there, so the result is the one-piece sample's)
        for dt, cop in ((cmd.touchdown, cmd.cop), (T - cmd.touchdown, cmd.cop_after)):
            A, B = lip.discretise(params.omega, dt, self.method)
            x = A @ x + B[:, None] * cop[None, :]
        return (x[0], x[1])

    def measure(self, plant_state):
        return plant_state

    def push(self, plant_state, dv):
        com, vel = plant_state
        return (com, vel + dv)

    def landed(self, plant_state, planned):
        return planned

    def fallen(self, plant_state):
        return jnp.asarray(False)
