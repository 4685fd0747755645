"""The main job's default sweep (`flexjax sweep` with no options: 19 directions, both methods, Herdt
size, 0.01 m/s), run once: no method is reported to recover from a push above the capturability
limit, and the files it writes hold the table it returns. In its own module so that pytest-xdist
(`--dist loadfile`) runs it beside tests/test_sweep.py, not after it."""

import jax

jax.config.update("jax_enable_x64", True)

import csv
import json
import os

import pytest

from flexjax.sweep import SweepSpec, run_sweep


@pytest.fixture(scope="module")
def default_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    rows = run_sweep(SweepSpec(), str(out), progress=False)
    return rows, out


def test_default_sweep_never_beats_the_capturability_limit(default_sweep):
    rows, _ = default_sweep
    assert len(rows) == 2 * 19
    for r in rows:
        assert r["reference_ok"]
        assert not r["saturated"]
        assert r["max_push_mps"] <= r["capture_limit_mps"] + 1e-9, r
        assert r["max_push_mps"] > 0.0, r
        assert r["recovered_at_common"] and r["common_push_mps"] <= r["max_push_mps"], r  # Fig. 12c's push


def test_default_sweep_outputs(default_sweep):
    rows, out = default_sweep
    for f in ("sweep.csv", "sweep.json", "sweep_polar.png", "sweep_recovery_time.png"):
        assert os.path.getsize(os.path.join(out, f)) > 0
    with open(os.path.join(out, "sweep.csv")) as f:
        table = list(csv.DictReader(f))
    assert {"method", "direction_deg", "max_push_mps", "recovery_time_s", "capture_limit_mps"} <= set(table[0])
    assert len(table) == len(rows)
    for r, t in zip(rows, table):
        assert abs(float(t["max_push_mps"]) - r["max_push_mps"]) < 1e-5
    with open(os.path.join(out, "sweep.json")) as f:
        meta = json.load(f)
    assert meta["spec"]["directions_deg"] == list(SweepSpec().directions_deg) and meta["key"] == SweepSpec().key()
    assert meta["versions"]["jax_version"] == jax.__version__ and meta["devices"] and meta["platform"] == "cpu"
    # one uninterrupted process: the stored parts' compute time is part of its wall time
    assert 0 < meta["stored_compute_s"] <= meta["wall_time_s"]
