"""Support schedule over the horizon (the U_i^S, U_i^D selection vectors of eqs. 14-21).

A step i is the time during which foot f_i is the newest foot on the ground: it starts with a
double support between f_{i-1} and f_i (U_i^D, eq. 20-22) and ends with a single support on f_i
(U_i^S, eq. 14). Step 0 is the current step: f_0 is the stance foot and f_{-1} the other foot
(the one that swings next). Footholds f_1..f_M are decision variables.

Timing is on the sample grid: the current step has lasted `k` samples and lasts `n_step`
samples in all; the following steps last `n_step` samples too (the reading of the paper's
"T = min(T_xstep, T_ystep) for the next QP" documented in the README). If the current step is
already longer than `n_step` (the step duration was just shortened), it ends after this sample.
After the M-th landing the schedule stays on f_M (its double support, then single support), which
keeps every sample constrained (eq. 21).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Schedule:
    """Support schedule of one horizon.

    Attributes:
        foot: (N,) int in 0..M, index i of the newest foot f_i on the ground at sample j.
        double: (N,) bool, sample j is in the double support between f_{i-1} and f_i.
        landing: (M,) int, sample index at which f_1..f_M land (may be >= N: beyond the horizon).
    """

    foot: jax.Array
    double: jax.Array
    landing: jax.Array


def schedule(k, n_step, n_double, N: int, M: int) -> Schedule:
    """Phase schedule of the N samples of the horizon.

    Args:
        k: int, samples elapsed in the current step (0 = the step has just started).
        n_step: int >= 1, step duration in samples (current and following steps).
        n_double: int >= 0, double-support samples at the start of each step.
        N, M: static horizon length and number of planned footholds.

    Returns:
        `Schedule`. Not differentiable (integer-valued).
    """
    k = jnp.asarray(k, jnp.int32)
    n_step = jnp.maximum(jnp.asarray(n_step, jnp.int32), 1)
    n_double = jnp.asarray(n_double, jnp.int32)
    remaining = jnp.maximum(n_step - k, 1)  # samples left in the current step
    j = jnp.arange(N, dtype=jnp.int32)
    later = j - remaining  # samples since f_1 landed (negative: still in step 0)
    step_idx = jnp.where(later < 0, 0, 1 + later // n_step)
    in_step = jnp.where(later < 0, k + j, later % n_step)
    beyond = step_idx > M  # past the end of step M: stay in single support on f_M
    foot = jnp.minimum(step_idx, M)
    double = (in_step < n_double) & ~beyond
    landing = remaining + n_step * jnp.arange(M, dtype=jnp.int32)
    return Schedule(foot=foot, double=double, landing=landing)
