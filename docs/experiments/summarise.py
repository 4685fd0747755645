"""Summary tables and plots of experiments made of several runs (used by docs/reproduce.sh).

    python docs/experiments/summarise.py walks DIR             # DIR/<run>/trajectory.npz -> DIR/walks.csv
    python docs/experiments/summarise.py window-tolerance DIR  # DIR/w<W>_t<TOL>/sweep.csv -> DIR/table.csv, DIR/table.png
    python docs/experiments/summarise.py push-phase DIR        # DIR/at<S>/sweep.csv -> DIR/table.csv, DIR/table.png
    python docs/experiments/summarise.py refine-width DIR      # DIR/rw_<W>/ (gpu/refine_width.sh W SECS --refine-width W)
                                                               # -> DIR/rounds.csv, DIR/table.csv, DIR/table.png
    python docs/experiments/summarise.py landing DIR           # DIR/<size>_<landing>/sweep.csv -> DIR/table.csv, DIR/table.png
"""

from __future__ import annotations

import csv
import json
import pathlib
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def walks(root: pathlib.Path) -> None:
    """One row per walk: fall time, mean velocity over the last second, shortest completed and planned step."""
    rows = []
    for run in sorted(p.parent for p in root.glob("*/trajectory.npz")):
        tr = np.load(run / "trajectory.npz")
        t, v = tr["t_s"], tr["com_vel_mps"]
        fall = float(tr["fall_time_s"])
        last = t >= t[-1] - 1.0
        whole = tr["step_durations_s"][:-1]  # the last step ends with the run (or the fall), not a landing
        rows.append({"run": run.name, "duration_s": round(float(t[-1] + t[1] - t[0]), 3),
                     "fall_time_s": round(fall, 3) if fall >= 0 else "none",
                     # the state is frozen from a fall on: a velocity then says nothing
                     "mean_vx_last_1s_mps": round(float(v[last, 0].mean()), 3) if fall < 0 else "",
                     "mean_vy_last_1s_mps": round(float(v[last, 1].mean()), 3) if fall < 0 else "",
                     "landings": len(whole),
                     "shortest_step_s": round(float(np.min(whole)), 3) if len(whole) else "",
                     "shortest_planned_step_s": round(float(np.min(tr["planned_step_duration_s"])), 3)})
    _write(root / "walks.csv", rows)


def window_tolerance(root: pathlib.Path) -> None:
    """Max recoverable push per (window, tolerance, method, direction), one column per direction."""
    rows = []
    for run in sorted(root.glob("w*_t*/sweep.csv")):
        with open(run) as f:
            for r in csv.DictReader(f):
                rows.append(r)
    if not rows:
        raise SystemExit(f"no w*_t*/sweep.csv under {root}")
    dirs = sorted({float(r["direction_deg"]) for r in rows})
    settings = sorted({(float(r["window_s"]), float(r["tol_mps"])) for r in rows})
    methods = sorted({r["method"] for r in rows}, reverse=True)
    table = []
    for w, tol in settings:
        for m in methods:
            sel = {float(r["direction_deg"]): r for r in rows
                   if r["method"] == m and float(r["window_s"]) == w and float(r["tol_mps"]) == tol}
            row = {"window_s": w, "tol_mps": tol, "method": m}
            for d in dirs:
                row[f"max_push_{d:g}deg_mps"] = round(float(sel[d]["max_push_mps"]), 4)
            for d in dirs:
                row[f"recovery_time_{d:g}deg_s"] = sel[d]["recovery_time_s"]
            row["max_fraction_of_limit"] = round(max(float(sel[d]["fraction_of_limit"]) for d in dirs), 4)
            table.append(row)
    _write(root / "table.csv", table)

    fig, axs = plt.subplots(1, len(methods), figsize=(5 * len(methods), 4), sharey=True, squeeze=False)
    for ax, m in zip(axs[0], methods):
        for row in (r for r in table if r["method"] == m):
            ax.plot(dirs, [row[f"max_push_{d:g}deg_mps"] for d in dirs], "o-",
                    label=f"window {row['window_s']:g} s, tol {row['tol_mps']:g} m/s")
        lim = {float(r["direction_deg"]): float(r["capture_limit_mps"]) for r in rows if r["method"] == m}
        ax.plot(dirs, [lim[d] for d in dirs], "k:", label="capture limit")
        ax.set_title(f"{m} timing"); ax.set_xlabel("push direction [deg]")
    axs[0][0].set_ylabel("max recoverable push [m/s]"); axs[0][-1].legend(fontsize=7)
    fig.tight_layout(); fig.savefig(root / "table.png", dpi=100); plt.close(fig)


