import jax

jax.config.update("jax_enable_x64", True)

import time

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


def test_unknown_options():
    with pytest.raises(fj.ConfigError, match="ds_form"):
        fj.MPCConfig(ds_form="diamond")
    with pytest.raises(fj.ConfigError, match="backend"):
        fj.SolverConfig(backend="cplex")
    with pytest.raises(fj.ParamsError, match="weight set"):
        fj.Params.with_weights("fast")
