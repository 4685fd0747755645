"""Random legal gait states and their QPs: the problems the tests and the benchmarks solve.

`random_states` draws a batch of states a walking robot can be in (feet within the step limits,
either foot in stance, double or single support, the CoM between the feet at walking speeds);
`stage_qps` builds their stage-wise QPs (`flexjax.stagewise`); `flexjax.build_qp` the condensed ones.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from flexjax import stagewise
from flexjax.config import MPCConfig, Params
from flexjax.gait import GaitState, nominal_feet_plan, sample_counts


def random_states(rng: np.random.Generator, params: Params, config: MPCConfig, n: int, *,
                  vel_range: float = 0.8, com_offset: float = 0.05, step_x: float = 0.2,
                  dtype=np.float64) -> GaitState:
    """A batch of `n` random, legal gait states (leading axis n) as a `GaitState` of numpy arrays.

    * feet: the other foot f_{-1} lies on the left or the right of the stance foot f_0 (both
      stance sides) with |dy| in [lateral_min, step_max[1]] and |dx| <= step_x [m];
    * CoM between the feet (+- com_offset [m]), velocity uniform in [-vel_range, vel_range]^2 [m/s];
    * k uniform in [0, n_step) (double or single support), n_step the nominal step;
    * the CoP applied last: between the feet in double support, near the stance foot otherwise;
    * the previous plan: the nominal footholds from the current feet, perturbed by +-2 cm.
    """
    p = jax.tree_util.tree_map(np.asarray, params)
    n_step, n_ds, _, _ = (int(v) for v in sample_counts(params, config.T))
    lat_lo, lat_hi = float(p.lateral_min), float(p.step_max[1])
    stance = np.stack([rng.uniform(-0.1, 0.1, n), rng.uniform(-0.15, 0.15, n)], axis=-1)
    side = rng.choice([-1.0, 1.0], n)  # other foot left (+1) or right (-1) of the stance foot
    other = stance + np.stack([rng.uniform(-step_x, step_x, n), side * rng.uniform(lat_lo, lat_hi, n)], axis=-1)
    com = 0.5 * (stance + other) + rng.uniform(-com_offset, com_offset, (n, 2))
    com_vel = rng.uniform(-vel_range, vel_range, (n, 2))
    k = rng.integers(0, n_step, n)
    double = k < n_ds
    a = rng.uniform(0.0, 1.0, (n, 1))
    cop = np.where(double[:, None], a * other + (1 - a) * stance, stance + rng.uniform(-0.02, 0.02, (n, 2)))
    feet_plan = np.asarray(jax.vmap(lambda s, o: nominal_feet_plan(s, o, params, config.M))(
        jnp.asarray(stance), jnp.asarray(other)))
    feet_plan = feet_plan + rng.uniform(-0.02, 0.02, feet_plan.shape)
    f = lambda x: np.asarray(x, dtype)
    return GaitState(com=f(com), com_vel=f(com_vel), cop=f(cop), stance=f(stance), other=f(other),
                     k=k.astype(np.int32), n_step=np.full(n, n_step, np.int32), feet_plan=f(feet_plan))


def stage_qps(states: GaitState, params: Params, config: MPCConfig):
    """StageQPs of `states` (batched, float64, numpy): the riccati backend's problems, the same
    QPs as build_qp's in the paper's coordinates (`stagewise.from_paper` maps their solutions)."""
    with jax.default_matmul_precision("highest"):
        qps = jax.jit(jax.vmap(lambda s: stagewise.build(s, params, config)[0]))(states)
    return jax.tree_util.tree_map(np.asarray, qps)
