"""flexjax.qp.riccati.Recursion (SolverConfig.unroll, SolverConfig.parallel_scan): how the stage
recursions run changes, what they compute does not. (Its own module so that the test runner can
schedule it beside test_riccati.)"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flexjax as fj
from flexjax.mpc import _plan
from flexjax.qp.status import Status

from conftest import cast_tree, random_states
from test_qp import P64

CONFIG = fj.MPCConfig.herdt()


@functools.lru_cache(maxsize=None)
def _states(n):
    return random_states(np.random.default_rng(5), P64, CONFIG, n)


def _plans(solver, n, dtype=jnp.float64):
    cfg = CONFIG.replace(solver=fj.SolverConfig(backend="riccati", **solver))
    params = P64.astype(dtype)
    return jax.jit(jax.vmap(lambda s: _plan(s, params, cfg)))(cast_tree(_states(n), dtype))


@functools.lru_cache(maxsize=None)
def _sequential(n):
    p = _plans({}, n)
    assert np.all(np.asarray(p.status) == Status.SOLVED)
    return np.asarray(p.z)


@pytest.mark.parametrize("solver,dtypes", [pytest.param(dict(unroll=7), ("float64",), marks=pytest.mark.slow),
                                           (dict(parallel_scan=True), ("float64", "float32"))],
                         ids=["unroll7", "parallel"])
def test_recursion_modes_give_the_same_plans(solver, dtypes):
    """unroll 7 (does not divide N = 16; slow: lax.scan's own unrolling, ~22 s of compiling) and the
    parallel prefix scans give the sequential plans to
    rounding at the Herdt size (8 states), float64; parallel float32 plans are within the float32
    accuracy (1e-4 relative) of the float64 sequential ones."""
    za = _sequential(8)
    for dtype in dtypes:
        p = _plans(solver, 8, jnp.dtype(dtype))
        assert np.all(np.asarray(p.status) == Status.SOLVED)
        z = np.asarray(p.z, float)
        if dtype == "float64":
            np.testing.assert_allclose(z, za, rtol=0, atol=1e-10)
        else:
            rel = np.max(np.abs(z - za), axis=1) / (1 + np.max(np.abs(za), axis=1))
            assert rel.max() < 1e-4, rel.max()


def test_recursion_settings_are_validated():
    with pytest.raises(fj.ConfigError, match="unroll"):
        fj.SolverConfig(backend="riccati", unroll=0)
    with pytest.raises(fj.ConfigError, match="unroll"):
        fj.SolverConfig(backend="riccati", unroll=2.0)
    with pytest.raises(fj.ConfigError, match="parallel_scan"):
        fj.SolverConfig(backend="riccati", parallel_scan=1)
