"""Cycle breaking for the primal-dual active-set step of the polishes (`flexjax.qp.ipm.polish`,
`flexjax.qp.stage_eqp.polish`).

The step (add every violated row, drop every row whose multiplier has the wrong sign, at once)
reaches the optimum's active set in a few passes from a nearby start, but from a start several
rows off it can cycle. In float32, where the interior point methods stop early and leave the
active set further off, it does, measured on both backends' bench states (Herdt size, float32)
with the simultaneous step alone:

  * dense IPM, 512 states: 3 end MAX_ITERATIONS (7.6e-3, 5.5e-4 and 1.5e-2 off), their passes
    going round 4 sets; with the cycles broken all 3 reach the exact fixed point (within 4.6e-7);
  * Riccati, 2048 states: 1 is reported SOLVED 7.9e-2 off after 16 passes round 7 sets (the
    candidate of smallest float32 KKT error); with the cycles broken, 1.9e-6.

Once the step would return to a set that an earlier pass solved, every later pass changes only
the one row that is most wrong. (One-row steps from a fixed pass on, the fifth, measure worse:
2 of 1536 Riccati states reported SOLVED 4.7e-3 and 1.3e-2 off, which the simultaneous step
solves.)
"""

from __future__ import annotations

import jax.numpy as jnp


def history(passes: int, rows: int):
    """An empty record of the sets solved by `passes` passes: (passes, rows) int8 and the
    `cycling` flag (False)."""
    return jnp.zeros((passes, rows), jnp.int8), jnp.array(False)


def guarded_step(i, current, proposed, wrong, seen, cycling):
    """The active set for the next pass.

    Args:
        i: () int, this pass's index (< seen.shape[0]).
        current: (rows,) int, the set this pass solved, one code per row (e.g. 0 inactive,
            1 upper side, 2 lower side).
        proposed: (rows,) int, the simultaneous step's next set, coded the same way.
        wrong: (rows,) float, how wrong each row is where the step changes it (a violation, or
            a wrong-signed multiplier's magnitude); ignored elsewhere.
        seen, cycling: the record (`history`) of the earlier passes.

    Returns:
        (next set (rows,) like `current`, seen, cycling): `proposed`, or once `proposed` is a set
        an earlier pass solved (and from then on), `current` with only the row of largest
        `wrong` among the changed ones set as `proposed` has it. Not differentiated (integer
        sets).
    """
    seen = seen.at[i].set(current.astype(seen.dtype))
    earlier = jnp.arange(seen.shape[0]) < i
    cycling = cycling | jnp.any(jnp.all(seen == proposed.astype(seen.dtype), axis=1) & earlier)
    changed = proposed != current
    worst = jnp.argmax(jnp.where(changed, wrong, -jnp.inf))
    keep = cycling & (jnp.arange(current.shape[0]) != worst)
    return jnp.where(keep, current, proposed), seen, cycling
