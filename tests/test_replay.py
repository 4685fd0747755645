"""`flexjax.replay` and `flexjax replay`: one sweep trial simulated in full, with the sweep's verdict
and the reason for it."""

import json
import math

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np
import pytest

from flexjax import cli, recovery, sweep
from flexjax.exceptions import ConfigError
from flexjax.replay import replay
from test_cli import assert_obeys_lip

SPEC = sweep.SweepSpec(window_s=3.0)  # the default sweep's trials (Herdt size, hull), a shorter window
DIRECTION = 90.0
PUSHES = (0.2, 1.2)  # m/s forward: recovered; beyond the capture limit (~0.8 m/s)


@pytest.fixture(scope="module")
def replays():
    return [replay(SPEC, "variable", DIRECTION, v) for v in PUSHES]


def test_replay_gives_the_sweep_trials_verdict_and_its_reason(replays):
    """The verdicts and recovery times are those of the sweep's own trials (`sweep.recovery_times`:
    early exit, slots), the recovered push is within the tolerance at the window's end with no
    failed sample, and the push beyond the capturability limit fails at a stated first sample."""
    cfg = SPEC.config("variable")
    rec, rt = sweep.recovery_times([DIRECTION] * len(PUSHES), PUSHES, SPEC.params(), cfg, SPEC.init(cfg),
                                   criteria=SPEC.criteria())
    assert list(rec) == [True, False]
    for r, ok, t in zip(replays, rec, rt):
        assert r.recovered == bool(ok)
        assert r.recovery_time_s == pytest.approx(float(t), abs=1e-9) if ok else math.isinf(r.recovery_time_s)
        assert r.reference_ok
    small, big = replays
    assert small.capture_limit_mps == big.capture_limit_mps  # one reference state at the push
    assert PUSHES[0] < small.capture_limit_mps < PUSHES[1]
    assert small.failure is None and small.deviation_mps[small.window_end_index] <= SPEC.tol_mps
    assert small.summary()["push_over_capture_limit"] < 1 < big.summary()["push_over_capture_limit"]
    f = big.failure
    assert f is not None and f["reasons"] and small.push_index <= f["sample"] <= big.window_end_index
    tr = big.trajectory
    failed = np.asarray(recovery.sample_failed(tr.status, tr.cop_violation, tr.fallen))
    assert failed[f["sample"]] and not failed[big.push_index:f["sample"]].any()
    # before the push the two runs are the same run
    i0 = small.push_index
    np.testing.assert_array_equal(small.trajectory.com[:i0], small.reference.com[:i0])
    np.testing.assert_allclose(small.trajectory.com_vel[i0] - small.reference.com_vel[i0],
                               small.dv_mps, atol=1e-12)


def test_replay_cli_writes_its_files(tmp_path, replays):
    out = tmp_path / "rp"
    assert cli.main(["replay", "--direction", str(DIRECTION), "--push", str(PUSHES[0]), "--window", "3",
                     "--out", str(out)]) == 0
    meta = json.loads((out / "replay.json").read_text())
    small = replays[0]
    assert meta["recovered"] and meta["failure"] is None
    assert meta["recovery_time_s"] == pytest.approx(small.recovery_time_s, abs=1e-12)
    assert meta["capture_limit_mps"] == pytest.approx(small.capture_limit_mps, abs=1e-12)
    assert meta["spec"]["window_s"] == 3.0 and meta["method"] == "variable"
    omega = math.sqrt(float(SPEC.params().omega2))
    d, ref = np.load(out / "trajectory.npz"), np.load(out / "reference.npz")
    assert int(d["push_index"]) == small.push_index and int(ref["push_index"]) == -1
    assert_obeys_lip(d, omega, 0.1, meta["dv_mps"])
    assert_obeys_lip(ref, omega, 0.1, None)
    np.testing.assert_allclose(d["deviation_mps"], small.deviation_mps, atol=1e-12)
    for png in ("replay_velocity.png", "walk_xy.png", "walk_time.png"):
        assert (out / png).stat().st_size > 10_000


@pytest.mark.parametrize("argv, message", [
    (["--push", "-0.1"], "finite --push >= 0"),
    (["--push", "0.2", "--direction", "nan"], "finite --direction"),
    (["--push", "0.2", "--window", "0"], "window_s"),
    (["--push", "0.2", "--size", "paper", "--backend", "ipm", "--unroll", "2"], "riccati backend only"),
])
def test_replay_cli_refuses_bad_options_before_simulating(tmp_path, capsys, argv, message):
    argv = ["replay", "--direction", "90", *argv] if "--direction" not in argv else ["replay", *argv]
    assert cli.main([*argv, "--out", str(tmp_path / "x")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_replay_refuses_bad_arguments():
    with pytest.raises(ConfigError, match="method"):
        replay(SPEC, "slow", 90.0, 0.2)
    with pytest.raises(ConfigError, match="finite"):
        replay(SPEC, "variable", 90.0, float("inf"))
