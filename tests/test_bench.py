"""The benchmarks (`flexjax bench qp`, `flexjax bench trials`): a tiny run writes JSON with every
field the report needs, values of the documented types that agree with each other and with the
reference solvers, and the command lines refuse bad settings before any work."""

from __future__ import annotations

import datetime
import json

import pytest

from flexjax import bench
from flexjax.files import json_safe


def assert_run_record(data, before, after):
    """The run's record of a benchmark's JSON: started and finished ISO-8601 UTC times within
    [before, after] (finished not before started), a positive wall time no longer than that span,
    and the device description with its devices, versions and the x64 flag."""
    t0, t1 = (datetime.datetime.fromisoformat(data[k]) for k in ("started", "finished"))
    assert t0.utcoffset() == datetime.timedelta(0) == t1.utcoffset(), (t0, t1)
    span = (after - before).total_seconds()
    assert before.replace(microsecond=0) <= t0 <= t1 <= after, (before, t0, t1, after)
    assert isinstance(data["wall_time_s"], float) and 0 < data["wall_time_s"] <= span + 1.0, (data["wall_time_s"], span)
    dev = data["device"]
    assert dev["devices"] and all(isinstance(d, str) and d for d in dev["devices"]), dev
    assert dev["device_count"] == len(dev["devices"]) and dev["x64_enabled"] is True, dev
    for key in ("platform", "default_backend", "jax_version", "numpy_version", "python"):
        assert isinstance(dev[key], str) and dev[key], (key, dev)


@pytest.mark.slow  # ~100-170 s on the 2-core CPU; the CLI tests below run in the default suite
def test_bench_qp_quick_writes_json(tmp_path):
    out = tmp_path / "sub" / "bench.json"
    before = datetime.datetime.now(datetime.timezone.utc)
    result = bench.bench_qp(str(out), quick=True, repeats=2, verbose=False)
    after = datetime.datetime.now(datetime.timezone.utc)
    data = json.loads(out.read_text())
    assert data == json.loads(json.dumps(json_safe(result)))
    for key in ("benchmark", "started", "finished", "wall_time_s", "device", "settings", "results"):
        assert key in data, key
    dev = data["device"]
    for key in ("devices", "platform", "default_backend", "jax_version", "x64_enabled"):
        assert key in dev, key
    assert dev["devices"] and dev["x64_enabled"]
    assert data["benchmark"] == "flexjax qp"
    assert_run_record(data, before, after)
    s = data["settings"]  # quick: herdt only, batches (1, 8), 3 repeats, float64 (overriding repeats=2)
    assert (s["sizes"], s["batches"], s["repeats"], s["dtypes"], s["quick"]) == (["herdt"], [1, 8], 3, ["float64"],
                                                                                 True), s
    assert list(s["solver_configs"]) == s["backends"] and {"ipm", "riccati", "osqp"} <= set(s["backends"]), s
    (res,) = data["results"]
    assert res["size"] == "herdt" and (res["n"], res["m"]) == (40, 144)
    for name in ("proxqp", "osqp", "daqp", "quadprog"):
        ref = res["reference"][name]
        assert "error" not in ref, (name, ref)  # every reference solver is a test dependency
        assert ref["median_s"] > 0 and ref["max_abs_dz"] is not None, (name, ref)
        if name != "osqp":  # OSQP (ADMM, even at eps 1e-9 with polishing) is ~5e-2 off on these QPs
            assert ref["max_abs_dz"] < 1e-4, (name, ref)
    assert set(res["dtypes"]["float64"]) == {"ipm", "riccati", "osqp"}
    for backend in ("ipm", "riccati", "osqp"):
        entry = res["dtypes"]["float64"][backend]
        assert entry["single"]["median_s"] > 0 and entry["single"]["compile_s"] >= 0
        acc = entry["accuracy"]
        assert acc["n_problems"] == 4 and acc["max_abs_dz"] is not None
        assert set(acc["statuses"]) == {"SOLVED", "MAX_ITERATIONS", "PRIMAL_INFEASIBLE", "BAD_INPUT"}
        batches = {b["batch"]: b for b in entry["batched"]}
        assert set(batches) == {1, 8}
        for b in batches.values():
            assert b["solves_per_s"] > 0 and b["median_s"] > 0, b
            assert b["accuracy"]["n_compared"] == b["batch"] and b["accuracy"]["max_rel_dz"] is not None, b
            if backend != "osqp":  # the interior-point backends solve every batched instance to the reference
                assert b["accuracy"]["max_rel_dz"] < 1e-6 and b["accuracy"]["n_rel_above_1e-4"] == 0, b
    for backend in ("ipm", "riccati"):  # the interior-point backends solve to the reference
        acc = res["dtypes"]["float64"][backend]["accuracy"]
        assert acc["max_abs_dz"] < 1e-6 and acc["statuses"]["SOLVED"] == 4, (backend, acc)
    loop = data["closed_loop"]  # warm and cold closed loops: timed, solved, the same trajectory
    for key in ("cold", "warm"):
        assert loop[key]["median_s"] > 0 and loop[key]["statuses"]["SOLVED"] == loop["n_samples"], loop
    assert loop["warm_over_cold"] > 0 and loop["max_abs_dcom"] < 1e-6, loop
    (grads,) = data["gradients"]  # gradients through plan in the weights: timed, finite, equal across backends
    assert grads["size"] == "herdt" and grads["batch"] == 4 and set(grads["backends"]) == {"ipm", "riccati"}
    for backend, entry in grads["backends"].items():
        assert entry["value_s"] > 0 and entry["value_and_grad_s"] > 0 and entry["all_finite"], (backend, entry)
        assert entry["statuses"]["SOLVED"] == 4, (backend, entry)
    assert grads["backends"]["riccati"]["max_rel_dgrad_vs_ipm"] < 1e-6, grads


