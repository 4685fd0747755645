"""The command line (`flexjax walk`, `sweep`, `replay`): the files `walk` writes and what they say
(trajectory.npz, scenario.json, plots), the options refused before anything is simulated, and how
the backend options parse."""

import dataclasses
import json

import numpy as np

from flexjax import cli
from conftest import assert_png

# matplotlib's default colour cycle (C0, C1, C2): the lines of walk_time.png
C0, C1, C2 = (0x1F, 0x77, 0xB4), (0xFF, 0x7F, 0x0E), (0x2C, 0xA0, 0x2C)


def assert_obeys_lip(d, omega, T, dv):
    """The written CoM of trajectory.npz arrays `d` obeys the exact LIP (cosh / sinh, eqs. 1-3)
    under the written CoP, sample by sample up to a fall, and the velocity jumps by the push dv (2,)
    [m/s] at d["push_index"] (-1: no push), nowhere else."""
    fall = float(d["fall_time_s"])
    end = int(round(fall / T)) if fall >= 0 else len(d["t_s"])
    pi = int(d["push_index"])
    assert pi < end
    ch, sh = np.cosh(omega * T), np.sinh(omega * T)
    c, v, p = d["com_m"][:end], d["com_vel_mps"][:end], d["cop_m"][:end]
    c_next = p[:-1] + (c[:-1] - p[:-1]) * ch + v[:-1] / omega * sh
    v_next = (c[:-1] - p[:-1]) * omega * sh + v[:-1] * ch
    jump = np.zeros_like(v_next)
    if pi >= 0:
        jump[pi - 1] = dv
    np.testing.assert_allclose(c[1:], c_next, atol=1e-9)
    np.testing.assert_allclose(v[1:] - v_next, jump, atol=1e-9)


def test_walk_writes_the_documented_trajectory(tmp_path):
    """trajectory.npz: the documented arrays and shapes, the steps tiling the run, the exact LIP under
    the written CoP with the push's jump; scenario.json: the scenario's config, params and push as
    the run used them (every key, and values that rebuild the Params); the two plots: whole PNGs of
    the figures' size (in inches at 110 dpi) that show their lines (CoM blue and CoP red in
    walk_xy.png, the colour cycle's first three in walk_time.png)."""
    from flexjax import scenarios
    import flexjax as fj

    out = tmp_path / "walk"
    assert cli.main(["walk", "--scenario", "walk_push_fixed", "--duration", "4.0", "--out", str(out)]) == 0
    d = np.load(out / "trajectory.npz")
    K = 40  # 4 s at T = 0.1 s
    for name, shape in (("t_s", (K,)), ("com_m", (K, 2)), ("com_vel_mps", (K, 2)), ("cop_m", (K, 2)),
                        ("stance_foot_m", (K, 2)), ("support", (K,)), ("status", (K,)), ("fallen", (K,)),
                        ("planned_step_duration_s", (K,))):
        assert d[name].shape == shape, name
    S = d["footholds_m"].shape[0]
    assert d["footholds_m"].shape == (S, 2) and d["step_durations_s"].shape == (S,) and S >= 4
    assert set(np.unique(d["support"])) <= {0, 1, 2}
    np.testing.assert_allclose(d["t_s"], 0.1 * np.arange(K), atol=1e-12)
    # the steps tile the run up to the fall (or its end)
    fall = float(d["fall_time_s"])
    end = fall if fall >= 0 else K * 0.1
    np.testing.assert_allclose(d["step_durations_s"].sum(), end, atol=1e-9)
    if fall >= 0:  # frozen from the fall on, and the flag is sticky
        i = int(round(fall / 0.1))
        assert d["fallen"][i:].all() and not d["fallen"][:i].any()
        assert np.all(d["com_m"][i:] == d["com_m"][i])
    meta = json.loads((out / "scenario.json").read_text())
    assert meta["config"]["timing"] == "fixed" and meta["push"]["dv_mps"] == [0.3, 0.1]
    assert int(d["push_index"]) > 0
    assert_obeys_lip(d, np.sqrt(meta["params"]["omega2"]), 0.1, meta["push"]["dv_mps"])
    assert len(meta["params"]["weights"]) == 6
    sc = scenarios.make("walk_push_fixed")
    plain = lambda x: json.loads(json.dumps(x))
    assert meta == {"scenario": "walk_push_fixed", "description": sc.description,
                    "config": plain(dataclasses.asdict(sc.config)), "params": plain(sc.params.to_dict()),
                    "push": {"dv_mps": [0.3, 0.1], "step": 4, "k": 0}, "duration_s": 4.0,
                    "weights_name": "tracking", "dtype": "float64"}, meta
    back = fj.Params.from_dict(meta["params"])
    for name, value in sc.params.to_dict().items():
        np.testing.assert_array_equal(np.asarray(getattr(back, name)), value, err_msg=name)
    for png in ("walk_xy.png", "walk_time.png"):
        assert (out / png).stat().st_size > 10_000
    assert_png(out / "walk_xy.png", (1100, 440), {"CoM": (0, 0, 255), "CoP": (255, 0, 0)})  # 10 x 4 in
    assert_png(out / "walk_time.png", (990, 880), {"C0": C0, "C1": C1, "C2": C2})  # 9 x 8 in


