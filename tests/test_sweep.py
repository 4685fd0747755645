import jax

jax.config.update("jax_enable_x64", True)

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import flexjax as fj
from flexjax import search
from flexjax.search import RESULT_KEYS, max_recoverable_push
from flexjax.sweep import SweepSpec, run_sweep

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.slow
def test_fine_sweep_never_beats_the_capturability_limit(tmp_path):
    """The README's T = 0.05 s sweep (variable timing reaching 95 % of the limit forward): every
    maximum push, both methods, 19 directions, is at most the capturability limit (~8 min)."""
    rows = run_sweep(SweepSpec(size="fine"), str(tmp_path), progress=False)
    assert len(rows) == 2 * 19
    for r in rows:
        assert r["reference_ok"] and not r["saturated"], r
        assert 0.0 < r["max_push_mps"] <= r["capture_limit_mps"] + 1e-9, r


def test_bisection_boundary_is_consistent():
    """The reported maximum is recovered, and maximum + resolution is not; refining in one
    round (all 2^3 - 1 dyadic points of the bracket at once) gives the same result as bisection."""
    from flexjax.recovery import RecoveryCriteria
    from flexjax.search import full_width, recovery_times

    p = fj.Params.with_weights("tracking", v_ref=np.array([0.4, 0.0]))
    cfg = fj.MPCConfig.herdt(timing="fixed")
    init = fj.initial_state(p, cfg)
    dirs = np.array([60.0, 120.0])
    slots = 4  # one slot count in every call: one compiled trial program for all of them (2 rows each)
    kw = dict(criteria=RecoveryCriteria(window_s=3.0), slots=slots)  # a shorter window: shorter trials
    r = max_recoverable_push(dirs, p, cfg, init, resolution=0.02, **kw)
    assert np.all(r.max_push_mps > 0) and not r.saturated.any()  # a boundary inside (0, v_max) to test
    rec, _ = recovery_times(dirs, r.max_push_mps, p, cfg, init, **kw)
    assert rec.all()
    rec, _ = recovery_times(dirs, r.max_push_mps + 0.02, p, cfg, init, **kw)
    assert not rec.any()
    assert full_width(0.02, 1.5) == 3
    wide = max_recoverable_push(dirs, p, cfg, init, resolution=0.02, refine_width=3, **kw)
    for k in RESULT_KEYS:
        np.testing.assert_array_equal(getattr(wide, k), getattr(r, k), err_msg=k)
    with pytest.raises(fj.ConfigError, match="refine_width"):
        max_recoverable_push(dirs, p, cfg, init, refine_width=0)


def _fake_search(v_star, resolution, v_max, width, ok=None, also=None):
    """`search.search_batch` on directions whose closed loops recover exactly the pushes <= v_star (B,)
    (and, where `also` (B,) is finite, the push `also` too: a non-interval recoverable set), through
    its `rounds` hook instead of simulations; ok (B,): the unpushed reference stayed up. Returns
    (result, every push simulated (list of (round, pushes (B, G), wanted (B,))))."""
    import types

    from flexjax.config import broadcast_params
    from flexjax.recovery import RecoveryCriteria

    B = len(v_star)
    v_star = np.asarray(v_star, float)
    ok = np.ones(B, bool) if ok is None else np.asarray(ok, bool)
    bt = types.SimpleNamespace(
        B=B, Bp=B, dirs=np.full(B, 90.0), params=jax.tree_util.tree_map(np.asarray, broadcast_params(fj.Params(), (B,))),
        spec=types.SimpleNamespace(config=fj.MPCConfig.herdt(), crit=RecoveryCriteria()),
        at_push=search.AtPush(capture_point=np.zeros((B, 2)), stance=np.zeros((B, 2)),
                              other=np.tile([0.0, 0.2], (B, 1)), ok=ok))
    calls = []

    def rounds(i, mags, want, compute):
        want = np.ones(B, bool) if want is None else np.asarray(want, bool)
        calls.append((i, mags.copy(), want))
        rec = mags <= v_star[:, None] + 1e-12
        if also is not None:
            rec |= np.abs(mags - np.asarray(also, float)[:, None]) < 1e-9
        rec &= want[:, None]
        return rec, np.where(rec, 10.0 * mags, np.inf)  # a made-up recovery time: 10 s per m/s

    return search.search_batch(bt, resolution, v_max, width, None, None, rounds=rounds), calls


