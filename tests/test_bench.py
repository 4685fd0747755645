"""The benchmarks as a user runs them (`flexjax bench qp`, `flexjax bench trials`, the command line
only: the tests do not import the benchmarks package): a tiny run writes JSON with every field the
report needs, values of the documented types that agree with each other and with the reference
solvers, and the command lines refuse bad settings before any work."""

from __future__ import annotations

import datetime
import json

import pytest

from flexjax import cli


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
    assert cli.main(["bench", "qp", "--quick", "--repeats", "2", "--backends", "ipm", "riccati", "osqp", "--out", str(out)]) == 0
    after = datetime.datetime.now(datetime.timezone.utc)
    data = json.loads(out.read_text())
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
    assert list(s["solver_configs"]) == s["sizes"] and list(s["solver_configs"]["herdt"]) == s["backends"], s
    assert {"ipm", "riccati", "osqp"} <= set(s["backends"]) and s["solver_configs"]["herdt"]["riccati"]["block"] == 1, s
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
        assert acc["n_problems"] == 8 and acc["max_abs_dz"] is not None
        assert set(acc["statuses"]) == {"SOLVED", "MAX_ITERATIONS", "PRIMAL_INFEASIBLE", "BAD_INPUT"}
        batches = {b["batch"]: b for b in entry["batched"]}
        assert set(batches) == {1, 8}
        for b in batches.values():
            assert b["solves_per_s"] > 0 and b["median_s"] > 0, b
            assert b["accuracy"]["n_compared"] == b["batch"] and b["accuracy"]["max_rel_dz"] is not None, b
            if backend != "osqp":  # the interior-point backends solve every batched instance to the reference
                assert b["accuracy"]["max_rel_dz"] < 1e-6 and b["accuracy"]["n_rel_above_1e-4"] == 0, b
                # and plan (problem built and solved) on the same states: timed, all solved
                assert b["plan"]["plans_per_s"] > 0 and b["plan"]["plan_over_qp"] > 0, b
                assert b["plan"]["statuses"]["SOLVED"] == b["batch"], b
    for backend in ("ipm", "riccati"):  # the interior-point backends solve to the reference
        acc = res["dtypes"]["float64"][backend]["accuracy"]
        assert acc["max_abs_dz"] < 1e-6 and acc["statuses"]["SOLVED"] == 8, (backend, acc)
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


def test_bench_refuses_bad_batches_and_repeats_through_the_cli(tmp_path, capsys):
    """A batch or repeat count below 1, a bad gradient batch: a clean `flexjax: error:` (exit 2) before
    any work, not a traceback, a division by zero after the single solves (batch 0) or NaN in the file (repeats 0)."""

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


def test_flexjax_bench_lists_each_benchmarks_options(capsys):
    """`flexjax bench qp --help` and `flexjax bench trials --help` print the benchmarks' own options
    (the README's commands use them), and an unknown benchmark is refused."""
    for what, options in (("qp", ("--sizes", "--dtypes", "--backends", "--batches", "--max-seconds", "--repeats",
                                  "--grad-batch", "--block", "--unroll", "--quick", "--out")),
                          ("trials", ("--size", "--recursions", "--slots", "--segment", "--repeats", "--out"))):
        with pytest.raises(SystemExit) as e:
            cli.main(["bench", what, "--help"])
        assert e.value.code == 0
        out = capsys.readouterr().out
        assert out.startswith(f"usage: flexjax bench {what}"), out[:80]
        for opt in options:
            assert opt in out, (what, opt)
    with pytest.raises(SystemExit) as e:
        cli.main(["bench", "solvers"])
    assert e.value.code == 2


def test_bench_trials_writes_json(tmp_path):
    """`flexjax bench trials` (the command line) times closed-loop samples of a slot batch and writes
    one row per recursion and slot count, with the settings it ran and its run record; each row's
    rates follow from its segment time; the unpushed walks never fail."""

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