def push_phase(root: pathlib.Path) -> None:
    """Max recoverable push and capture limit per (push time within the step, method, direction), and a plot of
    the push against the limit per method, one curve per push time."""
    table = []
    for run in sorted(root.glob("at*/sweep.csv"), key=lambda p: float(p.parent.name[2:])):
        at = float(run.parent.name[2:])
        with open(run) as f:
            for r in csv.DictReader(f):
                table.append({"push_at_s": at, "method": r["method"], "direction_deg": float(r["direction_deg"]),
                              "max_push_mps": float(r["max_push_mps"]),
                              "capture_limit_mps": round(float(r["capture_limit_mps"]), 4),
                              "fraction_of_limit": round(float(r["fraction_of_limit"]), 4),
                              "timing_limit_mps": round(float(r["timing_limit_mps"]), 4),
                              "recovery_time_s": r["recovery_time_s"]})
    if not table:
        raise SystemExit(f"no at*/sweep.csv under {root}")
    _write(root / "table.csv", table)
    methods = sorted({r["method"] for r in table}, reverse=True)
    ats = sorted({r["push_at_s"] for r in table})
    fig, axs = plt.subplots(1, len(methods), figsize=(5 * len(methods), 4), sharey=True, squeeze=False)
    for ax, m in zip(axs[0], methods):
        for at, colour in zip(ats, plt.cm.viridis(np.linspace(0, 0.9, len(ats)))):
            sel = sorted((r for r in table if r["method"] == m and r["push_at_s"] == at), key=lambda r: r["direction_deg"])
            d = [r["direction_deg"] for r in sel]
            ax.plot(d, [r["max_push_mps"] for r in sel], "o-", ms=3, color=colour, label=f"push {at:g} s into the step")
            ax.plot(d, [r["capture_limit_mps"] for r in sel], ":", color=colour)
        ax.set_title(f"{m} timing (dotted: capture limit)"); ax.set_xlabel("push direction [deg]")
    axs[0][0].set_ylabel("max recoverable push [m/s]"); axs[0][-1].legend(fontsize=7)
    fig.tight_layout(); fig.savefig(root / "table.png", dpi=100); plt.close(fig)


def refine_width(root: pathlib.Path) -> None:
    """Sweep folders of one spec but --refine-width (`gpu/refine_width.sh`, possibly stopped before the end):
    rounds.csv, the compute time of every stored round and finished method chunk; table.csv, per method and
    direction, the maximum push of every variant that finished that method (where any two differ); table.png."""
    runs = {}
    for d in sorted(root.glob("rw_*")):
        tag = d.name[3:]
        rounds = d / "chunks" / "rounds"
        runs[tag] = {"rounds": {f.stem: json.loads(f.read_text())["elapsed_s"] for f in sorted(rounds.glob("*_round*.json"))},
                     "chunks": {f.stem: json.loads(f.read_text()) for f in sorted((d / "chunks").glob("*_0000.json"))
                                if not f.stem.startswith("common_")}}
    if not runs:
        raise SystemExit(f"no rw_*/ under {root}")
    rows = []
    for tag, r in runs.items():
        for name, el in r["rounds"].items():
            method, _, rnd = name.split("_")
            rows.append({"variant": tag, "method": method, "part": rnd, "elapsed_s": round(el, 1)})
        for name, c in r["chunks"].items():
            rows.append({"variant": tag, "method": c["method"], "part": "chunk (references and every round)",
                         "elapsed_s": round(c["elapsed_s"], 1)})
    _write(root / "rounds.csv", rows)
    table = []
    for method in ("variable", "fixed"):
        have = {t: r["chunks"][f"{method}_0000"] for t, r in runs.items() if f"{method}_0000" in r["chunks"]}
        if len(have) < 2:
            continue
        first = next(iter(have.values()))
        for i, d in enumerate(first["directions_deg"]):
            v = {t: c["max_push_mps"][i] for t, c in have.items()}
            if len(set(v.values())) > 1:
                table.append({"method": method, "direction_deg": d, **{f"max_push_{t}_mps": x for t, x in v.items()},
                              "capture_limit_mps": round(first["capture_limit_mps"][i], 4)})
    if not table:
        raise SystemExit("no two variants finished the same method, or every row is equal")
    _write(root / "table.csv", table)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for method, marker in (("variable", "o"), ("fixed", "s")):
        have = {t: r["chunks"][f"{method}_0000"] for t, r in runs.items() if f"{method}_0000" in r["chunks"]}
        for t, c in have.items():
            ax.plot(c["directions_deg"], c["max_push_mps"], marker=marker, ms=2, lw=0.8, label=f"{method}, --refine-width {t}")
    ax.set_xlabel("push direction [deg]"); ax.set_ylabel("max recoverable push [m/s]"); ax.legend(fontsize=7)
    fig.tight_layout(); fig.savefig(root / "table.png", dpi=100); plt.close(fig)


