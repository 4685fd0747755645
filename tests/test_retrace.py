"""A guard against silent recompilation: calling the closed loop or the sweep's batched search again
with other values of the same shapes (other weights, another initial state, another push) traces and
compiles nothing. A change that makes them retrace per call (a Python float where an array belongs, a
jit built inside a function, a config that hashes by identity) turns every sweep round and every
tuning step into a compilation, and fails here."""

import collections

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flexjax as fj
from flexjax import recovery

TRACE = "/jax/core/compile/jaxpr_trace_duration"
COMPILE = "/jax/core/compile/backend_compile_duration"


@pytest.fixture
def events():
    """Counts of JAX's tracing and compilation events while the test runs."""
    seen = collections.Counter()
    listener = lambda name, duration, **kw: seen.update([name])
    jax.monitoring.register_event_duration_secs_listener(listener)
    yield seen
    jax.monitoring.unregister_event_duration_listener(listener)


def _inputs(scale):
    """(params, init, push) of the Herdt-size walk, their values moved by `scale`, built up front so
    that the ops building them are not counted."""
    cfg = fj.MPCConfig.herdt().replace(ds_form="hull")
    p = fj.Params.with_weights("tracking", v_ref=np.array([0.4, 0.0]))
    p = p.replace(weights=jnp.asarray(np.asarray(p.weights) * scale))
    init = fj.initial_state(p, cfg, com_vel=(0.05 * scale, 0.0))
    push = fj.Push(dv=jnp.asarray([0.3 * scale, 0.1]), step=jnp.asarray(4), k=jnp.asarray(0))
    jax.block_until_ready(jax.tree_util.tree_leaves((p, init, push)))
    return cfg, p, init, push


def test_closed_loop_does_not_retrace(events):
    cfg, p, init, push = _inputs(1.0)
    first = fj.simulate(init, p, cfg, 30, push)
    assert events[TRACE] >= 1  # the first call traces (the counter sees it)
    cfg, p, init, push = _inputs(1.3)
    events.clear()
    second = jax.block_until_ready(fj.simulate(init, p, cfg, 30, push))
    assert events[TRACE] == 0 and events[COMPILE] == 0, dict(events)
    assert not np.allclose(np.asarray(first.com), np.asarray(second.com))  # other values really ran


def test_sweep_search_does_not_retrace(events):
    """`max_recoverable_push` (the sweep's batched trials: references, slots, rounds) with other
    weights: the same programs, none traced again (measured: 30 traces and 81 compilations the
    first time, none the second)."""
    crit = recovery.RecoveryCriteria(window_s=1.0)
    runs = []
    for scale in (1.0, 1.3):
        cfg, p, init, _ = _inputs(scale)
        events.clear()
        runs.append(fj.max_recoverable_push(np.array([90.0, 180.0]), p, cfg, init, criteria=crit,
                                            resolution=0.1, v_max=0.4))
        counts = dict(events)
    assert counts.get(TRACE, 0) == 0 and counts.get(COMPILE, 0) == 0, counts
    assert all(np.all(np.isfinite(r.max_push_mps)) for r in runs)
