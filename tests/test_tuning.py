"""Weight tuning: the surrogate's gradients against finite differences, the batched true metric
against separate runs, and a tiny tuning run (its outputs, its improvement, its resume)."""

from __future__ import annotations

import csv
import json
import os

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


def test_bad_tuning_input_is_refused_before_any_work():
    with pytest.raises(ConfigError, match="also"):
        tune.TuneSpec(train_deg=(0.0, 90.0), heldout_deg=(90.0,))
    with pytest.raises(ConfigError, match="tuned"):
        tune.TuneSpec(tuned=(7,))
    with pytest.raises(ConfigError, match="start"):
        tune.TuneSpec(start=(1.0, -1.0, 1.0, 1.0, 1.0, 1.0))
    with pytest.raises(ConfigError, match="method"):
        metric.Problem(method="guess")
    with pytest.raises(ConfigError, match="differ"):
        tune.TuneSpec(problem=PROBLEM, heldout_push_at_s=(0.0, 0.2))
    with pytest.raises(ConfigError, match="whole number"):
        tune.TuneSpec(problem=PROBLEM, heldout_push_at_s=(0.15,))  # T = 0.1 s
    with pytest.raises(ConfigError, match="before the nominal step"):
        tune.TuneSpec(problem=PROBLEM, heldout_push_at_s=(0.5,))  # the 0.5 s step is over
    with pytest.raises(ConfigError, match="start of a step"):
        tune.TuneSpec(problem=metric.Problem(size="herdt", push_at_s=0.2))
    with pytest.raises(ConfigError, match="theta"):
        spec, params, init, theta = _setup()
        surrogate.critical_push(np.full((1, 6), np.nan), [0.0], params, init, spec)


TINY = tune.TuneSpec(problem=PROBLEM, train_deg=(90.0,), heldout_deg=(45.0,), heldout_push_at_s=(0.2,), steps=2,
                     eval_every=2, baselines=("random",), popsize=4)


def test_tiny_tuning_run_improves_writes_its_outputs_and_resumes(tmp_path, monkeypatch):
    out = str(tmp_path / "run")
    s = tune.tune(TINY, out, progress=False)
    for name in ("params.json", "curves.csv", "curves.png", "polar.png", "summary.json", "checkpoint.json"):
        assert os.path.getsize(os.path.join(out, name)) > 0
    train = json.load(open(os.path.join(out, "checkpoint.json")))["gradient"]["train"]
    assert max(t[2] for t in train) > train[0][2]  # the surrogate objective rose
    with open(os.path.join(out, "params.json")) as f:
        w = json.load(f)["weights"]
    assert len(w) == 6 and all(x > 0 for x in w)
    from flexjax import cli

    assert cli._weights(type("A", (), {"weights": os.path.join(out, "params.json")})()) == tuple(w)
    rows = list(csv.DictReader(open(os.path.join(out, "curves.csv"))))
    assert {r["tuner"] for r in rows} == {"gradient", "random"}
    assert all(0 < float(r["heldout_mean_fraction_of_limit"]) <= 1.0 + 1e-9 for r in rows)
    for n, r in s["settings"].items():
        assert r["heldout"]["above_own_limit"] == 0 and r["train"]["above_own_limit"] == 0, n
        # the held-out phase, in the training and the held-out direction, under each run's own limit
        ph = r["phases"]["0.2"]
        assert len(ph["max_push_mps"]) == 2 and ph["above_own_limit"] == 0 and ph["mean_fraction_of_limit"] > 0, n
    assert s["heldout_phases"]["directions_deg"] == [90.0, 45.0]
    assert s["settings"]["start"]["phases"]["0.2"]["mean_fraction_of_limit"] <= 1.0 + 1e-9
    assert TINY.phase_problem(0.2).sweep.push_at_s == 0.2  # the phase's metric is the sweep's with --push-at
    budget = s["tuners"]["gradient"]["rollouts"]
    assert s["tuners"]["random"]["rollouts"] >= budget
    assert {w["v_ref_mps"] for w in s["walking"]["gradient"]} == {0.2, 0.4, 0.6}

    # interrupted in its second gradient iteration, then started again: the same result
    out2 = str(tmp_path / "resumed")
    real, calls = surrogate.critical_push, []

    def flaky(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(surrogate, "critical_push", flaky)
    with pytest.raises(KeyboardInterrupt):
        tune.tune(TINY, out2, progress=False)
    monkeypatch.setattr(surrogate, "critical_push", real)
    s2 = tune.tune(TINY, out2, progress=False)
    assert s2["settings"] == s["settings"]
    assert json.load(open(os.path.join(out2, "params.json"))) == json.load(open(os.path.join(out, "params.json")))
