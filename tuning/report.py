"""The outputs of a tuning run: the tuned weights, the learning curves, the polar plot before and
after, the held-out comparison against the named weight sets (held-out directions, and pushes at
held-out phases of the step in every direction), and nominal walking before and after."""

from __future__ import annotations

import csv
import dataclasses
import os

import jax.numpy as jnp
import numpy as np

from flexjax import recovery
from flexjax.closed_loop import simulate
from flexjax.config import WEIGHT_SETS
from flexjax.files import atomic_json, atomic_write
from flexjax.gait import initial_state
from tuning import metric

WALK_V_REF = (0.2, 0.4, 0.6)  # [m/s] forward references of the nominal-walking check
WALK_S = 8.0  # [s] simulated; the last half is measured


def walking(weights, problem: metric.Problem) -> list:
    """`nominal_walking` of one weight setting with the problem's config and params."""
    return nominal_walking(problem.config(), problem.params(weights))


def nominal_walking(config, params) -> list:
    """Nominal walking at each `WALK_V_REF` (forward): the mean distance between the CoM velocity,
    averaged over two nominal steps, and the reference over the second half of an 8 s walk from
    standing [m/s], and the mean duration of the steps completed in it [s]."""
    out = []
    for v in WALK_V_REF:
        p = params.replace(v_ref=jnp.asarray([v, 0.0]))
        init = initial_state(p, config, com_vel=(0.0, 0.0), dtype=jnp.float64)
        K = int(round(WALK_S / config.T))
        tr = simulate(init, p, config, K)
        n_avg = max(1, int(round(2 * float(p.t_step) / config.T)))
        dev = np.asarray(recovery.velocity_deviation(tr.com_vel, jnp.broadcast_to(p.v_ref, tr.com_vel.shape), n_avg))
        half = slice(K // 2, K - n_avg // 2)
        steps = np.asarray(tr.step_index)
        lands = np.flatnonzero(np.diff(steps) > 0) + 1  # first sample of each new step
        lands = lands[lands >= K // 2]
        durations = np.diff(lands) * config.T
        out.append({"v_ref_mps": v, "tracking_error_mps": float(np.mean(dev[half])),
                    "mean_step_s": float(np.mean(durations)) if durations.size else float("nan"),
                    "fell": bool(np.asarray(tr.fallen).any())})
    return out


def write(spec, ck, out_dir: str) -> dict:
    """Write params.json, curves.csv, curves.png, polar.png and summary.json from a finished run's
    checkpoint (`tuning.tune`'s, which also keeps the final evaluations as they finish); returns the
    summary."""
    from tuning.tune import NAMES, weights_of

    state = ck.state
    problem = spec.problem
    se = state["start_eval"]
    lim = {"train": np.asarray(se["train_limit"]), "heldout": np.asarray(se["heldout_limit"])}
    settings = {"start": spec.start_weights(), "paper": np.asarray(WEIGHT_SETS["paper"], float),
                "gradient": weights_of(spec, np.asarray(state["gradient"]["best_x"])[None])[0]}
    for kind in spec.baselines:
        settings[kind] = weights_of(spec, np.asarray(state[kind]["best_x"])[None])[0]
    names = list(settings)
    W = np.stack([settings[n] for n in names])
    if "final" not in state:
        final = {}
        for part, dirs in (("train", spec.train_deg), ("heldout", spec.heldout_deg)):
            ev = metric.evaluate(W, dirs, problem)
            final[part] = {"max_push": ev.max_push.tolist(), "limit": ev.limit.tolist()}
        final["walking"] = {n: walking(settings[n], problem) for n in ("start", "gradient")}
        ck.put(final=final)
    final = state["final"]
    # held-out push phases, in every direction, each a stage of its own in the checkpoint
    phase_dirs = tuple(spec.train_deg) + tuple(spec.heldout_deg)
    for p in spec.heldout_push_at_s:
        name = f"{p:g}"
        if name not in final.setdefault("phases", {}):
            ev = metric.evaluate(W, phase_dirs, spec.phase_problem(p))
            final["phases"][name] = {"max_push": ev.max_push.tolist(), "limit": ev.limit.tolist()}
            ck.put(final=final)
    results = {}
    for i, n in enumerate(names):
        r = {"weights": dict(zip(NAMES, settings[n].tolist()))}
        for part in ("train", "heldout"):
            v = np.asarray(final[part]["max_push"])[i]
            own = np.asarray(final[part]["limit"])[i]
            r[part] = {"max_push_mps": v.tolist(), "mean_fraction_of_limit": float(np.mean(v / lim[part])),
                       "min_fraction_of_limit": float(np.min(v / lim[part])),
                       "above_own_limit": int(np.sum(v > own + 1e-9))}
        r["phases"] = {}
        for p, ph in final.get("phases", {}).items():
            v, own = np.asarray(ph["max_push"])[i], np.asarray(ph["limit"])[i]
            lim_p = np.asarray(ph["limit"])[0]  # the start's limits at this phase normalise every setting
            r["phases"][p] = {"max_push_mps": v.tolist(), "mean_fraction_of_limit": float(np.mean(v / lim_p)),
                              "min_fraction_of_limit": float(np.min(v / lim_p)),
                              "above_own_limit": int(np.sum(v > own + 1e-9))}
        results[n] = r
    base = results["start"]["heldout"]["mean_fraction_of_limit"]
    tuners = {"gradient": state["gradient"], **{k: state[k] for k in spec.baselines}}
    summary = {
        "spec": dataclasses.asdict(spec), "key": spec.key(),
        "directions": {"train_deg": list(spec.train_deg), "heldout_deg": list(spec.heldout_deg),
                       "train_limit_mps": lim["train"].tolist(), "heldout_limit_mps": lim["heldout"].tolist()},
        "heldout_phases": {"push_at_s": list(spec.heldout_push_at_s), "directions_deg": list(phase_dirs),
                           "limit_mps": {p: ph["limit"][0] for p, ph in final.get("phases", {}).items()}},
        "settings": results,
        "heldout_gain_over_start": {n: results[n]["heldout"]["mean_fraction_of_limit"] / base - 1.0 for n in names},
        "tuners": {k: {"rollouts": v["rollouts"], "wall_s": v["wall_s"]} for k, v in tuners.items()},
        "run_wall_s": state.get("run_s"),
        "sensitivity_at_start": {"about": "dv*/dlog(a_j) [m/s] of the surrogate per training direction",
                                 "rows": state["gradient"].get("sensitivity")},
        "walking": final["walking"],
    }
    atomic_json(os.path.join(out_dir, "params.json"), {"weights": settings["gradient"].tolist(),
                                                       "names": list(NAMES), "objective": "max recoverable push"},
                indent=1)

    def curves(f):
        w = csv.writer(f)
        w.writerow(["tuner", "rollouts", "wall_s", "heldout_mean_fraction_of_limit"])
        for k, v in tuners.items():
            for r in v["curve"]:
                w.writerow([k, r[0], f"{r[1]:.3f}", f"{r[2]:.6g}"])

    atomic_write(os.path.join(out_dir, "curves.csv"), curves, newline="")
    _plots(spec, tuners, results, lim, out_dir)
    atomic_json(os.path.join(out_dir, "summary.json"), summary, indent=1)
    return summary


def _plots(spec, tuners, results, lim, out_dir):
    from flexjax import plots

    plt = plots.plt
    fig, axs = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for k, v in tuners.items():
        c = np.asarray(v["curve"], float)
        axs[0].plot(c[:, 0], c[:, 2], "o-", ms=3, label=k)
        axs[1].plot(c[:, 1], c[:, 2], "o-", ms=3, label=k)
    axs[0].set_xlabel("closed-loop rollouts"); axs[1].set_xlabel("tuner wall time [s]")
    axs[0].set_ylabel("held-out mean v* / capture limit"); axs[0].legend()
    fig.suptitle(f"weight tuning, {spec.problem.size} size, {spec.problem.method} timing")
    fig.tight_layout()
    plots.save(fig, os.path.join(out_dir, "curves.png")); plt.close(fig)

    fig = plt.figure(figsize=(7, 5))
    ax = fig.add_subplot(111, projection="polar")
    dirs = np.concatenate([spec.train_deg, spec.heldout_deg])
    order = np.argsort(dirs)
    th = np.deg2rad(dirs[order])
    ax.plot(th, np.concatenate([lim["train"], lim["heldout"]])[order], "k--", lw=1, label="capture limit")
    for n, style in (("start", "o-"), ("gradient", "s-")):
        r = results[n]
        v = np.concatenate([r["train"]["max_push_mps"], r["heldout"]["max_push_mps"]])[order]
        ax.plot(th, v, style, ms=3, label=f"{n} weights")
    held = np.deg2rad(spec.heldout_deg)
    ax.plot(held, np.zeros_like(held), "k^", ms=5, label="held-out directions")
    ax.set_thetamin(0); ax.set_thetamax(180)
    ax.yaxis.set_major_locator(plt.MaxNLocator(4))  # fewer radial labels: they share the 0 deg baseline
    ax.set_title("max recoverable push [m/s] (90 deg = +x, 0 deg = -y)")
    ax.legend(loc="lower left", bbox_to_anchor=(-0.1, -0.25), ncol=2, fontsize=8)
    fig.tight_layout()
    plots.save(fig, os.path.join(out_dir, "polar.png")); plt.close(fig)