def test_bench_refuses_a_bad_gradient_batch(tmp_path):
    """A gradient batch that is not a positive integer is refused before anything runs."""
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="grad_batch must be a positive integer"):
            bench.bench_qp(str(tmp_path / "b.json"), grad_batch=bad, verbose=False)
        with pytest.raises(ValueError, match="batch must be a positive integer"):
            bench.bench_gradients("herdt", batch=bad)
    assert not (tmp_path / "b.json").exists()


def test_bench_refuses_bad_batches_and_repeats_through_the_cli(tmp_path, capsys):
    """A batch or repeat count below 1, a bad gradient batch: a clean `flexjax: error:` (exit 2) before
    any work, not a traceback, a division by zero after the single solves (batch 0) or NaN in the file (repeats 0)."""
    from flexjax import cli

    out = tmp_path / "b.json"
    base = ["bench", "qp", "--out", str(out), "--sizes", "herdt", "--backends", "ipm", "--dtypes", "float64"]
    for bad, message in ((("--batches", "1", "0"), "every batch must be a positive integer"),
                         (("--batches", "-2"), "every batch must be a positive integer"),
                         (("--repeats", "0"), "repeats must be a positive integer"),
                         (("--grad-batch", "0"), "grad_batch must be a positive integer")):
        assert cli.main([*base, *bad]) == 2
        err = capsys.readouterr().err
        assert message in err and "Traceback" not in err, err
    assert not out.exists()


def test_bench_main_bench_cli(tmp_path, monkeypatch):
    """`main_bench` (`python -m flexjax.bench`) passes the parsed command line to bench_qp (stubbed
    here): the output path, the quick flag, sizes and batches as tuples."""
    seen = {}
    monkeypatch.setattr(bench, "bench_qp", lambda out, **kw: seen.update(kw, out=out) or {})
    assert bench.main_bench(["--out", str(tmp_path / "x.json"), "--quick", "--sizes", "herdt", "--batches", "1", "2"]) == 0
    assert seen["quick"] and seen["sizes"] == ("herdt",) and seen["batches"] == (1, 2)
    assert seen["out"] == str(tmp_path / "x.json")


