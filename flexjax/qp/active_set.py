"""The active-set polish of every flexjax QP solver, over a pluggable equality-constrained solve.

An interior point method stops near, not at, the optimum; the polish finishes it exactly. From the
active set the IPM's point suggests, each pass solves the equality-constrained QP (EQP) on the set
and moves the set by the primal-dual active-set step (add every violated row, drop every row whose
multiplier has the wrong sign, at once); a pass that leaves the set unchanged is the last. A
backend describes one pass to this driver by `solve_set`: its own EQP (`flexjax.qp.ipm`: regularised
Cholesky of the condensed problem with iterative refinement; `flexjax.qp.stage_eqp`: an exact O(N)
Riccati recursion) and its rows' coding. The driver owns the rest, once (`polish`): the pass loop,
the choice of the point returned, the retry of a set whose EQP solve failed, and the cycle guard.

The cycle guard (`guarded_step`): the simultaneous step reaches the optimum's active set in a few
passes from a nearby start, but from a start several rows off it can cycle. In float32, where the
interior point methods stop early and leave the active set further off, it does, measured on both
backends' bench states (Herdt size, float32) with the simultaneous step alone:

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

from typing import Callable, NamedTuple

import jax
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


class Candidate(NamedTuple):
    """One pass of the polish, as a backend's `solve_set` returns it.

    point: the EQP's solution as a point of the QP (a pytree, e.g. (z, s, lam)).
    err: () its KKT error (inf where not finite).
    proposed: (rows,) int8, the simultaneous active-set step's next set, coded as the set passed.
    wrong: (rows,) float, how wrong each row is where `proposed` changes it (the cycle guard's pick).
    converged: () bool, the EQP solve reached its accuracy; a set whose solve did not, and whose
        candidate is no better than the best so far, is solved again (`polish`'s `retries`).
    """

    point: object
    err: jax.Array
    proposed: jax.Array
    wrong: jax.Array
    converged: jax.Array


def polish(solve_set: Callable, point, err_in, start, *, passes: int, accept=0.0, break_cycles: bool = False,
           retries: int = 0):
    """Active-set polishing of a point of a QP.

    Args:
        solve_set: (set (rows,) int8, attempt () int32) -> `Candidate`: the EQP on a set, coded one
            int8 per row as the backend likes (e.g. 0 inactive, 1 upper side, 2 lower side).
            `attempt` counts the retries of the same set (0 for a new set), for backends whose EQP
            has a setting to loosen (the dense one's regularisation).
        point: the point to polish (a pytree, as `Candidate.point`); err_in: () its KKT error.
        start: (rows,) int8, the first set (from the point's multipliers and slacks).
        passes: static cap on the passes; accept: see below.
        break_cycles: static; guard the step against cycles (`guarded_step`), as float32 needs.
        retries: static; how often a set whose solve did not converge may be solved again.

    Returns:
        (point, err): the candidate of smallest error (ties to the later one), or the input if none
        is smaller, so polishing never makes a point worse; except that a fixed point of the step
        (the exact KKT point of its set) is taken whenever its error is at most max(err_in,
        `accept`): where the KKT error stops resolving the solution (float32, ~1e-7 relative), a set
        with one wrong row can score below the optimum's (measured: a wrong-set candidate of error
        5.5e-8 was 5.4e-4 off, the fixed point, 6.3e-8, 2.2e-6). Not differentiated: the solvers'
        gradients are implicit (`flexjax.qp.solve`, `flexjax.qp.stage_solve`).
    """
    def step(carry):
        i, code, attempt, best, _, seen, cycling = carry
        cand = solve_set(code, attempt)
        ok = jnp.isfinite(cand.err)
        # an unconverged solve no better than the best so far: the same set again, while retries last
        retry = ~cand.converged & ~(ok & (cand.err <= best[1])) & (attempt < retries)
        proposed = cand.proposed
        if break_cycles:
            proposed, seen, cycling = guarded_step(i, code, proposed, cand.wrong, seen, cycling)
        nxt = jnp.where(retry, code, proposed)
        final = ~retry & jnp.all(nxt == code)  # a fixed point of the step is the last pass
        take = ok & ((cand.err <= best[1]) | (final & (cand.err <= jnp.maximum(err_in, accept))))
        best = jax.tree_util.tree_map(lambda c, b: jnp.where(take, c, b), (cand.point, cand.err), best)
        attempt = jnp.where(retry, attempt + 1, 0)
        return i + 1, nxt, attempt, best, final, seen, cycling

    def again(carry):
        return (carry[0] < passes) & ~carry[4]

    zero = jnp.zeros((), jnp.int32)
    seen, cycling = history(passes if break_cycles else 0, start.shape[0])
    init = (zero, start.astype(jnp.int8), zero, (point, jnp.asarray(err_in)), jnp.array(False), seen, cycling)
    return jax.lax.while_loop(again, step, init)[3]
