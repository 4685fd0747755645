"""flexjax.qp.active_set: the polish driver and its cycle guard.

Both solvers' polishes run on the driver, so test_qp.py and test_riccati.py test it on real QPs
(bench states whose float32 polish cycles without the guard among them). Here the contracts on a
scripted EQP: the point returned is never worse than the input, a fixed point within `accept` is
taken, an unconverged set is retried, the pass cap holds; and the guard leaves the step alone until
a set repeats, then changes only the most wrong row, for good, per instance under vmap.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from flexjax.qp import active_set


def run(sets, wrongs, passes=6):
    """Feed the guard a sequence of (current, proposed) sets; returns its outputs and flags."""
    seen, cycling = active_set.history(passes, len(sets[0][0]))
    out, flags = [], []
    for i, ((cur, prop), wrong) in enumerate(zip(sets, wrongs)):
        nxt, seen, cycling = active_set.guarded_step(jnp.int32(i), jnp.asarray(cur), jnp.asarray(prop),
                                                     jnp.asarray(wrong, jnp.float32), seen, cycling)
        out.append(np.asarray(nxt).tolist())
        flags.append(bool(cycling))
    return out, flags


def test_no_repeat_no_change():
    """While no proposed set is one an earlier pass solved, the step passes through unchanged,
    including the fixed point (proposed == current is no cycle)."""
    A, B, C = [1, 0, 0, 2], [1, 1, 0, 2], [0, 1, 0, 2]
    out, flags = run([(A, B), (B, C), (C, C)], [[0.0, 3.0, 0.0, 0.0], [2.0, 0.0, 0.0, 0.0], [0.0] * 4])
    assert out == [B, C, C]
    assert flags == [False, False, False]


def test_repeat_changes_only_the_most_wrong_row():
    """A -> B, then B would go back to A (a 2-cycle): instead only the most wrong of the rows the
    step changes moves, and the guard stays on for the later passes."""
    A = [1, 0, 2, 0]
    B = [0, 1, 0, 2]
    wrong_b = [0.5, 4.0, 0.1, 9.0]  # rows 0-3 all change B -> A; row 3 is the most wrong
    out, flags = run([(A, B), (B, A)], [[1.0] * 4, wrong_b])
    assert out[0] == B
    assert out[1] == [0, 1, 0, 0]  # B with row 3 set as A has it
    assert flags == [False, True]
    # sticky: the next pass's proposal is new, but still only one row changes (the most wrong)
    seen, cycling = active_set.history(6, 4)
    for i, (cur, prop) in enumerate([(A, B), (B, A)]):
        _, seen, cycling = active_set.guarded_step(jnp.int32(i), jnp.asarray(cur), jnp.asarray(prop),
                                                   jnp.asarray(wrong_b, jnp.float32), seen, cycling)
    nxt, _, cycling = active_set.guarded_step(jnp.int32(2), jnp.asarray([0, 1, 0, 0]), jnp.asarray([2, 2, 1, 1]),
                                              jnp.asarray([1.0, 0.0, 5.0, 2.0], jnp.float32), seen, cycling)
    assert np.asarray(nxt).tolist() == [0, 1, 1, 0] and bool(cycling)


def test_per_instance_under_vmap():
    """In a batch, one instance's cycle does not change another instance's step."""
    A, B = jnp.array([1, 0, 2]), jnp.array([0, 1, 2])
    wrong = jnp.array([1.0, 2.0, 0.0], jnp.float32)

    def two_passes(second):  # pass 0: A -> B; pass 1: B -> second
        seen, cycling = active_set.history(4, 3)
        _, seen, cycling = active_set.guarded_step(jnp.int32(0), A, B, wrong, seen, cycling)
        return active_set.guarded_step(jnp.int32(1), B, second, wrong, seen, cycling)[::2]

    nxt, cycling = jax.vmap(two_passes)(jnp.stack([A, jnp.array([1, 1, 2])]))
    assert np.asarray(nxt).tolist() == [[0, 0, 2], [1, 1, 2]]  # instance 0 cycled: only row 1 moved
    assert np.asarray(cycling).tolist() == [True, False]


def scripted(table):
    """A `solve_set` over sets of 2 rows coded 0/1, scripted by `table`: {set: (err, next set,
    converged on attempt >= k)}; the candidate's point is the set's number, so the test can see
    which pass's point came back. Also returns the log of (set, attempt) calls."""
    keys = sorted(table)
    errs = jnp.array([table[k][0] for k in keys])
    nexts = jnp.array([table[k][1] for k in keys], jnp.int8)
    conv_at = jnp.array([table[k][2] for k in keys])
    index = lambda code: jnp.argmax(jnp.all(jnp.array(keys, jnp.int8) == code, axis=1))

    def solve_set(code, attempt):
        i = index(code)
        return active_set.Candidate(jnp.float64(i), errs[i], nexts[i], jnp.ones(2), attempt >= conv_at[i])

    return solve_set, keys