def landing(root: pathlib.Path) -> None:
    """Max recoverable push per (size, method, direction) with the foot landing on the sample grid and at the
    planned duration (`--landing exact`), beside the capture limit; a plot per size."""
    runs = {}
    for run in sorted(root.glob("*_*/sweep.csv")):
        size, mode = run.parent.name.rsplit("_", 1)
        with open(run) as f:
            runs[size, mode] = {(r["method"], float(r["direction_deg"])): r for r in csv.DictReader(f)}
    sizes = sorted({s for s, m in runs if (s, "sample") in runs and (s, "exact") in runs})
    if not sizes:
        raise SystemExit(f"no <size>_sample and <size>_exact sweeps under {root}")
    table = []
    for size in sizes:
        a, b = runs[size, "sample"], runs[size, "exact"]
        for key in sorted(a, key=lambda k: (k[0] != "variable", k[1])):
            lim = float(b[key]["capture_limit_mps"])
            table.append({"size": size, "method": key[0], "direction_deg": key[1],
                          "max_push_sample_mps": float(a[key]["max_push_mps"]),
                          "max_push_exact_mps": float(b[key]["max_push_mps"]),
                          "capture_limit_mps": round(lim, 4),
                          "fraction_sample": round(float(a[key]["max_push_mps"]) / lim, 4),
                          "fraction_exact": round(float(b[key]["max_push_mps"]) / lim, 4)})
    _write(root / "table.csv", table)
    fig, axs = plt.subplots(1, len(sizes), figsize=(5.5 * len(sizes), 3.8), sharey=True, squeeze=False)
    for ax, size in zip(axs[0], sizes):
        for method, colour in (("variable", "tab:blue"), ("fixed", "tab:green")):
            sel = [r for r in table if r["size"] == size and r["method"] == method]
            d = [r["direction_deg"] for r in sel]
            ax.plot(d, [r["max_push_exact_mps"] for r in sel], "o-", ms=3, color=colour, label=f"{method}, exact landing")
            ax.plot(d, [r["max_push_sample_mps"] for r in sel], "x--", ms=3, color=colour, label=f"{method}, on the grid")
        ax.plot(d, [r["capture_limit_mps"] for r in sel], "k:", label="capture limit")
        ax.set_title(f"{size} size"); ax.set_xlabel("push direction [deg]")
    axs[0][0].set_ylabel("max recoverable push [m/s]"); axs[0][-1].legend(fontsize=7)
    fig.tight_layout(); fig.savefig(root / "table.png", dpi=100); plt.close(fig)


def _write(path: pathlib.Path, rows: list) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader(); w.writerows(rows)
    print(path)


if __name__ == "__main__":
    jobs = {"walks": walks, "window-tolerance": window_tolerance, "push-phase": push_phase, "refine-width": refine_width,
            "landing": landing}
    if len(sys.argv) != 3 or sys.argv[1] not in jobs:
        raise SystemExit(__doc__)
    jobs[sys.argv[1]](pathlib.Path(sys.argv[2]))
