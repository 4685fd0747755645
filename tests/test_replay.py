"""`flexjax.replay` and `flexjax replay`: one sweep trial simulated in full, with the sweep's verdict
and the reason for it. The default run checks replays of the default sweep's rows against its
table (tests/test_sweep_default.py, which has that sweep at hand) and the bad-input refusals here;
the slow run adds a boundary against the sweep's trials, a failing reference and float32."""

import dataclasses
import json
import math

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np
import pytest

from flexjax import cli, recovery, search, sweep
from flexjax.exceptions import ConfigError
from flexjax.replay import replay

SPEC = sweep.SweepSpec(window_s=3.0)  # the default sweep's trials (Herdt size, hull), a shorter window
DIRECTION = 90.0
# m/s forward: well inside, the two sides of this window's boundary (bisection points of the
# default search), beyond the capture limit (~0.8 m/s)
PUSHES = (0.2, 0.403125, 0.4125, 1.2)


@pytest.fixture(scope="module")
def replays():
    return [replay(SPEC, "variable", DIRECTION, v) for v in PUSHES]


def assert_first_failure(r):
    """A not-recovered replay `r` that failed a sample names its first failed sample of the window,
    with reasons, and nothing in the window before it failed."""
    f, tr = r.failure, r.trajectory
    failed = np.asarray(recovery.sample_failed(tr.status, tr.cop_violation, tr.fallen))
    assert f is not None and f["reasons"] and r.push_index <= f["sample"] <= r.window_end_index
    assert failed[f["sample"]] and not failed[r.push_index:f["sample"]].any()


def assert_pushed_once(r, push_mps):
    """Before the push the pushed and the unpushed run of replay `r` are one run; the push is the
    velocity jump of size push_mps [m/s] at push_index. (The reference is the sweep's batched run,
    the pushed one a separate program: equal to rounding, 1e-9 m and m/s, far below the sweep's
    0.01 m/s push resolution.)"""
    i0 = r.push_index
    np.testing.assert_allclose(r.trajectory.com[:i0 + 1], r.reference.com[:i0 + 1], rtol=0, atol=1e-9)
    np.testing.assert_allclose(r.trajectory.com_vel[i0] - r.reference.com_vel[i0], r.dv_mps, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(r.dv_mps), push_mps, atol=1e-12)


def _trials_verdicts(spec, method, direction, pushes):
    """The sweep's own trials (`search.recovery_times`: early exit, slots) for the same pushes."""
    cfg = spec.config(method)
    return search.recovery_times([direction] * len(pushes), pushes, spec.params(), cfg, spec.init(cfg),
                                criteria=spec.criteria())


@pytest.mark.slow
def test_replay_gives_the_sweep_trials_verdict_and_its_reason(replays):
    """Verdicts and recovery times equal the sweep's trials' on both sides of the boundary; the
    recovered pushes end within the tolerance with no failed sample; a failed push names its first
    failed sample of the window, and nothing before it in the window failed."""
    rec, rt = _trials_verdicts(SPEC, "variable", DIRECTION, PUSHES)
    assert list(rec) == [True, True, False, False]
    for r, ok, t in zip(replays, rec, rt):
        assert r.recovered == bool(ok) and r.reference_ok and r.window_complete and r.reference_failure is None
        if ok:
            assert r.recovery_time_s == pytest.approx(float(t), abs=1e-9)
            assert r.failure is None and r.deviation_mps[r.window_end_index] <= SPEC.tol_mps
    assert replays[1].recovery_time_s > 1.0  # a real recovery, not a push that never left the tolerance
    for r in replays[2:]:
        assert_first_failure(r)
    assert replays[0].summary()["push_over_capture_limit"] < 1 < replays[-1].summary()["push_over_capture_limit"]
    assert_pushed_once(replays[1], PUSHES[1])


@pytest.mark.slow
def test_replay_of_a_failing_reference_recovers_nothing_and_says_why(tmp_path, capsys):
    """The coincident double support falls sideways from standing (README) before the push step:
    nothing is pushed, nothing counts as recovered, and the reference's failure is named."""
    spec = sweep.SweepSpec(window_s=3.0, ds_form="coincide")
    r = replay(spec, "fixed", DIRECTION, 0.2)
    K = len(r.trajectory.t)
    assert not r.recovered and not r.reference_ok and math.isinf(r.recovery_time_s)
    assert r.push_index == K and math.isnan(r.capture_limit_mps)
    assert r.reference_failure is not None and "fell" in r.reference_failure["reasons"]
    s = r.summary()
    assert s["push_index"] is None and s["capture_limit_mps"] is None
    assert cli.main(["replay", "--method", "fixed", "--direction", "90", "--push", "0.2", "--window", "3",
                     "--ds-form", "coincide", "--out", str(tmp_path / "c")]) == 0
    assert "never reached the push step" in capsys.readouterr().out
    meta = json.loads((tmp_path / "c" / "replay.json").read_text(),
                      parse_constant=lambda c: pytest.fail(f"non-standard JSON constant {c}"))
    assert meta["push_index"] is None and meta["recovery_time_s"] == "inf"  # a string, not the non-standard Infinity


