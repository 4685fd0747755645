"""flexjax.qp.active_set: the polish driver's cycle guard (the driver itself is tested through both solvers).

The step it guards is tested through the solvers (test_qp.py and test_riccati.py solve bench states
whose float32 polish cycles without the guard); here the guard's own contract: it leaves the step
alone until a set repeats, then changes only the most wrong row, for good, and it works per instance
under vmap.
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