def test_flexjax_bench_qp_takes_the_bench_options(tmp_path, monkeypatch):
    """`flexjax bench qp` (the README's commands) accepts every option of `python -m flexjax.bench`."""
    from flexjax import cli

    seen = {}
    monkeypatch.setattr(bench, "bench_qp", lambda out, **kw: seen.update(kw, out=out) or {})
    argv = ["bench", "qp", "--out", str(tmp_path / "b.json"), "--sizes", "paper", "--dtypes", "float32",
            "--backends", "ipm", "riccati", "--batches", "1", "1024", "--max-seconds", "5", "--repeats", "3"]
    assert cli.main(argv) == 0
    assert seen["sizes"] == ("paper",) and seen["dtypes"] == ("float32",) and seen["backends"] == ("ipm", "riccati")
    assert seen["batches"] == (1, 1024) and seen["max_seconds"] == 5.0 and seen["repeats"] == 3


def test_time_skip_extrapolates_only_from_a_call_that_did_work():
    """A GPU's batch-1 call (6 ms, latency-bound) says nothing about batch 1024: not skipped. A CPU's
    batch-4096 call of 8 s at 500 solves/s predicts 33 s for 16384: two such calls exceed 60 s."""
    assert bench.time_skip_reason(1, None, 0.0, 5.0) is None
    assert bench.time_skip_reason(1024, 171.0, 0.0058, 5.0) is None
    reason = bench.time_skip_reason(16384, 500.0, 8.2, 60.0)
    assert reason and reason.startswith("time: ~33 s per call")
    assert bench.time_skip_reason(16384, 500.0, 8.2, 120.0) is None


def test_bench_trials_writes_json(tmp_path):
    """`flexjax bench trials` (the command line) times closed-loop samples of a slot batch and writes
    one row per recursion and slot count, with the settings it ran and its run record; each row's
    rates follow from its segment time; the unpushed walks never fail."""
    from flexjax import cli

    out = tmp_path / "new" / "t.json"  # its folder is made
    argv = ["bench", "trials", "--out", str(out), "--size", "herdt", "--recursions", "sequential",
            "--slots", "3", "--segment", "2", "--repeats", "1"]
    before = datetime.datetime.now(datetime.timezone.utc)
    assert cli.main(argv) == 0
    after = datetime.datetime.now(datetime.timezone.utc)
    data = json.loads(out.read_text())
    assert data["benchmark"] == "trials" and data["device"]["devices"] and "finished" in data
    assert set(data) == {"benchmark", "started", "finished", "wall_time_s", "device", "settings",
                         "results"}, sorted(data)
    assert_run_record(data, before, after)
    assert data["settings"] == {"size": "herdt", "recursions": ["sequential"], "slots": [3], "segment": 2, "repeats": 1,
                                "timing": "variable", "dtype": "float64"}, data["settings"]
    rows = data["results"]
    assert [(r["recursion"], r["slots"]) for r in rows] == [("sequential", 3)]
    for r in rows:
        assert r["step_ms"] > 0 and r["first_call_s"] >= r["segment_s"] > 0 and r["n_failed"] == 0, r
        assert set(r) == {"recursion", "slots", "first_call_s", "segment_s", "step_ms", "slot_steps_per_s",
                          "n_failed"}, r
        assert r["step_ms"] == pytest.approx(1e3 * r["segment_s"] / 2, rel=1e-12), r
        assert r["slot_steps_per_s"] == pytest.approx(r["slots"] * 2 / r["segment_s"], rel=1e-12), r
        assert r["first_call_s"] + r["segment_s"] <= data["wall_time_s"], (r, data["wall_time_s"])
    assert cli.main(["bench", "trials", "--out", str(out), "--size", "herdt", "--slots", "0"]) == 2
