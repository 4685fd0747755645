"""`flexjax tune`: tune the weights a1..a6 for the largest recoverable pushes (`tuning.tune`)."""

from __future__ import annotations

import argparse
import sys


def _floats(text: str) -> tuple:
    """Comma-separated numbers; "none" (or nothing) is none."""
    return () if text.strip() in ("", "none") else tuple(float(x) for x in text.split(",") if x.strip())


def build_parser() -> argparse.ArgumentParser:
    from flexjax.sweep_spec import METHODS
    from tuning.tune import TuneSpec

    d = TuneSpec()
    p = argparse.ArgumentParser(prog="flexjax tune",
                                description="tune the weights a1..a6 by gradients through the solve, against "
                                            "CMA-ES and random search on the same number of closed-loop rollouts")
    p.add_argument("--out", default="runs/tune", help="output folder (resumes the run it holds)")
    p.add_argument("--size", default=d.problem.size, choices=["herdt", "fine", "paper"])
    p.add_argument("--method", default=d.problem.method, choices=sorted(METHODS),
                   help="step decisions (the sweep's methods)")
    p.add_argument("--landing", default=d.problem.landing, choices=["sample", "exact"],
                   help="when the swing foot lands (flexjax sweep --landing): exact gives the gradient the landing times")
    p.add_argument("--v-ref", type=float, default=d.problem.v_ref[0], help="forward velocity reference m/s")
    p.add_argument("--train", default=",".join(f"{x:g}" for x in d.train_deg), help="training directions, deg")
    p.add_argument("--heldout", default=",".join(f"{x:g}" for x in d.heldout_deg), help="held-out directions, deg")
    p.add_argument("--heldout-push-at", default=",".join(f"{x:g}" for x in d.heldout_push_at_s),
                   help="held-out push phases, s after the step starts (comma-separated, or none): the final "
                        "comparison also pushes there, in every direction; the tuning pushes at the step's start")
    p.add_argument("--start", default="tracking", help="starting weights: 'tracking' or 'paper'")
    p.add_argument("--steps", type=int, default=d.steps, help="gradient iterations")
    p.add_argument("--lr", type=float, default=d.lr,
                   help="first step length in log-weights along the normalised gradient (decays to a fifth)")
    p.add_argument("--baselines", default=",".join(d.baselines),
                   help="black-box tuners on the same rollout budget: cmaes, random (comma-separated), or none")
    p.add_argument("--popsize", type=int, default=d.popsize, help="settings per black-box generation")
    p.add_argument("--eval-every", type=int, default=d.eval_every, help="gradient iterations per held-out evaluation")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--quiet", action="store_true")
    return p


def main(argv=None) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    from tuning import metric
    from tuning.tune import TuneSpec, tune

    a = build_parser().parse_args(argv)
    baselines = () if a.baselines.strip() in ("", "none") else tuple(b.strip() for b in a.baselines.split(","))
    spec = TuneSpec(problem=metric.Problem(size=a.size, method=a.method, v_ref=(a.v_ref, 0.0), landing=a.landing),
                    train_deg=_floats(a.train), heldout_deg=_floats(a.heldout),
                    heldout_push_at_s=_floats(a.heldout_push_at), start=a.start, steps=a.steps, lr=a.lr,
                    baselines=baselines, popsize=a.popsize, eval_every=a.eval_every, seed=a.seed)
    s = tune(spec, a.out, progress=not a.quiet)
    for n, r in s["settings"].items():
        print(f"{n:>9}: held-out mean v*/limit {r['heldout']['mean_fraction_of_limit']:.3f} "
              f"(min {r['heldout']['min_fraction_of_limit']:.3f}), training {r['train']['mean_fraction_of_limit']:.3f}"
              + "".join(f", pushed {p} s into the step {q['mean_fraction_of_limit']:.3f}" for p, q in r["phases"].items()))
    print(f"wrote {a.out}/params.json, curves.csv, curves.png, polar.png, summary.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
