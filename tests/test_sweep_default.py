"""The sweep with its default settings (both methods, Herdt size, 0.01 m/s) in three of its 19
directions, run once: no method is reported to recover from a push above the capturability limit,
the files it writes hold the table it returns, and `flexjax replay` of its rows gives its verdicts.
The slow run sweeps all 19 directions (`flexjax sweep` with no options). In its own module so that
pytest-xdist (`--dist loadfile`) runs it beside tests/test_sweep.py, not after it."""

import jax

jax.config.update("jax_enable_x64", True)

import csv
import dataclasses
import json
import math
import os

import numpy as np
import pytest

from flexjax import cli
from flexjax.replay import replay
from flexjax.sweep import SweepSpec, run_sweep
from conftest import assert_png
from test_cli import C0, C1, C2, assert_obeys_lip
from test_replay import assert_first_failure, assert_pushed_once


# the default sweep in three directions: sideways (-y), forward and sideways (+y). Its variable
# timing search is the README example's `max_recoverable_push` (the same compiled programs)
SPEC = SweepSpec(directions_deg=(0.0, 90.0, 180.0))


@pytest.fixture(scope="module")
def default_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    rows = run_sweep(SPEC, str(out), progress=False)
    return rows, out


def assert_never_beats_the_capturability_limit(rows):
    """Rows of a sweep at the default settings (both methods, forward among the directions): every
    maximum push is positive and at most the capture limit and the limit of its own step timing."""
    fixed = {r["direction_deg"]: r for r in rows if r["method"] == "fixed"}
    assert fixed[90.0]["timing_limit_mps"] < 0.7 * fixed[90.0]["capture_limit_mps"]  # forward, where step time matters
    for r in rows:
        assert r["reference_ok"]
        assert not r["saturated"]
        assert r["max_push_mps"] <= r["capture_limit_mps"] + 1e-9, r
        # and no method beats the limit of its own step timing: fixed timing steps every t_step, never sooner
        assert r["max_push_mps"] <= r["timing_limit_mps"] + 1e-9, r
        assert r["fraction_of_timing_limit"] == pytest.approx(r["max_push_mps"] / r["timing_limit_mps"]), r
        if r["method"] == "variable":
            assert r["timing_limit_mps"] == r["capture_limit_mps"], r
        else:
            assert r["timing_limit_mps"] <= r["capture_limit_mps"] + 1e-12, r
        assert r["max_push_mps"] > 0.0, r
        assert r["recovered_at_common"] and r["common_push_mps"] <= r["max_push_mps"], r  # Fig. 12c's push


def test_default_sweep_never_beats_the_capturability_limit(default_sweep):
    rows, _ = default_sweep
    assert len(rows) == 2 * 3
    assert_never_beats_the_capturability_limit(rows)


@pytest.mark.slow
def test_default_sweep_in_all_directions_never_beats_the_capturability_limit(tmp_path):
    """`flexjax sweep` with no options: 19 directions, both methods (~110 s on the 2-core machine)."""
    rows = run_sweep(SweepSpec(), str(tmp_path), progress=False)
    assert len(rows) == 2 * 19
    assert_never_beats_the_capturability_limit(rows)


def _polar_area(rows, method):
    """The recoverable area [m^2/s^2] of one method's rows: the trapezoid rule in the direction of
    the sector areas v^2 / 2 (an independent reading of sweep.json's recoverable_area_m2ps2)."""
    rs = sorted((r for r in rows if r["method"] == method), key=lambda r: r["direction_deg"])
    th, v = np.deg2rad([r["direction_deg"] for r in rs]), np.array([r["max_push_mps"] for r in rs])
    return float(np.sum(0.5 * (0.5 * v[1:] ** 2 + 0.5 * v[:-1] ** 2) * np.diff(th)))


