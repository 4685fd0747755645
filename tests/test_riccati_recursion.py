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
                                           pytest.param(dict(parallel_scan=True), ("float64",), marks=pytest.mark.slow),
                                           pytest.param(dict(parallel_scan=True), ("float32",), marks=pytest.mark.slow),
                                           pytest.param(dict(parallel_scan="linear"), ("float64", "float32"),
                                                        marks=pytest.mark.slow)],
                         ids=["unroll7", "parallel", "parallel_f32", "parallel_linear"])
def test_recursion_modes_give_the_same_plans(solver, dtypes):
    """unroll 7 (does not divide N = 16; slow: lax.scan's own unrolling, ~22 s of compiling) and the
    parallel prefix scans (of every recursion; of the linear ones only; all slow, ~90-130 s each on the
    2-core machine; the factorisations themselves: the slow test below) give the sequential plans to
    rounding at the Herdt size (8 states), float64; parallel float32 plans (slow, ~50 s of
    compiling) are within the float32 accuracy (1e-4 relative) of the float64 sequential ones."""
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


@pytest.mark.slow
@pytest.mark.parametrize("size", ["herdt", "paper"])
def test_parallel_riccati_factorisations_match_the_sequential_ones(size):
    """The value-function prefix scans (`_value_matrices`) against the sequential Riccati scans,
    float64: the Newton factorisation at row weights spread over 1e-6..1e6 (as late IPM
    iterations have), and the polish EQP on random active sets, including stages with two active
    rows (no free input left) and parameter rows."""
    from flexjax.bench import _stage_data
    from flexjax.qp import riccati

    cfg = fj.MPCConfig.herdt() if size == "herdt" else fj.MPCConfig.paper()
    qps = jax.tree_util.tree_map(jnp.asarray, _stage_data(random_states(np.random.default_rng(11), P64, cfg, 3), P64, cfg))
    r = qps.C.shape[1] * qps.C.shape[2] + qps.Cf.shape[1]
    rng = np.random.default_rng(12)
    w = jnp.asarray(rng.exponential(size=(3, r)) * 10.0 ** rng.uniform(-6, 6, size=(3, r)))
    up = rng.uniform(size=(3, r)) < 0.1
    low = (rng.uniform(size=(3, r)) < 0.1) & ~up
    par = riccati.Recursion(parallel=True, parallel_riccati=True)
    for rec_ in (riccati.SEQUENTIAL, par):
        out = jax.jit(jax.vmap(lambda q, w, u, l: (riccati._factor(q, w, 1e-12, rec_), riccati._eqp(q, u, l, rec_))))(
            qps, w, jnp.asarray(up), jnp.asarray(low))
        if rec_ is riccati.SEQUENTIAL:
            ref = out
    names = ["K", "Quu_inv", "Lf", "z", "y", "x", "psi0"]
    assert len(jax.tree_util.tree_leaves(ref)) == len(names)
    for name, a, b in zip(names, jax.tree_util.tree_leaves(ref), jax.tree_util.tree_leaves(out)):
        a, b = np.asarray(a), np.asarray(b)
        assert np.all(np.isfinite(b)), name
        scale = np.max(np.abs(a), axis=tuple(range(1, a.ndim)), keepdims=True)
        assert np.max(np.abs(a - b) / (1e-300 + scale)) < 1e-8, (name, np.max(np.abs(a - b) / (1e-300 + scale)))


def test_recursion_settings_are_validated():
    with pytest.raises(fj.ConfigError, match="unroll"):
        fj.SolverConfig(backend="riccati", unroll=0)
    with pytest.raises(fj.ConfigError, match="unroll"):
        fj.SolverConfig(backend="riccati", unroll=2.0)
    for bad in (1, "all", None):
        with pytest.raises(fj.ConfigError, match="parallel_scan"):
            fj.SolverConfig(backend="riccati", parallel_scan=bad)
    assert riccati_recursion("linear") == (True, False) and riccati_recursion(True) == (True, True)
    assert riccati_recursion(False) == (False, False)


def riccati_recursion(parallel_scan):
    from flexjax.qp.riccati import Recursion

    r = Recursion.of(fj.SolverConfig(backend="riccati", parallel_scan=parallel_scan))
    return r.parallel, r.parallel_riccati
