"""The tuners (`tuning.tune`): bad specs refused before any work, and a tiny tuning run (its outputs, its
improvement, its held-out push phase, its resume)."""

from __future__ import annotations

import csv
import json
import os

import pytest

from flexjax.exceptions import ConfigError
from tuning import metric, surrogate, tune

# the sweep's fixed timing at a coarser resolution and a 3 s recovery window (shorter trials)
PROBLEM = metric.Problem(size="herdt", method="fixed", resolution_mps=0.05, window_s=3.0)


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