def test_default_sweep_outputs(default_sweep):
    """sweep.csv holds the returned rows (every column in the rows' order, one line per method and
    direction, each value as written to 6 significant digits); sweep.json the spec, its key, this
    process's timing, the environment and the recoverable areas of the rows; the plots are whole
    PNGs of the figures' size (7 x 5 and 7 x 4 in at 110 dpi) showing both methods' lines."""
    rows, out = default_sweep
    spec = SPEC
    for f in ("sweep.csv", "sweep.json", "sweep_polar.png", "sweep_recovery_time.png"):
        assert os.path.getsize(os.path.join(out, f)) > 0
    assert {(r["method"], r["direction_deg"]) for r in rows} == {(m, float(d)) for m in spec.methods
                                                                   for d in spec.directions_deg}
    with open(os.path.join(out, "sweep.csv"), newline="") as f:
        reader = csv.DictReader(f)
        table = list(reader)
    assert {"method", "direction_deg", "max_push_mps", "recovery_time_s", "capture_limit_mps"} <= set(table[0])
    assert reader.fieldnames == list(rows[0]), reader.fieldnames
    assert len(table) == len(rows)
    for r, t in zip(rows, table):
        assert abs(float(t["max_push_mps"]) - r["max_push_mps"]) < 1e-5
        assert t == {k: f"{v:.6g}" if isinstance(v, float) else str(v) for k, v in r.items()}, (r, t)
    with open(os.path.join(out, "sweep.json")) as f:
        meta = json.load(f)
    assert meta["spec"]["directions_deg"] == list(spec.directions_deg) and meta["key"] == spec.key()
    assert meta["versions"]["jax_version"] == jax.__version__ and meta["devices"] and meta["platform"] == "cpu"
    # one uninterrupted process: the stored parts' compute time is part of its wall time
    assert 0 < meta["stored_compute_s"] <= meta["wall_time_s"]
    assert set(meta) == {"spec", "key", "wall_time_s", "stored_compute_s", "processes", "versions", "host", "devices",
                         "platform", "recoverable_area_m2ps2", "plots", "area_ratio_variable_over_fixed"}, sorted(meta)
    assert meta["spec"] == json.loads(json.dumps(dataclasses.asdict(spec), default=str))
    assert meta["processes"] == 1 and meta["plots"] == ["sweep_polar.png", "sweep_recovery_time.png"]
    assert {"jax_version", "numpy_version", "python"} <= set(meta["versions"])
    assert all(isinstance(d, str) and d for d in meta["devices"])
    host = meta["host"]
    assert set(host) == {"host_platform", "host_cpu_count", "host_node"} and host["host_cpu_count"] >= 1, host
    area = meta["recoverable_area_m2ps2"]
    assert set(area) == set(spec.methods)
    for m in spec.methods:
        assert area[m] > 0 and area[m] == pytest.approx(_polar_area(rows, m), rel=1e-12), (m, area)
    assert meta["area_ratio_variable_over_fixed"] == pytest.approx(area["variable"] / area["fixed"], rel=1e-12)
    # fixed, then variable (sorted): matplotlib's first two colours; the capture limit black. Where the
    # two methods' values coincide variable's line is drawn over fixed's, so fixed's shows in fewer
    # pixels (measured: 187 and 83, against 698 and 2463 for variable's)
    polar, times = os.path.join(out, "sweep_polar.png"), os.path.join(out, "sweep_recovery_time.png")
    assert_png(polar, (770, 550), {"variable": C1, "limit": (0, 0, 0)})
    assert_png(times, (770, 440), {"variable": C1})
    for png, size in ((polar, (770, 550)), (times, (770, 440))):
        assert_png(png, size, {"fixed": C0}, min_pixels=50)


def _interval_rows(rows):
    """Two rows of one method (one compiled replay) whose recoverable sets are intervals, so the
    push one bisection step (0.009375 m/s at the defaults) above each maximum was simulated by the
    search and failed."""
    pick = {("fixed", 90.0), ("fixed", 0.0)}
    out = [r for r in rows if (r["method"], r["direction_deg"]) in pick]
    assert len(out) == 2 and not any(r["recovers_above_max"] for r in out)
    return out


