import jax

jax.config.update("jax_enable_x64", True)

import time

import jax.numpy as jnp
import numpy as np
import pytest

import flexjax as fj


@pytest.fixture
def setup():
    cfg = fj.MPCConfig.herdt()
    p = fj.Params()
    return cfg, p, fj.initial_state(p, cfg)


def _raises_fast(exc, fn, match):
    t = time.time()
    with pytest.raises(exc, match=match):
        fn()
    assert time.time() - t < 1.0  # rejected before any compilation


def test_wrong_shapes(setup):
    cfg, p, s = setup
    _raises_fast(fj.ParamsError, lambda: fj.plan(s, p.replace(weights=np.ones(5)), cfg), "weights")
    _raises_fast(fj.StateError, lambda: fj.plan(s.replace(com=np.zeros(3)), p, cfg), "com")


def test_bad_step_counters_and_batched_inputs(setup):
    """k and n_step are integer sample counts (k >= 0, n_step >= 1); plan() takes one instance, so
    batched inputs are rejected with a pointer to vmap; batched params fields must agree."""
    cfg, p, s = setup
    _raises_fast(fj.StateError, lambda: fj.plan(s.replace(k=np.array(-5, np.int32)), p, cfg), "k must be >= 0")
    _raises_fast(fj.StateError, lambda: fj.plan(s.replace(n_step=np.array(0, np.int32)), p, cfg), "n_step must be >= 1")
    _raises_fast(fj.StateError, lambda: fj.plan(s.replace(k=np.array(2.7)), p, cfg), "integer")
    batched = jax.tree_util.tree_map(lambda a: np.stack([a, a]), s)
    _raises_fast(fj.StateError, lambda: fj.plan(batched, p, cfg), "vmap")
    _raises_fast(fj.ParamsError, lambda: fj.plan(s, p.replace(v_ref=np.zeros((3, 2))), cfg), "batch")
    mixed = p.replace(v_ref=np.zeros((3, 2)), cop_margins=np.full((4, 4), 0.05))
    _raises_fast(fj.ParamsError, lambda: fj.validate_params(mixed, cfg), r"params\.cop_margins has batch shape \(4,\)")


def test_nan_and_negative_weights(setup):
    cfg, p, s = setup
    _raises_fast(fj.ParamsError, lambda: fj.plan(s, p.replace(v_ref=np.array([np.nan, 0.0])), cfg), "NaN")
    _raises_fast(fj.StateError, lambda: fj.plan(s.replace(com_vel=np.array([np.inf, 0.0])), p, cfg), "NaN")
    w = np.array(p.weights); w[1] = -1
    _raises_fast(fj.ParamsError, lambda: fj.plan(s, p.replace(weights=w), cfg), "non-negative")


def test_horizon_too_short_and_contradictory_limits(setup):
    cfg, p, s = setup
    short = fj.MPCConfig(N=10, T=0.1)
    _raises_fast(fj.ConfigError, lambda: fj.plan(fj.initial_state(p, short), p, short), "horizon too short")
    _raises_fast(fj.ParamsError, lambda: fj.plan(s, p.replace(lateral_min=np.array(0.4)), cfg), "lateral_min")
    _raises_fast(fj.ParamsError, lambda: fj.plan(s, p.replace(t_step_min=np.array(0.05)), cfg), "t_step_min")
    # a double support that rounds to no sample at T = 0.1 s (its CoP forms would vanish unnoticed)
    _raises_fast(fj.ParamsError, lambda: fj.plan(s, p.replace(t_double=np.array(0.04)), cfg), "double support")


def test_unknown_options():
    with pytest.raises(fj.ConfigError, match="ds_form"):
        fj.MPCConfig(ds_form="diamond")
    with pytest.raises(fj.ConfigError, match="backend"):
        fj.SolverConfig(backend="cplex")
    with pytest.raises(fj.ParamsError, match="weight set"):
        fj.Params.with_weights("fast")


def test_partly_batched_params_broadcast(setup):
    """Batched and unbatched params fields mix: unbatched ones broadcast to the batch (the sweep's
    rows); a batch that does not match the sweep's directions is refused before simulating."""
    from flexjax.config import broadcast_params, params_batch_shape
    from flexjax.search import max_recoverable_push

    cfg, p, s = setup
    w = np.stack([np.asarray(p.weights), 2 * np.asarray(p.weights)])
    mixed = p.replace(weights=w)
    assert params_batch_shape(mixed) == (2,) and params_batch_shape(p) == ()
    b = broadcast_params(mixed, (2,))
    assert b.weights.shape == (2, 6) and b.v_ref.shape == (2, 2) and b.omega2.shape == (2,)
    np.testing.assert_array_equal(b.weights, w)
    np.testing.assert_array_equal(b.v_ref[1], p.v_ref)
    _raises_fast(fj.ConfigError, lambda: max_recoverable_push(np.array([0.0, 90.0, 180.0]), mixed, cfg, s),
                 "one leading dimension of 3")


def test_simulate_rejects_bad_input_before_compiling(setup):
    from flexjax.closed_loop import simulate

    cfg, p, s = setup
    _raises_fast(fj.StateError, lambda: simulate(s.replace(com=np.array([np.nan, 0.0])), p, cfg, 10), "NaN")
    _raises_fast(fj.ParamsError, lambda: simulate(s, p.replace(lateral_min=np.array(0.4)), cfg, 10), "lateral_min")
    _raises_fast(fj.ConfigError, lambda: simulate(s, p, cfg, 0), "n_samples")


def test_traced_fields_leave_the_concrete_fields_checked(setup):
    """Under jax.grad with respect to the weights (traced), contradictory concrete limits are still
    refused before anything is solved; the same call on good limits runs."""
    cfg, p, s = setup
    loss = lambda w, q: fj.plan(s, q.replace(weights=w), cfg).z.sum()
    w = jnp.asarray(p.weights)
    _raises_fast(fj.ParamsError, lambda: jax.grad(loss)(w, p.replace(lateral_min=np.array(0.4))), "lateral_min")
    _raises_fast(fj.ParamsError, lambda: jax.grad(loss)(w, p.replace(t_double=np.array(0.04))), "double support")
    assert np.all(np.isfinite(np.asarray(jax.grad(loss)(w, p))))