@pytest.mark.slow
def test_replay_float32_gives_the_sweep_trials_verdict():
    """A float32 sweep's trial (params cast as the sweep casts them) in a 64-bit process: a float32
    trajectory with the sweep's trials' verdict and recovery time, for a push it recovers from and
    one beyond the capture limit that it does not (recovery time inf in both)."""
    spec = sweep.SweepSpec(window_s=3.0, dtype="float32")
    pushes = (0.2, 1.2)
    rec, rt = _trials_verdicts(spec, "variable", DIRECTION, pushes)
    assert list(rec) == [True, False], rec
    for v, ok, t in zip(pushes, rec, rt):
        r = replay(spec, "variable", DIRECTION, v)
        assert r.trajectory.com.dtype == np.float32 and r.recovered == bool(ok)
        if ok:
            assert r.recovery_time_s == pytest.approx(float(t), abs=1e-6)
        else:
            assert math.isinf(r.recovery_time_s) and math.isinf(float(t)), (r.recovery_time_s, t)


@pytest.mark.parametrize("argv, message", [
    (["--push", "-0.1"], "finite --push >= 0"),
    (["--push", "0.2", "--direction", "nan"], "finite --direction"),
    (["--push", "0.2", "--window", "0"], "window_s"),
    (["--push", "0.2", "--size", "paper", "--backend", "ipm", "--unroll", "2"], "riccati backend only"),
    (["--push", "0.2", "--weights", "no_such_file.json"], "neither"),
    (["--push", "0.2", "--weights", "ZEROS"], "weights a4, a5, a6 must be positive"),
])
def test_replay_cli_refuses_bad_options_before_simulating(tmp_path, capsys, argv, message):
    if "ZEROS" in argv:  # weights the spec accepts (>= 0) but the MPC refuses (a4..a6 > 0: strictly convex QP)
        (tmp_path / "w.json").write_text(json.dumps({"weights": [0.01, 1.0, 0.001, 0.0, 0.0, 0.0]}))
        argv = [str(tmp_path / "w.json") if x == "ZEROS" else x for x in argv]
    argv = ["replay", "--direction", "90", *argv] if "--direction" not in argv else ["replay", *argv]
    assert cli.main([*argv, "--out", str(tmp_path / "x")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_replay_refuses_bad_arguments():
    with pytest.raises(ConfigError, match="method"):
        replay(SPEC, "slow", 90.0, 0.2)
    with pytest.raises(ConfigError, match="finite"):
        replay(SPEC, "variable", 90.0, float("inf"))


def test_a_push_inside_the_step(tmp_path):
    """`push_at_s` 0.3 s into the 0.5 s step (Herdt size: sample 3 of 5, single support): the sweep
    tables it, no row beats the capturability limit, which is that of the state 0.3 s into the
    step (`capture.capture_limit` with t_elapsed, from the reference run's state there), and a
    replay of a row's maximum push is pushed once, at that sample, and recovers."""
    from flexjax import capture

    spec = sweep.SweepSpec(directions_deg=(0.0, 90.0), methods=("variable",), window_s=3.0, resolution_mps=0.05,
                           push_at_s=0.3)
    rows = sweep.run_sweep(spec, str(tmp_path), progress=False)
    assert len(rows) == 2 and all(r["push_at_s"] == 0.3 for r in rows)
    for r in rows:
        assert 0 < r["max_push_mps"] <= r["timing_limit_mps"] <= r["capture_limit_mps"] + 1e-12, r
    r = next(r for r in rows if r["method"] == "variable" and r["direction_deg"] == 90.0)
    rp = replay(spec, "variable", 90.0, r["max_push_mps"])
    i0, ref = rp.push_index, rp.reference
    assert (int(ref.step_index[i0]), int(ref.k[i0])) == (4, 3) and rp.recovered
    assert_pushed_once(rp, r["max_push_mps"])
    s, o = ref.stance[i0], ref.other[i0]
    params = capture.sampled(spec.params(), spec.config("variable").T)
    limit = capture.capture_limit(np.array([90.0]), ref.capture_point[i0] - s, o - s, 1.0 if o[1] >= s[1] else -1.0,
                                  params, 0.3)[0]
    np.testing.assert_allclose(r["capture_limit_mps"], limit, rtol=1e-9)  # the batched reference: rounding
    assert np.isclose(rp.capture_limit_mps, limit, rtol=1e-9)
    start = sweep.run_sweep(dataclasses.replace(spec, push_at_s=0.0, directions_deg=(90.0,)),
                            str(tmp_path / "start"), progress=False)[0]
    assert start["capture_limit_mps"] != r["capture_limit_mps"]  # the elapsed time reaches the limit