def test_replay_gives_the_sweeps_verdicts(default_sweep):
    """`replay` of a row's maximum push is recovered in the row's recovery time, from the row's
    capture limit; one bisection step above it is not, and the replay names the failed sample or
    the velocity left outside the tolerance. The full runs obey the exact LIP."""
    rows, _ = default_sweep
    spec = SPEC
    for r in _interval_rows(rows):
        at = replay(spec, r["method"], r["direction_deg"], r["max_push_mps"])
        assert at.recovered and at.failure is None and at.reference_ok, r
        assert at.recovery_time_s == pytest.approx(r["recovery_time_s"], abs=1e-9), r
        assert at.capture_limit_mps == pytest.approx(r["capture_limit_mps"], rel=1e-9), r
        assert at.timing_limit_mps == pytest.approx(r["timing_limit_mps"], rel=1e-9), r
        assert at.deviation_mps[at.window_end_index] <= spec.tol_mps
        above = replay(spec, r["method"], r["direction_deg"], r["max_push_mps"] + 0.009375)
        assert not above.recovered and math.isinf(above.recovery_time_s) and above.reference_ok, r
        if above.failure is None:  # up all window long: then the velocity is what fails
            assert above.deviation_mps[above.window_end_index] > spec.tol_mps
        else:
            assert_first_failure(above)
        assert_pushed_once(at, r["max_push_mps"])


def test_replay_cli_writes_its_files(default_sweep, tmp_path):
    """`flexjax replay` of a row's maximum: replay.json holds the verdict (the row's), the spec and
    the summary's fields, consistent with trajectory.npz (its deviation at the window's end, the push
    time); trajectory.npz and reference.npz obey the exact LIP, with the push in the first only; the
    plots are whole PNGs of the figures' size showing their lines (pushed velocity blue, tolerance
    red; CoM blue and CoP red; the colour cycle's first three)."""
    rows, _ = default_sweep
    r = _interval_rows(rows)[0]
    out = tmp_path / "rp"
    assert cli.main(["replay", "--method", r["method"], "--direction", str(r["direction_deg"]),
                     "--push", repr(r["max_push_mps"]), "--out", str(out)]) == 0
    meta = json.loads((out / "replay.json").read_text())
    assert meta["recovered"] and meta["failure"] is None and meta["method"] == r["method"]
    assert meta["recovery_time_s"] == pytest.approx(r["recovery_time_s"], abs=1e-9)
    assert meta["capture_limit_mps"] == pytest.approx(r["capture_limit_mps"], rel=1e-9)
    assert meta["spec"]["window_s"] == 6.0 and meta["spec"]["directions_deg"] == [r["direction_deg"]]
    omega = math.sqrt(float(SPEC.params().omega2))
    d, ref = np.load(out / "trajectory.npz"), np.load(out / "reference.npz")
    assert int(d["push_index"]) == meta["push_index"] > 0 and int(ref["push_index"]) == -1
    assert_obeys_lip(d, omega, 0.1, meta["dv_mps"])
    assert_obeys_lip(ref, omega, 0.1, None)
    assert d["deviation_mps"].shape == d["t_s"].shape
    assert set(meta) == {"spec", "method", "direction_deg", "push_mps", "dv_mps", "recovered", "recovery_time_s",
                         "reference_ok", "window_complete", "failure", "reference_failure", "push_index",
                         "push_time_s", "window_end_index", "window_end_time_s", "deviation_at_window_end_mps",
                         "capture_limit_mps", "timing_limit_mps", "push_over_capture_limit"}, sorted(meta)
    assert meta["reference_ok"] and meta["window_complete"] and meta["reference_failure"] is None
    assert meta["push_mps"] == r["max_push_mps"] and np.linalg.norm(meta["dv_mps"]) == pytest.approx(r["max_push_mps"])
    assert meta["push_time_s"] == pytest.approx(0.1 * meta["push_index"])
    j = meta["window_end_index"]
    assert meta["push_index"] < j < len(d["t_s"]) and meta["window_end_time_s"] == pytest.approx(0.1 * j)
    assert meta["deviation_at_window_end_mps"] == pytest.approx(float(d["deviation_mps"][j]), rel=1e-12)
    assert meta["deviation_at_window_end_mps"] <= meta["spec"]["tol_mps"]
    assert meta["push_over_capture_limit"] == pytest.approx(r["max_push_mps"] / r["capture_limit_mps"], rel=1e-9)
    for png in ("replay_velocity.png", "walk_xy.png", "walk_time.png"):
        assert (out / png).stat().st_size > 10_000
    assert_png(out / "replay_velocity.png", (990, 880), {"pushed": (0, 0, 255), "tolerance": (255, 0, 0)})
    assert_png(out / "walk_xy.png", (1100, 440), {"CoM": (0, 0, 255), "CoP": (255, 0, 0)})
    assert_png(out / "walk_time.png", (990, 880), {"C0": C0, "C1": C1, "C2": C2})
