"""How well the tuning surrogate ranks weight settings: its critical push v* (`tuning.surrogate`)
against the sweep's maximum recoverable push (`tuning.metric`, the bisection search) for random
weight settings in several directions; Spearman's rank correlation per direction and overall.

    python docs/experiments/surrogate_rank.py --out docs/results/surrogate_rank [--settings 50]

Writes table.csv (one row per setting and direction), summary.json and rank.png.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import scipy.stats  # noqa: E402

from flexjax.config import WEIGHT_SETS  # noqa: E402
from flexjax.files import atomic_json, atomic_write  # noqa: E402
from flexjax.machine import device_info  # noqa: E402
from tuning import metric, surrogate, tune  # noqa: E402


def spearman(a, b) -> float:
    """Spearman's rank correlation (average ranks for ties; NaN where either is constant)."""
    return float(scipy.stats.spearmanr(a, b).statistic)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--size", default="fine")
    ap.add_argument("--method", default="variable")
    ap.add_argument("--settings", type=int, default=50)
    ap.add_argument("--directions", default="0,45,90,135,180")
    ap.add_argument("--spread", type=float, default=2.0, help="log-weights uniform within tracking +- spread (a1..a5)")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    os.makedirs(a.out, exist_ok=True)
    problem = metric.Problem(size=a.size, method=a.method)
    dirs = np.array([float(x) for x in a.directions.split(",")])
    rng = np.random.default_rng(a.seed)
    base = np.log(np.asarray(WEIGHT_SETS["tracking"], float))
    theta = np.tile(base, (a.settings, 1))
    theta[:, :5] += rng.uniform(-a.spread, a.spread, size=(a.settings, 5))
    K, D = a.settings, dirs.size
    t0 = time.time()
    sspec = tune.TuneSpec(problem=problem).surrogate_spec()
    c = surrogate.critical_push(np.repeat(theta, D, axis=0), np.tile(dirs, K), problem.params(), problem.init(), sspec)
    t_sur = time.time() - t0
    t0 = time.time()
    ev = metric.evaluate(np.exp(theta), dirs, problem)
    t_true = time.time() - t0
    v_sur, v_true = c.v.reshape(K, D), ev.max_push
    rows = [{"setting": k, "direction_deg": float(dirs[d]), **{f"a{j + 1}": float(np.exp(theta[k, j])) for j in range(6)},
             "surrogate_v_mps": float(v_sur[k, d]), "true_v_mps": float(v_true[k, d]),
             "capture_limit_mps": float(ev.limit[k, d]), "smooth": bool(c.smooth.reshape(K, D)[k, d])}
            for k in range(K) for d in range(D)]

    def write(f):
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})

    atomic_write(os.path.join(a.out, "table.csv"), write, newline="")
    per = {f"{dirs[d]:g}": spearman(v_sur[:, d], v_true[:, d]) for d in range(D)}
    frac_s, frac_t = v_sur / ev.limit, v_true / ev.limit
    summary = {
        "problem": {"size": a.size, "method": a.method}, "settings": K, "directions_deg": dirs.tolist(),
        "spread": a.spread, "seed": a.seed,
        "spearman_per_direction": per,
        "spearman_mean_fraction": spearman(frac_s.mean(axis=1), frac_t.mean(axis=1)),
        "spearman_all_rows": spearman(v_sur.reshape(-1), v_true.reshape(-1)),
        "mean_abs_difference_mps": float(np.mean(np.abs(v_sur - v_true))),
        "surrogate_rollouts": c.rollouts, "true_rollouts": ev.rollouts,
        "surrogate_wall_s": t_sur, "true_wall_s": t_true,
        "true_above_limit": int(np.sum(v_true > ev.limit + 1e-9)),
        "machine": device_info(),
        "command": " ".join(["python", "docs/experiments/surrogate_rank.py", *(argv or sys.argv[1:])]),
    }
    atomic_json(os.path.join(a.out, "summary.json"), summary, indent=1)
    from flexjax import plots

    plt = plots.plt
    fig, axs = plt.subplots(1, D, figsize=(3 * D, 3), sharex=False)
    for d, ax in enumerate(np.atleast_1d(axs)):
        ax.plot(v_true[:, d], v_sur[:, d], "o", ms=3)
        lo, hi = min(v_true[:, d].min(), v_sur[:, d].min()), max(v_true[:, d].max(), v_sur[:, d].max())
        ax.plot([lo, hi], [lo, hi], "k--", lw=1)
        ax.set_title(f"{dirs[d]:g} deg, rho {per[f'{dirs[d]:g}']:.2f}", fontsize=9)
        ax.set_xlabel("sweep v* [m/s]")
    np.atleast_1d(axs)[0].set_ylabel("surrogate v* [m/s]")
    fig.tight_layout()
    plots.save(fig, os.path.join(a.out, "rank.png")); plt.close(fig)
    print(json.dumps({k: summary[k] for k in ("spearman_per_direction", "spearman_mean_fraction", "spearman_all_rows",
                                               "surrogate_wall_s", "true_wall_s")}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