@pytest.mark.parametrize("resolution,v_max", [(0.01, 1.5), (0.1, 1.0), (0.2, 1.0), (0.3, 1.0), (0.07, 1.0), (0.05, 0.3)])
def test_search_finds_a_known_boundary(resolution, v_max):
    """With closed loops replaced by a known boundary v*: the reported maximum is a push that
    recovered, at most v* and within the resolution of it, or v_max itself when v* >= v_max
    (saturated: the coarse grid ends at v_max); nothing recoverable gives 0 with recovery time inf;
    a direction whose reference fell gives 0, not saturated; a recovery beyond a failure is flagged.
    Bisection and one-round refinement agree."""
    rng = np.random.default_rng(7)
    v_star = np.concatenate([rng.uniform(0.0, 1.1 * v_max, 40), [0.0, 1e-4, v_max, v_max - 1e-6, 2 * v_max, 0.5 * v_max]])
    ok = np.ones(v_star.size, bool)
    ok[-1] = False
    also = np.full(v_star.size, np.nan)
    also[0] = v_max  # direction 0 also recovers at v_max
    v_star[0] = 0.3 * v_max
    results = []
    for width in (1, 2, 5):
        r, calls = _fake_search(v_star, resolution, v_max, width, ok, also)
        results.append(r)
        coarse = calls[0][1]
        assert coarse[0, -1] == pytest.approx(v_max, abs=1e-12) and coarse[0, 0] >= 2 * resolution - 1e-12
        assert max(float(c[1].max()) for c in calls) <= v_max + 1e-12  # never a push above v_max
        m, sat = r.max_push_mps, r.saturated
        live = ok.copy()
        live[0] = False  # the non-interval direction: below
        assert np.all(m[live] <= v_star[live] + 1e-9)
        assert np.all(sat[live] == (v_star[live] >= v_max - 1e-12))
        assert np.all((v_star[live] - m[live] <= resolution * (1 + 1e-9)) | sat[live])
        assert np.all(m[sat] == pytest.approx(v_max))
        assert np.all(np.isfinite(r.recovery_time_s[live & (m > 0)]))
        np.testing.assert_allclose(r.recovery_time_s[live & (m > 0)], 10.0 * m[live & (m > 0)])
        smallest = min(float(c[1][c[2]].min()) for c in calls if c[2].any())
        nothing = live & (v_star < smallest)  # below every simulated push (v* = 0 and 1e-4 among them)
        assert nothing[40:42].all() and np.all(m[nothing] == 0.0) and np.all(np.isinf(r.recovery_time_s[nothing]))
        assert m[-1] == 0.0 and np.isinf(r.recovery_time_s[-1]) and not sat[-1] and not r.reference_ok[-1]
        assert not r.recovers_above_max[-1]
        if coarse.shape[1] > 2:  # a recovery at v_max beyond the failures between: flagged, not counted
            assert r.recovers_above_max[0] and m[0] <= v_star[0] + 1e-9
        assert not r.recovers_above_max[1:-1].any()
    for other in results[1:]:  # the same points up to the rounding of the dyadic fractions
        for k in RESULT_KEYS:
            np.testing.assert_allclose(getattr(other, k), getattr(results[0], k), rtol=0, atol=1e-9, err_msg=k)