def test_polish_driver_keeps_the_best_and_takes_a_fixed_point_within_accept():
    # (0, 0) -> (1, 0) -> (1, 1) -> (1, 1): a fixed point whose error is above the first candidate's
    table = {(0, 0): (1e-3, (1, 0), 0), (1, 0): (1e-12, (1, 1), 0), (1, 1): (5e-12, (1, 1), 0), (0, 1): (9.0, (0, 1), 0)}
    solve_set, keys = scripted(table)
    polish = lambda accept: active_set.polish(solve_set, jnp.float64(-1.0), jnp.float64(3e-12),
                                              jnp.array([0, 0], jnp.int8), passes=8, accept=accept)
    # the fixed point is worse than the best, the input and accept: the best wins
    point, err = polish(0.0)
    assert int(point) == keys.index((1, 0)) and float(err) == 1e-12
    point, err = polish(1e-9)  # within accept, the fixed point (the exact KKT point of its set) wins
    assert int(point) == keys.index((1, 1)) and float(err) == 5e-12
    # every candidate worse than the input: the input comes back
    bad = {k: (1.0, v[1], 0) for k, v in table.items()}
    point, err = active_set.polish(scripted(bad)[0], jnp.float64(-1.0), jnp.float64(1e-2), jnp.array([0, 0], jnp.int8),
                                   passes=8, accept=1e-9)
    assert float(point) == -1.0 and float(err) == 1e-2


def test_polish_driver_retries_an_unconverged_set_and_respects_the_pass_cap():
    # (0, 0)'s solve converges only on its third attempt (attempt index 2); its candidate is then good
    table = {(0, 0): (1e-12, (0, 0), 2), (1, 1): (1.0, (1, 1), 0), (0, 1): (1.0, (0, 1), 0), (1, 0): (1.0, (1, 0), 0)}
    solve_set, keys = scripted(table)
    calls = []

    def logged(code, attempt):
        jax.debug.callback(lambda c, a: calls.append((tuple(np.asarray(c).tolist()), int(a))), code, attempt)
        return solve_set(code, attempt)

    # an unconverged candidate that is better than the best so far is kept, not retried
    point, err = active_set.polish(logged, jnp.float64(-1.0), jnp.float64(1e-2), jnp.array([0, 0], jnp.int8),
                                   passes=8, retries=2)
    assert calls == [((0, 0), 0)]
    assert float(err) == 1e-12
    # an unconverged candidate no better than the best: the same set again, attempts counted
    worse = dict(table)
    worse[(0, 0)] = (1.0, (0, 0), 2)
    calls.clear()
    solve_set, _ = scripted(worse)
    active_set.polish(logged, jnp.float64(-1.0), jnp.float64(1e-2), jnp.array([0, 0], jnp.int8), passes=8, retries=2)
    assert calls == [((0, 0), 0), ((0, 0), 1), ((0, 0), 2)]
    # a cycle (0, 1) <-> (1, 0) without the guard runs until the pass cap
    cycle = {(0, 1): (1.0, (1, 0), 0), (1, 0): (1.0, (0, 1), 0), (0, 0): (1.0, (0, 0), 0), (1, 1): (1.0, (1, 1), 0)}
    solve_set, _ = scripted(cycle)
    calls.clear()
    active_set.polish(logged, jnp.float64(-1.0), jnp.float64(1e-2), jnp.array([0, 1], jnp.int8), passes=5)
    assert len(calls) == 5
