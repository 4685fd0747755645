"""Plants the closed loop drives. A plant maps (state, CoP held for one sample) -> next state.

The exact LIP is built in; any other plant (such as a MuJoCo MJX biped) implements the same three methods:

    init(com, com_vel) -> plant_state
    step(plant_state, cop (2,), params, T) -> plant_state
    measure(plant_state) -> (com (2,), com_vel (2,))
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from flexjax import lip


@jax.tree_util.register_static
@dataclasses.dataclass(frozen=True)
class LIPPlant:
    """The linear inverted pendulum of eq. (1), integrated exactly (CoP constant over a sample).

    Attributes:
        method: "exact" (default) or "taylor" (the paper's truncated eq. 3, for comparison).
    """

    method: str = "exact"

    def init(self, com, com_vel):
        return (jnp.asarray(com), jnp.asarray(com_vel))

    def step(self, plant_state, cop, params, T: float):
        com, vel = plant_state
        A, B = lip.discretise(params.omega, T, self.method)
        x = jnp.stack([com, vel])  # (2 [pos, vel], 2 [axis])
        x_next = A @ x + B[:, None] * cop[None, :]
        return (x_next[0], x_next[1])

    def measure(self, plant_state):
        return plant_state

    def push(self, plant_state, dv):
        com, vel = plant_state
        return (com, vel + dv)