def test_sweep_refuses_float64_without_x64(tmp_path):
    """run_sweep of a float64 spec in a process without 64-bit JAX: a clear error, not a float32
    sweep labelled float64."""
    code = ("import flexjax as fj\n"
            "from flexjax.sweep import SweepSpec, run_sweep\n"
            "try:\n"
            "    run_sweep(SweepSpec(directions_deg=(90.0,)), __import__('sys').argv[1], progress=False)\n"
            "except fj.ConfigError as e:\n"
            "    print('refused:', e)\n")
    res = subprocess.run([sys.executable, "-c", code, str(tmp_path)], cwd=ROOT, capture_output=True, text=True,
                         env=dict(os.environ, JAX_ENABLE_X64="0"), timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "refused:" in res.stdout and "jax_enable_x64" in res.stdout, res.stdout
    assert not (tmp_path / "chunks").exists()


def test_sweep_refuses_a_folder_of_another_sweep(tmp_path):
    """A sweep started in a folder that holds another sweep's chunks (chunk names carry no key, so it
    would overwrite them) stops with a clear error before computing anything; its own folder resumes."""
    import json

    spec = SweepSpec(directions_deg=(90.0,))
    (tmp_path / "chunks" / "rounds").mkdir(parents=True)
    theirs = {"key": "0123456789abcdef", "max_push_mps": [0.5]}
    (tmp_path / "chunks" / "variable_0000.json").write_text(json.dumps(theirs))
    with pytest.raises(fj.ConfigError, match="another sweep"):
        run_sweep(spec, str(tmp_path), progress=False)
    assert json.loads((tmp_path / "chunks" / "variable_0000.json").read_text()) == theirs
    # another sweep's reference runs alone (a chunk interrupted after them) are protected too
    (tmp_path / "chunks" / "variable_0000.json").unlink()
    ref = tmp_path / "chunks" / "rounds" / "fixed_0000_reference.npz"
    np.savez(ref, key=np.array("0123456789abcdef"), elapsed_s=np.array(140.0))
    with pytest.raises(fj.ConfigError, match="another sweep.*fixed_0000_reference.npz"):
        run_sweep(spec, str(tmp_path), progress=False)
    assert str(np.load(ref)["key"]) == "0123456789abcdef"


def test_sweep_spec_is_checked_and_keyed_by_what_it_resolves_to(monkeypatch):
    """SweepSpec refuses what would fail or mislead later (before any folder is made or anything
    compiled); the same sweep typed with ints, floats or numpy numbers has one key (and JSON can
    store it); and the key follows the resolved Params, MPCConfig and initial state, so a changed
    default (a library upgrade, say) never resumes from results computed with the old one."""
    import json

    from flexjax import scenarios

    for bad, match in ((dict(methods=()), "no methods"), (dict(methods=("fixed", "fixed")), "repeat"),
                       (dict(chunk_size=2.5), "chunk_size must be an integer"), (dict(push_step=4.0), "push_step"),
                       (dict(directions_deg="0,90"), "directions_deg"), (dict(window_s="6"), "window_s"),
                       (dict(window_s=0.04), "whole number >= 1 of samples"), (dict(window_s=6.04), "whole number"),
                       (dict(weights=(0.01, 1.0, 0.001, 0.0, 0.01, 1e-4)), "a4, a5, a6 must be positive"),
                       (dict(methods=("search_swing",), plant="mjx"), "runs on the LIP only")):
        with pytest.raises(fj.FlexjaxError, match=match):
            SweepSpec(**bad)
    a = SweepSpec(directions_deg=(0, 90), weights=(0.01, 1, 0.001, 0.001, 0.01, 0.0001), push_step=np.int64(4))
    b = SweepSpec(directions_deg=(0.0, 90.0), weights=(0.01, 1.0, 0.001, 0.001, 0.01, 0.0001))
    assert a.key() == b.key() and a == b and type(a.push_step) is int
    json.dumps(a.__dict__)  # plain numbers
    assert SweepSpec(size="paper", backend="riccati", window_s=6.04).window_s == 6.04  # whole samples of 0.01 s
    before = SweepSpec().key()
    params = SweepSpec.params
    monkeypatch.setattr(SweepSpec, "params", lambda self: params(self).replace(step_max=np.array([0.2, 0.3])))
    assert SweepSpec().key() != before  # a Params default changed
    monkeypatch.undo()
    assert SweepSpec().key() == before
    herdt = scenarios.SIZES["herdt"]
    monkeypatch.setitem(scenarios.SIZES, "herdt", lambda **kw: herdt(**kw).replace(cost_scaling="sample"))
    assert SweepSpec().key() != before  # an MPCConfig default changed


def test_padding_rows_are_never_simulated(monkeypatch):
    """On several devices a batch of B directions is padded to Bp rows (copies of the last one); the
    search and the common-push times simulate only the B real rows (simulating the padding in every
    round would be 4x the work for one direction on 4 devices). Trials faked: recovered up to 0.5 m/s."""
    import types

    from flexjax.recovery import RecoveryCriteria

    seen = []

    def fake_trials(bt, mags, want, slots, progress=None):
        seen.append(np.asarray(want, bool).copy())
        rec = np.asarray(mags) <= 0.5 + 1e-12
        return rec, np.where(rec, 1.0, np.inf)

    monkeypatch.setattr(search, "_run_trials", fake_trials)
    monkeypatch.setattr(search, "capture_limits", lambda dirs, at_push, params, T, timing="variable", t_elapsed=0.0: np.ones(len(dirs)))
    bt = types.SimpleNamespace(B=3, Bp=4, dirs=np.array([0.0, 90.0, 180.0]), params=None,
                               spec=types.SimpleNamespace(config=fj.MPCConfig.herdt(), crit=RecoveryCriteria()),
                               at_push=search.AtPush(None, None, None, ok=np.ones(4, bool)))
    r = search.search_batch(bt, 0.01, 1.5, 1, None, None)
    np.testing.assert_allclose(r.max_push_mps, 0.5, atol=0.01)
    assert len(seen) == search.n_rounds(0.01, 1.5) and all(w.tolist() == [True, True, True, False] for w in seen)
    seen.clear()
    for want in (None, np.array([True, False, True])):
        search.times_at(bt, np.array([0.3, 0.3, 0.7]), want, None)
    assert [w.tolist() for w in seen] == [[True, True, True, False], [True, False, True, False]]


def test_progress_eta_counts_only_the_work_computed(monkeypatch):
    """A resumed sweep loads its finished rounds at once: they fill the bar but do not set the rate
    that the ETA extrapolates (counting them would show a resumed sweep as nearly done)."""
    import io

    from flexjax import sweep

    now = [100.0]
    monkeypatch.setattr(sweep.time, "time", lambda: now[0])
    out = io.StringIO()
    bar = sweep._Progress(10, out)
    bar.skip()
    bar.skip()
    now[0] = 100.5
    bar.set(("chunk", "m"), 2)  # two stored rounds, loaded in 0.5 s
    assert out.getvalue().split("\r")[-1].endswith("ETA    nans")
    now[0] = 110.5
    bar.set(("chunk", "m"), 3)  # one round computed, 10.5 s elapsed: 7 to go at 10.5 s each (not 3.5 s each: 24.5 s)
    line = out.getvalue().split("\r")[-1]
    assert "3/10" in line and line.endswith("ETA   73.5s"), line


def test_chunk_files_keep_inf_and_nan(tmp_path):
    """Stored results read back as they were written, inf and NaN included (JSON has neither), and a
    damaged or foreign file reads as missing (computed again), not as an error."""
    import json

    from flexjax.chunk_store import floats as _floats, jsonable as _jsonable, load_chunk as _load_chunk

    a = np.array([0.25, np.inf, -np.inf, np.nan, 0.0])
    back = _floats(json.loads(json.dumps(_jsonable(a))))
    np.testing.assert_array_equal(back, a)
    assert _jsonable(np.array([True, False])) == [True, False]
    for name, content in (("bytes.json", b"\xff\xfe\x00"), ("list.json", b"[1, 2]"), ("cut.json", b'{"key": "k", "x": [1,')):
        (tmp_path / name).write_bytes(content)
        assert _load_chunk(tmp_path / name, "k") is None
    (tmp_path / "ok.json").write_text(json.dumps({"key": "k", "x": 1}))
    assert _load_chunk(tmp_path / "ok.json", "k") == {"key": "k", "x": 1}
    assert _load_chunk(tmp_path / "ok.json", "other") is None


# a small, coarse sweep; one slot count for every round: one compiled trial program per method
SMALL = ["--resolution", "0.1", "--v-max", "1.0", "--window", "3", "--slots", "4", "--quiet"]


def _cli(out, extra=()):
    return [sys.executable, "-m", "flexjax.cli", "sweep", "--out", str(out), "--directions", "0,90,180",
            "--chunk-size", "1", *SMALL, *extra]


@pytest.fixture(scope="module")
def cli_env():
    """Environment of the CLI subprocesses: the test run's JAX persistent compilation cache
    (conftest.py), so each program compiles once, not once per process (measured: 62 s -> 19 s for
    the second run of `_cli`, the same table)."""
    assert os.environ.get("JAX_COMPILATION_CACHE_DIR"), "conftest.py sets up the run's compilation cache"
    return dict(os.environ)


@pytest.fixture(scope="module")
def small_sweep_table(tmp_path_factory):
    """sweep.csv of the small CLI sweep `_cli`, run once, uninterrupted, in this process (`cli.main`),
    whose traced and compiled programs then serve this module's in-process sweeps of the same
    settings (each CLI subprocess traces its programs anew: ~20 s on the 2-core machine)."""
    from flexjax import cli

    ref_dir = tmp_path_factory.mktemp("ref")
    assert cli.main(_cli(ref_dir)[3:]) == 0
    return (ref_dir / "sweep.csv").read_text()


def test_killed_sweep_resumes_to_the_same_table(tmp_path, small_sweep_table, cli_env):
    """SIGKILL in the middle of a chunk's search (its first round stored, the chunk not), then the
    same command (in this test's process, whose programs `small_sweep_table` traced already): the
    finished chunks and rounds are reused, not recomputed, and the table is that of an uninterrupted
    run. The kill comes in fixed timing's chunk 0, after variable timing's
    chunk 0 has finished: there the next round is a program new to the process, ~1.3 s on the
    2-core machine; in chunk 1 the rest of the search took 40 ms after its first round (measured
    with the persistent cache warm), less than the polling interval, so a kill there could miss."""
    run_dir = tmp_path / "run"
    proc = subprocess.Popen(_cli(run_dir), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=cli_env)
    chunks = run_dir / "chunks"
    mid = chunks / "rounds" / "fixed_0000_round0.json"  # variable's chunk 0 done, fixed's coarse round done
    t0 = time.time()
    while not mid.exists() and time.time() - t0 < 300 and proc.poll() is None:
        time.sleep(0.05)
    assert mid.exists() and proc.poll() is None, "the sweep finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (run_dir / "sweep.csv").exists()
    assert (chunks / "variable_0000.json").exists() and not (chunks / "fixed_0000.json").exists()
    done_before = sorted(str(p.relative_to(chunks)) for p in [*chunks.rglob("*.json"), *chunks.rglob("*.npz")])
    assert {"rounds/fixed_0000_round0.json", "rounds/fixed_0000_reference.npz"} <= set(done_before)
    mtimes = {n: (chunks / n).stat().st_mtime_ns for n in done_before}
    from flexjax import cli

    assert cli.main(_cli(run_dir)[3:]) == 0
    for n in done_before:  # finished chunks, rounds and reference runs were kept and reused, not recomputed
        assert (chunks / n).stat().st_mtime_ns == mtimes[n], n
    assert small_sweep_table == (run_dir / "sweep.csv").read_text()


def _free_port():
    import socket

    with socket.socket() as sock:
        sock.bind(("localhost", 0))
        return sock.getsockname()[1]


@pytest.mark.parametrize("distributed", [False, pytest.param(True, marks=pytest.mark.slow)],
                         ids=["shared-dir", "jax-distributed"])
def test_two_processes_share_a_sweep(tmp_path, small_sweep_table, cli_env, distributed):
    """Two processes split the chunks through one --out and give the same table: given their
    places (--num-processes, --process-id: e.g. two processes on one GPU, or machines sharing a
    file system), or through jax.distributed (as on two hosts). Given their places, process 1 is
    this test's process (`cli.main`, its programs traced already by `small_sweep_table`) and
    process 0, which waits for its chunk and writes the table, a CLI subprocess; through
    jax.distributed, two CLI subprocesses."""
    from flexjax import cli

    out = tmp_path / "mp"
    coord = ["--distributed", "--coordinator", f"localhost:{_free_port()}"] if distributed else []
    argv = lambda i: _cli(out, [*coord, "--num-processes", "2", "--process-id", str(i)])
    procs = [subprocess.Popen(argv(i), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=cli_env)
             for i in ((0, 1) if distributed else (0,))]
    try:
        if not distributed:
            assert cli.main(argv(1)[3:]) == 0
        for p in procs:
            _, err = p.communicate(timeout=900)
            assert p.returncode == 0, err[-2000:]
    finally:  # a failed or timed-out process must not leave the other one waiting for it
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    assert small_sweep_table == (out / "sweep.csv").read_text()
    import json

    owner = {c: json.loads((out / "chunks" / f"variable_{c:04d}.json").read_text())["process"] for c in range(3)}
    assert owner == {0: 0, 1: 1, 2: 0}


@pytest.mark.slow
def test_sharded_over_four_cpu_devices_matches_single_device(tmp_path):
    """max_recoverable_push sharded over 4 (forced host) devices gives the 1-device result."""
    import json

    code = (
        "import jax; jax.config.update('jax_enable_x64', True)\n"
        "import dataclasses, numpy as np, flexjax as fj, json, sys\n"
        "from flexjax.search import max_recoverable_push\n"
        "assert len(jax.local_devices()) == int(sys.argv[1])\n"
        "p = fj.Params.with_weights('tracking', v_ref=np.array([0.4, 0.0]))\n"
        "cfg = fj.MPCConfig.herdt()\n"
        "r = max_recoverable_push(np.array([0.0, 45.0, 90.0, 135.0, 180.0]), p, cfg, fj.initial_state(p, cfg), resolution=0.1, v_max=1.0)\n"
        "print(json.dumps({f.name: [float(x) for x in getattr(r, f.name)] for f in dataclasses.fields(r)}))\n"
    )
    outs = []
    for n in (1, 4):
        env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={n}", JAX_PLATFORMS="cpu")
        res = subprocess.run([sys.executable, "-c", code, str(n)], env=env, cwd=ROOT, capture_output=True, text=True)
        assert res.returncode == 0, res.stderr[-2000:]
        outs.append(json.loads(res.stdout.strip().splitlines()[-1]))
    one, four = outs
    assert one.keys() == four.keys()
    for k in ("max_push_mps", "saturated", "reference_ok", "recovers_above_max"):  # the search's verdicts: equal
        assert one[k] == four[k], k
    for k in ("recovery_time_s", "capture_limit_mps"):  # equal up to the rounding of another partition (~1e-12)
        np.testing.assert_allclose(four[k], one[k], rtol=1e-9, err_msg=k)


@pytest.mark.slow
def test_warm_started_sweep_gives_the_same_table(tmp_path, small_sweep_table, cli_env):
    """`--warm-start` changes where each closed-loop solve starts, not the sweep's table. (Slow,
    ~90 s on the 2-core CI machine: test_simulate checks the warm-started closed loop itself.)"""
    subprocess.run(_cli(tmp_path, ["--warm-start"]), check=True, cwd=ROOT, capture_output=True, env=cli_env)
    assert (tmp_path / "sweep.csv").read_text() == small_sweep_table


def test_weight_settings_sweep_in_one_batched_run_equals_separate_sweeps(tmp_path, capsys, small_sweep_table):
    """`--weights` with a file of K named settings sweeps them in one run, with a setting column, and
    every row equals the same setting's own sweep; the single-setting key is unchanged by the option.
    The sweeps are `_cli`'s in one direction, fixed timing alone: the default weights' own sweep
    gives the row of `small_sweep_table` (computed in another batch, of both methods)."""
    import csv
    import io
    import json

    from flexjax import cli

    w = {"tracking": list(fj.config.WEIGHT_SETS["tracking"]), "soft": [0.01, 0.1, 0.001, 0.001, 0.01, 0.0001]}
    f = tmp_path / "settings.json"
    f.write_text(json.dumps({"settings": w}))
    common = ["--directions", "90", "--methods", "fixed", *SMALL]
    assert cli.main(["sweep", "--out", str(tmp_path / "both"), "--weights", str(f), *common]) == 0
    both = list(csv.DictReader(open(tmp_path / "both" / "sweep.csv")))
    assert [(r["setting"], r["direction_deg"]) for r in both] == [("tracking", "90"), ("soft", "90")]
    for name, weights in w.items():
        one = tmp_path / f"{name}.json"
        one.write_text(json.dumps(weights))
        assert cli.main(["sweep", "--out", str(tmp_path / name), "--weights", str(one), *common]) == 0
        alone = list(csv.DictReader(open(tmp_path / name / "sweep.csv")))
        assert "setting" not in alone[0]
        mine = [r for r in both if r["setting"] == name]
        for a, b in zip(alone, mine):
            for k in ("direction_deg", "max_push_mps", "recovery_time_s", "capture_limit_mps", "weights"):
                assert a[k] == b[k], (name, k)
        if name == "tracking":  # the default weights
            (small,) = [r for r in csv.DictReader(io.StringIO(small_sweep_table))
                        if r["method"] == "fixed" and r["direction_deg"] == "90"]
            assert {k: v for k, v in alone[0].items() if "common" not in k} == \
                {k: v for k, v in small.items() if "common" not in k}  # the common push depends on the methods
    assert SweepSpec(settings=()).key() == SweepSpec().key()
    with pytest.raises(fj.FlexjaxError, match="distinct"):
        SweepSpec(settings=(("a", w["soft"]), ("a", w["soft"])))
    f.write_text(json.dumps({"settings": {"a": [1, 2]}}))
    assert cli.main(["sweep", "--out", str(tmp_path / "bad"), "--weights", str(f), *common]) == 2
    assert "expected 6 weights" in capsys.readouterr().err
