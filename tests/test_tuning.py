"""The tuning's surrogate (`tuning.surrogate`) and true metric (`tuning.metric`): the surrogate's gradients
against finite differences, its critical push against the margin's root and the limit, and the batched true
metric against separate runs."""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flexjax import capture
from flexjax.config import WEIGHT_SETS
from flexjax.exceptions import ConfigError
from tuning import metric, surrogate, tune

# the sweep's fixed timing at a coarser resolution and a 3 s recovery window (shorter trials)
PROBLEM = metric.Problem(size="herdt", method="fixed", resolution_mps=0.05, window_s=3.0)


def _setup():
    spec = tune.TuneSpec(problem=PROBLEM).surrogate_spec()  # the problem's window and tolerance
    return spec, PROBLEM.params(), PROBLEM.init(), np.log(np.asarray(WEIGHT_SETS["tracking"]))


def test_margin_gradient_matches_central_differences():
    spec, params, init, theta = _setup()
    e = capture.push_direction(jnp.asarray(90.0))
    f = lambda th, v: surrogate.margin(th, v, e, params, init, spec)
    v = 0.3
    g, (g_th, g_v) = jax.jit(jax.value_and_grad(f, argnums=(0, 1)))(jnp.asarray(theta), v)
    assert float(g) > 0  # a recoverable push keeps a positive margin
    fj = jax.jit(f)
    h = 1e-5
    fd_v = (float(fj(jnp.asarray(theta), v + h)) - float(fj(jnp.asarray(theta), v - h))) / (2 * h)
    assert abs(float(g_v) - fd_v) <= 1e-4 * abs(fd_v)
    for j in (1, 2):  # a2 and a3, the weights that move the margin most
        d = np.zeros(6); d[j] = h
        fd = (float(fj(jnp.asarray(theta + d), v)) - float(fj(jnp.asarray(theta - d), v))) / (2 * h)
        assert abs(float(g_th[j]) - fd) <= 1e-3 * abs(fd) + 1e-9


@pytest.fixture(scope="module")
def critical_90():
    spec, params, init, theta = _setup()
    dirs = np.array([90.0])
    th = theta[None]
    return spec, params, init, th, dirs, surrogate.critical_push(th, dirs, params, init, spec)


def test_critical_push_is_the_margins_root_and_stays_under_the_limit(critical_90):
    spec, params, init, th, dirs, c = critical_90
    assert c.smooth[0] and abs(c.g[0] / c.dg_dv[0]) < 1e-6  # the bisection's root, to 1e-6 m/s
    ev = metric.evaluate(np.exp(th), dirs, PROBLEM)
    assert c.v[0] <= ev.limit[0, 0]
    assert abs(c.v[0] - ev.max_push[0, 0]) < 0.06  # the surrogate's v* is near the true metric's


@pytest.mark.slow
def test_critical_push_gradient_matches_central_differences(critical_90):
    """dv*/da2 by the implicit function theorem against central differences of the whole bisection (a3's
    gradient, and g's in a2 and v, are checked through the margin's in the default run)."""
    spec, params, init, th, dirs, c = critical_90
    h = 1e-3
    for j in (1,):
        d = np.zeros(6); d[j] = h
        vp = surrogate.critical_push(th + d, dirs, params, init, spec).v[0]
        vm = surrogate.critical_push(th - d, dirs, params, init, spec).v[0]
        fd = (vp - vm) / (2 * h)
        assert abs(c.grad[0, j] - fd) <= 0.05 * abs(fd) + 1e-6, (j, c.grad[0, j], fd)


@pytest.mark.slow  # the sweep's own test of the same search (test_sweep.py) runs by default
def test_batched_settings_equal_separate_runs():
    w = np.array([WEIGHT_SETS["tracking"], WEIGHT_SETS["paper"]], float)
    dirs = (0.0, 90.0)
    both = metric.evaluate(w, dirs, PROBLEM)
    for k in range(2):
        one = metric.evaluate(w[k:k + 1], dirs, PROBLEM)
        np.testing.assert_array_equal(both.max_push[k], one.max_push[0])
        np.testing.assert_allclose(both.limit[k], one.limit[0], rtol=1e-12)
    assert both.rollouts > 0


def test_critical_push_refuses_non_finite_theta():
    spec, params, init, _ = _setup()
    with pytest.raises(ConfigError, match="theta"):
        surrogate.critical_push(np.full((1, 6), np.nan), [0.0], params, init, spec)