def test_sweep_rejects_bad_options_before_simulating(tmp_path, capsys):
    """Bad sweep options end with exit status 2 and a message, before anything is simulated."""
    import pytest

    cases = {("--push-step", "-1"): "push_step", ("--window", "0"): "window_s", ("--tol", "-0.1"): "tol_mps",
             ("--methods", "variable,slow"): "method 'slow' unknown",
             ("--directions", "0,nan"): "push directions must be finite", ("--v-max", "inf"): "need finite 0 < resolution",
             ("--process-id", "1"): "give both --num-processes and --process-id",
             ("--coordinator", "localhost:1234"): "--coordinator needs --distributed",
             ("--num-processes", "2", "--process-id", "2"): "need 0 <= process_index < process_count",
             ("--directions", "0,,90"): "comma-separated degrees", ("--directions", ""): "comma-separated degrees",
             ("--methods", "fixed,fixed"): "methods repeat", ("--window", "0.04"): "whole number >= 1 of samples",
             ("--push-at", "0.25"): "push_at_s 0.25 s must be a whole number of samples",
             ("--push-at", "0.5"): "before the nominal step", ("--push-at", "-1"): "push_at_s must be"}
    import jax

    for bad, message in cases.items():
        assert cli.main(["sweep", "--out", str(tmp_path / "x"), "--directions", "90", *bad]) == 2
        assert message in capsys.readouterr().err
    for bad, message in ((("--dir-step", "0"), "the step > 0"), (("--dir-start", "nan"), "must be finite degrees"),
                         (("--dir-stop", "inf"), "must be finite degrees"),
                         (("--dir-start", "90", "--dir-stop", "0"), "no push directions")):
        assert cli.main(["sweep", "--out", str(tmp_path / "x"), *bad]) == 2
        assert message in capsys.readouterr().err
    with pytest.raises(SystemExit):  # argparse: not a choice
        cli.main(["sweep", "--out", str(tmp_path / "x"), "--size", "huge"])
    assert not (tmp_path / "x" / "chunks").exists()
    # a rejected float32 command changes no JAX setting: x64 stays as it was (on: tests/conftest.py)
    assert jax.config.jax_enable_x64
    assert cli.main(["sweep", "--out", str(tmp_path / "x"), "--directions", "90", "--dtype", "float32",
                     "--window", "0"]) == 2
    assert "window_s" in capsys.readouterr().err
    assert jax.config.jax_enable_x64
    assert cli.main(["sweep", "--out", str(tmp_path / "x"), "--directions", "90", "--dtype", "float32",
                     "--num-processes", "2", "--process-id", "-1"]) == 2  # refused by the sweep's own check
    assert "process_index" in capsys.readouterr().err
    assert jax.config.jax_enable_x64


def test_malformed_weights_files_and_durations_are_refused(tmp_path, capsys):
    """A weights file that is not a list of numbers (a string would be swept one weight per character,
    true read as 1), a walk duration that is not a positive finite time and an --out that cannot be a folder
    are refused with a message, before anything is simulated or any folder made."""
    for i, text in enumerate(('"123456"', "[true, 1, 1, 1, 1, 1]", '{"weights": "abcdef"}', '[1, 2, 3, 4, 5, "6"]')):
        w = tmp_path / f"w{i}.json"
        w.write_text(text)
        assert cli.main(["sweep", "--out", str(tmp_path / "x"), "--directions", "90", "--weights", str(w)]) == 2
        assert "a JSON list of numbers" in capsys.readouterr().err
    for bad in ("nan", "inf", "0", "-1"):
        assert cli.main(["walk", "--duration", bad, "--out", str(tmp_path / "walk")]) == 2
        assert "--duration must be a finite number of seconds > 0" in capsys.readouterr().err
    assert cli.main(["walk", "--duration", "0.04", "--out", str(tmp_path / "walk")]) == 2
    assert "shorter than one sample" in capsys.readouterr().err
    assert not (tmp_path / "x").exists() and not (tmp_path / "walk").exists()
    afile = tmp_path / "afile"
    afile.write_text("")
    for cmd in (["walk"], ["replay", "--direction", "90", "--push", "0.3"]):  # replay: before its 30 s simulation
        assert cli.main([*cmd, "--out", str(afile)]) == 2
        assert "cannot be made a folder" in capsys.readouterr().err


def test_backend_auto_picks_riccati_for_the_paper_size():
    from flexjax.sweep import SweepSpec

    def chosen(*a):
        args = cli.build_parser().parse_args(["sweep", *a])
        spec = SweepSpec(size=args.size, dtype=args.dtype, backend=cli._backend(args), block=args.block)
        return spec.backend, spec.block

    assert chosen() == ("ipm", 1) and chosen("--size", "fine") == ("ipm", 1)
    assert chosen("--size", "paper") == ("riccati", 10)
    assert chosen("--size", "paper", "--dtype", "float32")[0] == "riccati"
    assert chosen("--dtype", "float32")[0] == "riccati" and chosen("--dtype", "float32", "--backend", "ipm")[0] == "ipm"
    assert chosen("--size", "paper", "--backend", "ipm")[0] == "ipm" and chosen("--backend", "riccati")[0] == "riccati"
