"""Command line: `flexjax walk`, `flexjax sweep`, `flexjax replay`, `flexjax bench qp|trials` (the
benchmarks package's own command lines), `flexjax tune` (the tuning package's) and `flexjax sim` (the sims
package's)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys

import numpy as np


def _enable_x64(dtype: str):
    import jax

    jax.config.update("jax_enable_x64", dtype == "float64")


def trajectory_arrays(tr, T: float, push_index: int = -1) -> dict:
    """The `trajectory.npz` arrays (K samples, S steps) from a `Trajectory`."""
    g = {k: np.asarray(getattr(tr, k)) for k in ("t", "com", "com_vel", "cop", "stance", "support", "status",
                                                  "step_index", "step_duration", "fallen", "touchdown")}
    landings = np.flatnonzero(np.diff(g["step_index"]) > 0) + 1
    starts = np.concatenate([[0], landings])
    footholds = g["stance"][starts]
    # after a fall the state is frozen: the last step ends at the fall, not at the end of the run
    fall = int(np.argmax(g["fallen"])) if g["fallen"].any() else len(g["t"])
    ends = np.minimum(np.concatenate([landings, [len(g["t"])]]), max(fall, 1))
    ends = np.maximum(ends, starts)
    # a step that starts or ends at a landing inside a sample (exact landing) starts or ends at its touchdown
    lead = lambda i: np.where(np.isin(i, landings), T - g["touchdown"][np.maximum(i - 1, 0)], 0.0)
    return {
        "fallen": g["fallen"], "fall_time_s": np.asarray(g["t"][fall] if fall < len(g["t"]) else -1.0),
        "t_s": g["t"], "com_m": g["com"], "com_vel_mps": g["com_vel"], "cop_m": g["cop"],
        "stance_foot_m": g["stance"], "support": g["support"], "status": g["status"],
        "footholds_m": footholds, "step_durations_s": (ends - starts) * T + lead(starts) - lead(ends),
        "planned_step_duration_s": g["step_duration"], "push_index": np.asarray(push_index),
    }


BACKEND_HELP = ("QP solver: ipm (interior point on the condensed QP), riccati (the same method stage-wise, "
                "O(N) per iteration) or auto (default: riccati in blocks of 10 for --size paper, whose long horizon "
                "favours the stage-wise form, and riccati for --dtype float32, whose stage-wise data round better "
                "than the condensed QP's; else ipm). On a GPU prefer --dtype float64")


def add_recursion_arguments(ap: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """`--unroll` and `--block` (the riccati backend's `SolverConfig.unroll` and `block`), shared by
    the sweep and bench command lines."""
    ap.add_argument("--unroll", type=int, default=1, help="riccati backend: stages per scan iteration")
    ap.add_argument("--block", type=int, default=None,
                    help="riccati backend: stages merged into one (partial condensing; must divide the horizon N; "
                         "default 1, or 10 where --backend auto chooses riccati for the horizon)")
    return ap


def _backend(a) -> str:
    """The solver backend the CLI options choose (`BACKEND_HELP`; "auto" for the horizon is
    `flexjax.SolverConfig.resolved`'s)."""
    return "riccati" if a.backend == "auto" and a.dtype == "float32" else a.backend


def _refine_width(a) -> int:
    """The sweep's `refine_width` from --refine-width (an integer, 'full' or 'auto')."""
    from flexjax.exceptions import ConfigError
    from flexjax.search import full_width

    if a.refine_width in ("auto", "full"):
        if a.refine_width == "auto":
            import jax

            if jax.default_backend() not in ("gpu", "cuda", "rocm", "tpu"):
                return 1
        return full_width(a.resolution, a.v_max)
    try:
        return int(a.refine_width)
    except ValueError:
        raise ConfigError(f"--refine-width must be an integer, 'full' or 'auto', got {a.refine_width!r}") from None


def _make_out(out: str) -> None:
    """The --out folder, made (with its parents) before any simulation; a path that cannot be one
    (a file there, no permission) is a ConfigError."""
    from flexjax.exceptions import ConfigError

    try:
        os.makedirs(out, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"--out {out!r} cannot be made a folder: {e}") from None


def cmd_walk(a) -> int:
    _enable_x64(a.dtype)

    from flexjax import plots, recovery, scenarios
    from flexjax.exceptions import ConfigError
    from flexjax.files import atomic_json, atomic_write
    from flexjax.closed_loop import simulate

    if a.duration is not None and not (math.isfinite(a.duration) and a.duration > 0):
        raise ConfigError(f"--duration must be a finite number of seconds > 0, got {a.duration}")
    sc = scenarios.make(a.scenario, size=a.size, weights=a.weights)
    K = int(round((sc.duration_s if a.duration is None else a.duration) / sc.config.T))
    if K < 1:
        raise ConfigError(f"--duration {a.duration} s is shorter than one sample ({sc.config.T} s)")
    _make_out(a.out)
    config = sc.config.replace(solver=dataclasses.replace(sc.config.solver, warm_start=a.warm_start,
                                                          backend=_backend(a), block=None, unroll=1))
    tr = simulate(sc.init, sc.params, config, K, sc.push)
    pi = int(recovery.push_index(tr, int(sc.push.step), int(sc.push.k))) if int(sc.push.step) >= 0 else -1
    arrs = trajectory_arrays(tr, sc.config.T, pi if pi < K else -1)
    atomic_write(os.path.join(a.out, "trajectory.npz"), lambda f: np.savez(f, **arrs), "wb")
    meta = {"scenario": sc.name, "description": sc.description, "config": dataclasses.asdict(config),
            "params": sc.params.to_dict(), "push": {"dv_mps": np.asarray(sc.push.dv).tolist(),
                                                    "step": int(sc.push.step), "k": int(sc.push.k)},
            "duration_s": K * sc.config.T, "weights_name": a.weights, "dtype": a.dtype}
    atomic_json(os.path.join(a.out, "scenario.json"), meta, indent=2)
    plots.plot_walk(arrs, a.out, f"{sc.name} ({a.size} size, {a.weights} weights)",
                    tuple(np.asarray(sc.params.cop_margins).tolist()))
    fallen = bool(np.asarray(tr.fallen).any())
    v = arrs["com_vel_mps"]
    fell = f"fell at t = {float(arrs['fall_time_s']):.2f} s" if fallen else "did not fall"
    print(f"{sc.name}: {K} samples, {len(arrs['footholds_m'])} steps, {fell}, "
          f"final 1 s mean velocity = ({v[-int(1 / sc.config.T):, 0].mean():.3f}, {v[-int(1 / sc.config.T):, 1].mean():.3f}) m/s, "
          f"step durations [s] = {np.round(arrs['step_durations_s'], 3).tolist()}")
    print(f"wrote {a.out}/trajectory.npz, scenario.json, walk_xy.png, walk_time.png")
    return 0


def _numbers(weights, what: str) -> tuple:
    """6 weights from a JSON value (TypeError / ValueError for anything else)."""
    if not isinstance(weights, list) or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in weights):
        raise TypeError(f"{what} must be a JSON list of numbers, got {weights!r}")
    if len(weights) != 6:
        raise ValueError(f"{what}: expected 6 weights a1..a6, got {weights}")
    return tuple(float(x) for x in weights)


def _weight_file(a) -> tuple:
    """(weights, settings) that --weights names: a built-in set, or a JSON file holding one setting
    (a list of 6 numbers, or {"weights": [...]}, as `flexjax tune` writes) or several
    ({"settings": {"name": [6 numbers], ...}}, swept together); settings is () for one."""
    from flexjax.config import WEIGHT_SETS
    from flexjax.exceptions import ConfigError

    if a.weights in WEIGHT_SETS:
        return tuple(float(x) for x in WEIGHT_SETS[a.weights]), ()
    try:
        with open(a.weights) as f:
            w = json.load(f)
        if isinstance(w, dict) and "settings" in w:
            if not isinstance(w["settings"], dict) or not w["settings"]:
                raise TypeError(f"settings must be a JSON object of named weight lists, got {w['settings']!r}")
            settings = tuple((str(n), _numbers(v, f"the weights of setting {n!r}")) for n, v in w["settings"].items())
            return settings[0][1], settings
        return _numbers(w["weights"] if isinstance(w, dict) else w, "the weights"), ()
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ConfigError(f"--weights {a.weights!r}: neither {sorted(WEIGHT_SETS)} nor a readable JSON file with 6 "
                          f"weights (a list, {{\"weights\": [...]}}, or {{\"settings\": {{\"name\": [...], ...}}}}): "
                          f"{type(e).__name__}: {e}") from None


def _weights(a) -> tuple:
    """The 6 weights --weights names (the first setting of a file with several)."""
    return _weight_file(a)[0]


def _spec(a, **kw):
    """The `SweepSpec` of the scenario options (`_add_scenario_arguments`) and `kw`."""
    from flexjax.sweep_spec import SweepSpec

    weights, settings = _weight_file(a)
    return SweepSpec(size=a.size, weights=weights, settings=settings, v_ref=(a.v_ref, a.v_ref_y), ds_form=a.ds_form,
                     window_s=a.window, tol_mps=a.tol, push_step=a.push_step, push_at_s=a.push_at,
                     dtype=a.dtype,
                     warm_start=a.warm_start, backend=_backend(a), unroll=a.unroll,
                     block=a.block, plant=a.plant, landing=a.landing, **kw)


def _directions(a) -> tuple:
    """The sweep's push directions [deg]: --directions (comma-separated), else --dir-start to
    --dir-stop (inclusive) in steps of --dir-step. ConfigError for text that is not a list of
    numbers, and for an empty list or a non-positive step."""
    from flexjax.exceptions import ConfigError

    if a.directions is not None:
        try:
            dirs = tuple(float(x) for x in a.directions.split(","))
        except ValueError:
            raise ConfigError(f"--directions must be comma-separated degrees (e.g. 0,45,90), got {a.directions!r}") from None
    else:
        if not all(math.isfinite(x) for x in (a.dir_start, a.dir_stop, a.dir_step)) or not a.dir_step > 0:
            raise ConfigError(f"--dir-start, --dir-stop and --dir-step must be finite degrees, the step > 0, "
                              f"got {a.dir_start}, {a.dir_stop}, {a.dir_step}")
        dirs = tuple(float(d) for d in np.arange(a.dir_start, a.dir_stop + 1e-9, a.dir_step))
    if not dirs:
        raise ConfigError(f"no push directions (--dir-start {a.dir_start} is above --dir-stop {a.dir_stop})")
    return dirs


def cmd_sweep(a) -> int:
    from flexjax.exceptions import ConfigError
    from flexjax.sweep import check_run, run_sweep

    if a.distributed:
        import jax

        jax.distributed.initialize(coordinator_address=a.coordinator, num_processes=a.num_processes,
                                   process_id=a.process_id)
    elif a.coordinator:
        raise ConfigError("--coordinator needs --distributed")
    elif (a.num_processes is None) != (a.process_id is None):
        raise ConfigError("without --distributed, give both --num-processes and --process-id (or neither)")
    dirs = _directions(a)
    spec = _spec(a, directions_deg=dirs, methods=tuple(a.methods.split(",")), resolution_mps=a.resolution,
                 v_max_mps=a.v_max, chunk_size=a.chunk_size, refine_width=_refine_width(a), slots=a.slots)
    # with --distributed, run_sweep takes the process's place from jax; without it, from the options
    shard = {} if a.distributed else {"process_index": a.process_id, "process_count": a.num_processes}
    check_run(shard.get("process_index"), shard.get("process_count"))
    # only once the options are valid: a rejected command leaves the process's JAX settings alone
    _enable_x64(a.dtype)
    rows = run_sweep(spec, a.out, progress=not a.quiet, **shard)
    if rows is None:
        print(f"process {a.process_id}: chunks written to {a.out}/chunks; process 0 writes the table")
        return 0
    with open(os.path.join(a.out, "sweep.json")) as f:
        meta = json.load(f)
    for m in meta["recoverable_area_m2ps2"]:  # a method, or "method setting" with several settings
        rs = [r for r in rows if (f"{r['method']} {r['setting']}" if spec.settings else r["method"]) == m]
        print(f"{m:>9}: mean max push {np.mean([r['max_push_mps'] for r in rs]):.3f} m/s, "
              f"mean fraction of capture limit {np.nanmean([r['fraction_of_limit'] for r in rs]):.2f} "
              f"(of its own timing's {np.nanmean([r['fraction_of_timing_limit'] for r in rs]):.2f}), "
              f"region area {float(meta['recoverable_area_m2ps2'][m]):.3f} m^2/s^2")
    if "area_ratio_variable_over_fixed" in meta:
        print(f"area ratio variable / fixed = {float(meta['area_ratio_variable_over_fixed']):.2f}")
    print(f"wall time {meta['wall_time_s']:.1f} s; wrote {a.out}/sweep.csv, sweep.json, sweep_polar.png, sweep_recovery_time.png")
    return 0


def cmd_replay(a) -> int:
    from flexjax.exceptions import ConfigError

    if not (np.isfinite(a.direction) and np.isfinite(a.push) and a.push >= 0):
        raise ConfigError(f"need a finite --direction and a finite --push >= 0, got {a.direction} deg, {a.push} m/s")
    spec = _spec(a, directions_deg=(a.direction,), methods=(a.method,))  # validates the options
    if spec.settings:
        from flexjax.exceptions import ConfigError

        raise ConfigError("replay runs one weight setting: give --weights a file with one (a list of 6 numbers)")
    _enable_x64(a.dtype)
    from flexjax import plots
    from flexjax.files import atomic_json, atomic_write
    from flexjax.replay import replay

    _make_out(a.out)  # before the simulation, so an unusable folder costs nothing
    rp = replay(spec, a.method, a.direction, a.push)
    T = rp.T_s
    arrs = trajectory_arrays(rp.trajectory, T, rp.push_index if rp.push_index < len(rp.trajectory.t) else -1)
    arrs["deviation_mps"] = rp.deviation_mps
    ref = trajectory_arrays(rp.reference, T)
    atomic_write(os.path.join(a.out, "trajectory.npz"), lambda f: np.savez(f, **arrs), "wb")
    atomic_write(os.path.join(a.out, "reference.npz"), lambda f: np.savez(f, **ref), "wb")
    summary = rp.summary()
    meta = {"spec": dataclasses.asdict(spec), "method": a.method, "direction_deg": a.direction, "push_mps": a.push,
            "dv_mps": rp.dv_mps.tolist(), **summary}
    atomic_json(os.path.join(a.out, "replay.json"), meta, indent=2)
    title = f"{a.method} timing, {a.size} size: {a.push:g} m/s at {a.direction:g} deg"
    plots.plot_walk(arrs, a.out, title, tuple(np.asarray(spec.params().cop_margins).tolist()))
    plots.plot_replay(arrs, ref, summary, a.tol, a.out, title)
    failure = lambda f: f"at t = {f['t_s']:.3g} s, {', '.join(f['reasons'])}"
    if summary["recovered"]:
        verdict = f"recovered, recovery time {summary['recovery_time_s']:.3g} s"
    elif summary["push_index"] is None:
        verdict = "not recovered: the unpushed run never reached the push step"
        if summary["reference_failure"]:
            verdict += f" (it failed {failure(summary['reference_failure'])})"
    elif summary["failure"]:
        verdict = f"not recovered: {failure(summary['failure'])}"
    elif not summary["reference_ok"]:
        why = (f"failed {failure(summary['reference_failure'])}" if summary["reference_failure"]
               else "does not hold the window" if not summary["window_complete"] else "failed its tests")
        verdict = f"not recovered: the unpushed reference run {why}, so nothing counts as recovered"
    else:
        verdict = (f"not recovered: the averaged velocity is {summary['deviation_at_window_end_mps']:.3g} m/s from the "
                   f"unpushed run's at the window's end (tolerance {a.tol:g})")
    limit = (f"capture limit {summary['capture_limit_mps']:.3f} m/s (push / limit = {summary['push_over_capture_limit']:.2f})"
             if summary["capture_limit_mps"] is not None else "no capture limit (no push)")
    print(f"{title}: {verdict}; {limit}")
    print(f"wrote {a.out}/trajectory.npz, reference.npz, replay.json, walk_xy.png, walk_time.png, replay_velocity.png")
    return 0


def cmd_bench(a) -> int:
    """`flexjax bench qp|trials ...`: the benchmarks live outside the library (the top-level
    `benchmarks` package, installed with it); their own command lines parse the rest."""
    import importlib

    return importlib.import_module(f"benchmarks.{a.what}").main(a.args)


def cmd_tune(a) -> int:
    """`flexjax tune ...`: the `tuning` package's command line parses the options."""
    from tuning import cli

    return cli.main(a.args)


def _add_scenario_arguments(s):
    """The options that define a sweep's trials (its `SweepSpec` apart from the directions, methods
    and the search): shared by `flexjax sweep` and `flexjax replay`, so a replay takes a sweep's
    scenario options as they are."""
    from flexjax.config import DS_FORMS
    from flexjax.scenarios import SIZES

    s.add_argument("--size", default="herdt", choices=sorted(SIZES))
    s.add_argument("--plant", default="lip", choices=["lip", "mjx"],
                   help="what the planner drives: lip (the exact LIP) or mjx (the 12-DoF biped in MuJoCo MJX)")
    s.add_argument("--window", type=float, default=6.0, help="s after the push")
    s.add_argument("--tol", type=float, default=0.05, help="m/s, velocity tolerance against the unpushed run")
    s.add_argument("--v-ref", type=float, default=0.4, help="forward velocity reference m/s")
    s.add_argument("--v-ref-y", type=float, default=0.0, help="lateral velocity reference m/s")
    s.add_argument("--push-step", type=int, default=4,
                   help="0-based step in which the push is applied (4: the paper's 5th)")
    s.add_argument("--push-at", type=float, default=0.0,
                   help="s after that step starts (0: its first sample, in double support); a whole number of "
                        "samples of the size's period T, before the nominal step ends")
    s.add_argument("--ds-form", default="hull", choices=list(DS_FORMS),
                   help="double-support CoP constraint of the planner (default hull: the feet's convex hull; "
                        "rotated, the paper's eq. 17-20 box, reaches outside the feet where they are diagonal, "
                        "and the plant cannot realise a CoP there)")
    s.add_argument("--weights", default="tracking", help="'tracking', 'paper', 'search', or a JSON file: 6 weights (a list, or {\"weights\": [...]} as "
                        "flexjax tune writes), or several named settings ({\"settings\": {\"name\": [6 weights], ...}}), "
                        "swept in one batched run with a setting column")
    s.add_argument("--landing", default="sample", choices=["sample", "exact"],
                   help="when the swing foot lands: at the end of the sample its duration rounds to (default), or at "
                        "the planned duration itself, inside its sample (methods variable and fixed, the LIP)")
    s.add_argument("--dtype", default="float64", choices=["float64", "float32"])
    s.add_argument("--backend", default="auto", choices=["auto", "ipm", "riccati"], help=BACKEND_HELP)
    add_recursion_arguments(s)
    s.add_argument("--warm-start", action="store_true",
                   help="start each closed-loop solve from the previous plan (the same table, usually in "
                        "fewer iterations; `flexjax bench qp` times the closed loop with and without it)")


def build_parser() -> argparse.ArgumentParser:
    from flexjax.scenarios import NAMES, SIZES
    from flexjax.sweep_spec import METHODS

    p = argparse.ArgumentParser(prog="flexjax", description="Flexible MPC gait generation (Dong et al. 2020) in JAX")
    sub = p.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("walk", help="run a paper scenario in closed loop on the LIP")
    w.add_argument("--scenario", default="walk_push_search", choices=NAMES)
    w.add_argument("--out", default="runs/walk")
    w.add_argument("--size", default="herdt", choices=sorted(SIZES))
    w.add_argument("--weights", default="tracking", choices=["tracking", "paper", "search"])
    w.add_argument("--duration", type=float, default=None, help="seconds (default: the scenario's)")
    w.add_argument("--dtype", default="float64", choices=["float64", "float32"])
    w.add_argument("--warm-start", action="store_true", help="start each solve from the previous plan")
    w.add_argument("--backend", default="auto", choices=["auto", "ipm", "riccati"], help=BACKEND_HELP)
    w.set_defaults(func=cmd_walk)
    s = sub.add_parser("sweep", help="max recoverable push per direction, variable vs fixed timing (Fig. 12)")
    s.add_argument("--out", default="runs/sweep")
    s.add_argument("--methods", default="variable,fixed")
    s.add_argument("--directions", default=None, help="comma-separated degrees (overrides --dir-*)")
    s.add_argument("--dir-start", type=float, default=0.0)
    s.add_argument("--dir-stop", type=float, default=180.0)
    s.add_argument("--dir-step", type=float, default=10.0)
    s.add_argument("--resolution", type=float, default=0.01, help="m/s")
    s.add_argument("--v-max", type=float, default=1.5, help="m/s, upper end of the search (pushes recovered even there are flagged 'saturated')")
    _add_scenario_arguments(s)
    s.add_argument("--chunk-size", type=int, default=64)
    s.add_argument("--refine-width", default="1",
                   help="halvings of the push bracket per round of simulations: 1 (default) = bisection, the "
                        "cheapest on a CPU; 'full' = one round of 2^h - 1 pushes, for a GPU (a round's time "
                        "hardly grows with its batch there); 'auto' = 'full' on a GPU, else 1. The same table "
                        "where recovery is monotone in the push; part of the chunk key unless 1")
    s.add_argument("--slots", type=int, default=None,
                   help="closed loops in flight at once per round (default: a third of the round's trials); "
                        "a trial stops when it fails and its slot takes the next one. The same table; on a GPU, "
                        "where a batch's time hardly grows with its size, more slots (e.g. all of a round's trials)")
    s.add_argument("--quiet", action="store_true")
    s.add_argument("--distributed", action="store_true",
                   help="several processes (hosts) share the sweep through a shared --out: calls "
                        "jax.distributed.initialize (arguments below, or auto-detected on SLURM/Cloud TPU)")
    s.add_argument("--coordinator", default=None, help="host:port of process 0 (with --distributed)")
    s.add_argument("--num-processes", type=int, default=None,
                   help="processes sharing the sweep (with --distributed: passed to jax.distributed; without "
                        "it, e.g. several processes on one GPU or machines sharing a file system: each uses its "
                        "own local devices and process 0 writes the table)")
    s.add_argument("--process-id", type=int, default=None, help="this process's index, 0 .. num-processes - 1")
    s.set_defaults(func=cmd_sweep)
    r = sub.add_parser("replay", help="one push trial of a sweep, simulated in full next to its unpushed run, "
                                      "with why it is or is not recovered")
    r.add_argument("--method", default="variable", choices=sorted(METHODS))
    r.add_argument("--direction", type=float, required=True, help="push direction, deg (90 = +x, 0 = -y)")
    r.add_argument("--push", type=float, required=True, help="push size, m/s (e.g. a sweep row's max_push_mps; sweep.csv rounds to 6 digits, "
                                                         "the chunk files under DIR/chunks/ hold it in full)")
    r.add_argument("--out", default="runs/replay")
    _add_scenario_arguments(r)
    r.set_defaults(func=cmd_replay)
    b = sub.add_parser("bench", help="benchmarks (write JSON): qp (solver latency, throughput, accuracy) or trials "
                                     "(one closed-loop sample of a batch of sweep trials); "
                                     "`flexjax bench qp --help` lists a benchmark's options")
    b.add_argument("what", choices=["qp", "trials"])
    b.add_argument("args", nargs=argparse.REMAINDER, help="the benchmark's options")
    b.set_defaults(func=cmd_bench)
    t = sub.add_parser("tune", help="tune the weights a1..a6 for the largest recoverable pushes (gradients through "
                                    "the solve, against CMA-ES and random search); `flexjax tune --help` lists its options",
                       add_help=False)
    t.add_argument("args", nargs=argparse.REMAINDER, help="the tuner's options")
    t.set_defaults(func=cmd_tune)
    m = sub.add_parser("sim", help="the MJX biped: `flexjax sim render` pictures one pushed walk; "
                                   "`flexjax sim render --help` lists its options", add_help=False)
    m.add_argument("args", nargs=argparse.REMAINDER, help="the simulation's options")
    m.set_defaults(func=cmd_sim)
    return p


def cmd_sim(a) -> int:
    from sims import cli

    return cli.main(a.args)


def main(argv=None) -> int:
    from flexjax.exceptions import FlexjaxError

    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] in (["tune"], ["sim"]):  # their own parsers take every option (argparse's REMAINDER would not take a leading one)
        a = argparse.Namespace(func=cmd_tune if argv[0] == "tune" else cmd_sim, args=argv[1:])
    else:
        a = build_parser().parse_args(argv)
    try:
        return a.func(a)
    except FlexjaxError as e:
        print(f"flexjax: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
