"""Weight tuning for the largest recoverable pushes: gradients through the solve, against
black-box baselines given the same closed-loop rollouts.

The objective of a weight setting is the mean over the training directions of v*_d / L_d, v*_d the
maximum recoverable push in direction d and L_d that direction's capture limit at the starting
weights (fixed, so that no setting gains by moving its own limit). The gradient tuner climbs the
surrogate's v* (`tuning.surrogate`: a smooth viability margin, bisection, implicit gradient) over
the log-weights by steps of a given length along the normalised gradient (`optax.sgd` with a cosine
decay), and returns the best setting it evaluated. Not Adam: its per-coordinate scaling moves
weights whose gradient is all but zero (a4 and a5, |dJ| ~ 1e-4 against ~5e-2 for a2 and a3,
measured at the fine size) as far per step as those that matter, and so follows noise; the baselines climb the true metric (`tuning.metric`): CMA-ES (the
`cmaes` package) and random search, each stopped once it has simulated as many rollouts as the
gradient tuner did. Every tuner's progress is judged on held-out directions by the true metric.

Each stage checkpoints after every iteration (`checkpoint.json`, atomically), so an interrupted
run started again with the same spec resumes where it stopped and ends with the same result.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from flexjax.config import WEIGHT_SETS
from flexjax.exceptions import ConfigError
from flexjax.files import atomic_json
from tuning import metric, surrogate

NAMES = ("a1", "a2", "a3", "a4", "a5", "a6")


@dataclasses.dataclass(frozen=True)
class TuneSpec:
    """Everything that determines a tuning run (its hash keys the checkpoint).

    Attributes:
        problem: `tuning.metric.Problem` (size, timing mode, v_ref, recovery test).
        train_deg, heldout_deg: training and held-out push directions [deg] (90 = +x, 0 = -y).
        heldout_push_at_s: held-out push phases [s after the step starts]: the tuning pushes at
            the start of a step only (`problem.push_at_s` = 0), and the final comparison also pushes
            at each of these, in every direction (training and held-out). Each a whole number of
            samples, > 0 and before the nominal step ends.
        start: the starting weights, a name of `flexjax.config.WEIGHT_SETS` or 6 numbers.
        tuned: indices (0-based) of the weights a1..a6 that are tuned. a6 is left out by default:
            the plan's step-duration optimum does not depend on it (its gradient is exactly 0).
        steps: gradient iterations. lr: the first step's length in log-weights (Euclidean), decaying
            to a fifth of it by the last (cosine).
        bound: the log-weights stay within start +- bound (a factor e^bound either way).
        seed: seed of the black-box baselines.
        baselines: black-box tuners to run on the same rollout budget ("cmaes", "random").
        popsize: settings per black-box generation.
        eval_every: gradient iterations between two held-out evaluations (and the last one).
    """

    problem: metric.Problem = metric.Problem()
    train_deg: tuple = (0.0, 45.0, 90.0, 135.0, 180.0)
    heldout_deg: tuple = (22.5, 67.5, 112.5, 157.5)
    heldout_push_at_s: tuple = (0.1, 0.3)
    start: object = "tracking"
    tuned: tuple = (0, 1, 2, 3, 4)
    steps: int = 12
    lr: float = 0.3
    bound: float = 4.0
    seed: int = 0
    baselines: tuple = ("cmaes", "random")
    popsize: int = 6
    eval_every: int = 4

    def __post_init__(self):
        for name in ("train_deg", "heldout_deg"):
            v = tuple(float(d) for d in getattr(self, name))
            if not v or not all(math.isfinite(d) for d in v):
                raise ConfigError(f"{name} must be a non-empty sequence of finite directions [deg]")
            object.__setattr__(self, name, v)
        if set(self.train_deg) & set(self.heldout_deg):
            raise ConfigError(f"held-out directions {sorted(set(self.train_deg) & set(self.heldout_deg))} are also "
                              f"training directions")
        if self.problem.push_at_s != 0.0:
            raise ConfigError(f"the surrogate trains on pushes at the start of a step: problem.push_at_s must be 0, "
                              f"got {self.problem.push_at_s} (held-out phases go in heldout_push_at_s)")
        phases = tuple(float(p) for p in self.heldout_push_at_s)
        if len(set(phases)) != len(phases) or 0.0 in phases:
            raise ConfigError(f"held-out push phases {phases} must differ from each other and from the training "
                              f"phase 0 s")
        for p in phases:
            self.phase_problem(p)  # a whole number of samples, inside the nominal step
        object.__setattr__(self, "heldout_push_at_s", phases)
        object.__setattr__(self, "start", tuple(float(w) for w in self.start_weights()))
        tuned = tuple(sorted(set(int(i) for i in self.tuned)))
        if not tuned or tuned[0] < 0 or tuned[-1] > 5:
            raise ConfigError(f"tuned must name weights by index 0..5 (a1..a6), got {self.tuned}")
        object.__setattr__(self, "tuned", tuned)
        for name, low in (("steps", 1), ("popsize", 4), ("eval_every", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < low:
                raise ConfigError(f"{name} must be an integer >= {low}, got {v!r}")
        for name in ("lr", "bound"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be a finite number > 0, got {v!r}")
        for b in self.baselines:
            if b not in ("cmaes", "random"):
                raise ConfigError(f"baseline {b!r} unknown; choose from 'cmaes', 'random'")
        object.__setattr__(self, "baselines", tuple(self.baselines))

    def start_weights(self) -> np.ndarray:
        s = self.start
        if isinstance(s, str):
            if s not in WEIGHT_SETS:
                raise ConfigError(f"start weights {s!r} unknown; choose one of {sorted(WEIGHT_SETS)} or give 6 numbers")
            s = WEIGHT_SETS[s]
        w = np.asarray(s, float)
        if w.shape != (6,) or not np.all(np.isfinite(w)) or np.any(w <= 0):
            raise ConfigError(f"start weights must be 6 finite numbers > 0, got {s!r}")
        return w

    def phase_problem(self, push_at_s: float) -> metric.Problem:
        """The problem with the push `push_at_s` [s] after its step starts (a held-out phase)."""
        return dataclasses.replace(self.problem, push_at_s=push_at_s)

    def key(self) -> str:
        d = dataclasses.asdict(self)
        for name, default in (("landing", "sample"), ("push_at_s", 0.0)):
            if d["problem"][name] == default:
                del d["problem"][name]  # the default keys a run as it did without the option
        blob = json.dumps(d, sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def surrogate_spec(self) -> surrogate.SurrogateSpec:
        p = self.problem
        return surrogate.SurrogateSpec(p.config(), t_step=float(p.params().t_step), push_step=p.push_step,
                                       window_s=p.window_s, tol_mps=p.tol_mps, v_max=p.v_max_mps)


def _bar(stage, i, n, text, stream=sys.stderr):
    w = 24
    f = int(w * i / max(n, 1))
    stream.write(f"\r{stage:>8} [{'#' * f}{'.' * (w - f)}] {i}/{n}  {text}")
    stream.flush()
    if i >= n:
        stream.write("\n")


class _Checkpoint:
    """The run's state in out_dir/checkpoint.json, rewritten atomically after every iteration."""

    def __init__(self, out_dir, key):
        self.path, self.key = os.path.join(out_dir, "checkpoint.json"), key
        self.state = {"key": key}
        if os.path.exists(self.path):
            with open(self.path) as f:
                old = json.load(f)
            if old.get("key") != key:
                raise ConfigError(f"{out_dir} holds another tuning run (key {old.get('key')}; this one is {key}): "
                                  f"give it another output folder, or delete that one")
            self.state = old

    def get(self, name, default=None):
        return self.state.get(name, default)

    def put(self, **kw):
        self.state.update(kw)
        atomic_json(self.path, self.state, indent=1)


def _objective(ev: metric.Evaluation, limits) -> np.ndarray:
    """(K,) mean over directions of v* / L."""
    return np.mean(ev.max_push / limits[None, :], axis=1)


def weights_of(spec: TuneSpec, x) -> np.ndarray:
    """(K, 6) weights of the tuned log-weights x (K, len(tuned)), the others at the start."""
    theta = np.tile(np.log(spec.start_weights()), (x.shape[0], 1))
    theta[:, list(spec.tuned)] = x
    return np.exp(theta)


def tune(spec: TuneSpec, out_dir: str, progress: bool = True) -> dict:
    """Run (or resume) the tuning and write its outputs into out_dir:

    * `params.json`: the tuned weights ({"weights": [a1..a6]}, for `flexjax sweep --weights`);
    * `curves.csv` / `curves.png`: held-out objective against rollouts and wall time, per tuner;
    * `polar.png`: the held-out and training maximum push per direction, start against tuned,
      with the capture limit;
    * `summary.json`: the spec, every tuner's result and what each measured.

    Returns the summary dict.
    """
    os.makedirs(out_dir, exist_ok=True)
    t_run = time.time()
    ck = _Checkpoint(out_dir, spec.key())
    problem = spec.problem
    start = spec.start_weights()
    x0 = np.log(start)[list(spec.tuned)]
    lo_x, hi_x = x0 - spec.bound, x0 + spec.bound
    say = (lambda *a: _bar(*a)) if progress else (lambda *a: None)

    # the start's true metric on both direction sets, which fixes the normalising limits
    if ck.get("start_eval") is None:
        ev_t = metric.evaluate(start[None], spec.train_deg, problem)
        ev_h = metric.evaluate(start[None], spec.heldout_deg, problem)
        ck.put(start_eval={"train": ev_t.max_push[0].tolist(), "train_limit": ev_t.limit[0].tolist(),
                           "heldout": ev_h.max_push[0].tolist(), "heldout_limit": ev_h.limit[0].tolist()})
    se = ck.get("start_eval")
    lim_t, lim_h = np.asarray(se["train_limit"]), np.asarray(se["heldout_limit"])
    heldout = lambda w: _objective(metric.evaluate(w, spec.heldout_deg, problem), lim_h)
    start_held = float(np.mean(np.asarray(se["heldout"]) / lim_h))

    # 1) gradient tuner: normalised gradient ascent on the surrogate's mean v* / L over the training directions
    import optax

    sspec = spec.surrogate_spec()
    params, init = problem.params(), problem.init()
    opt = optax.sgd(optax.cosine_decay_schedule(spec.lr, spec.steps, alpha=0.2))
    g = ck.get("gradient") or {"i": 0, "x": x0.tolist(), "opt": None, "rollouts": 0, "wall_s": 0.0,
                                "curve": [[0, 0.0, start_held]], "train": [], "best_x": x0.tolist(), "best_J": None}
    x = np.asarray(g["x"])
    state = opt.init(jnp.asarray(x))
    if g["opt"] is not None:
        state = jax.tree_util.tree_unflatten(jax.tree_util.tree_structure(state),
                                             [jnp.asarray(a) for a in g["opt"]])
    B = len(spec.train_deg)
    while g["i"] < spec.steps:
        t0 = time.time()
        theta = np.tile(np.log(weights_of(spec, x[None])[0]), (B, 1))
        c = surrogate.critical_push(theta, spec.train_deg, params, init, sspec)
        J = float(np.mean(c.v / lim_t))
        if g["best_J"] is None or J > g["best_J"]:
            g["best_J"], g["best_x"] = J, x.tolist()
        if g["i"] == 0:  # dv*/dtheta per training direction at the start: which weights matter where
            g["sensitivity"] = c.grad.tolist()
        dJ = np.mean(c.grad / lim_t[:, None], axis=0)[list(spec.tuned)]
        norm = float(np.linalg.norm(dJ))
        upd, state = opt.update(jnp.asarray(-dJ / norm if norm > 0 else 0.0 * dJ), state)  # ascent
        x = np.clip(np.asarray(optax.apply_updates(jnp.asarray(x), upd)), lo_x, hi_x)
        g["i"] += 1
        g["rollouts"] += c.rollouts
        g["train"].append([g["i"], g["rollouts"], J])
        g["wall_s"] += time.time() - t0  # the tuner's own time; the held-out evaluation's is not counted
        if g["i"] % spec.eval_every == 0 or g["i"] == spec.steps:
            best = np.asarray(g["best_x"])[None]
            g["curve"].append([g["rollouts"], g["wall_s"], float(heldout(weights_of(spec, best))[0])])
        g["x"], g["opt"] = x.tolist(), [np.asarray(a).tolist() for a in jax.tree_util.tree_leaves(state)]
        ck.put(gradient=g)
        say("gradient", g["i"], spec.steps, f"surrogate objective {J:.4f}  rollouts {g['rollouts']}")
    budget = g["rollouts"]

    # 2) black-box baselines on the true metric, on the same rollout budget
    for kind in spec.baselines:
        b = ck.get(kind) or {"gen": 0, "rollouts": 0, "wall_s": 0.0, "best_x": x0.tolist(), "best_J": None,
                             "curve": [[0, 0.0, start_held]], "evals": []}
        rng = np.random.default_rng(spec.seed)
        cma = None
        if kind == "cmaes":
            from cmaes import CMA

            cma = CMA(mean=x0.copy(), sigma=0.5, bounds=np.stack([lo_x, hi_x], axis=1), seed=spec.seed,
                      population_size=spec.popsize)
            for gen in b["evals"]:  # replay the stored generations (the same asks and tells)
                xs = np.asarray([cma.ask() for _ in range(spec.popsize)])
                cma.tell([(xi, -Ji) for xi, Ji in zip(xs, gen["J"])])
        else:
            for _ in b["evals"]:
                rng.uniform(lo_x, hi_x, size=(spec.popsize, x0.size))
        while b["rollouts"] < budget:
            t0 = time.time()
            xs = (np.asarray([cma.ask() for _ in range(spec.popsize)]) if cma is not None
                  else rng.uniform(lo_x, hi_x, size=(spec.popsize, x0.size)))
            ev = metric.evaluate(weights_of(spec, xs), spec.train_deg, problem)
            J = _objective(ev, lim_t)
            if cma is not None:
                cma.tell([(xi, -Ji) for xi, Ji in zip(xs, J)])
            b["gen"] += 1
            b["rollouts"] += ev.rollouts
            b["evals"].append({"J": J.tolist()})
            k = int(np.argmax(J))
            if b["best_J"] is None or J[k] > b["best_J"]:
                b["best_J"], b["best_x"] = float(J[k]), xs[k].tolist()
            b["wall_s"] += time.time() - t0
            h = float(heldout(weights_of(spec, np.asarray(b["best_x"])[None]))[0])
            b["curve"].append([b["rollouts"], b["wall_s"], h])
            ck.put(**{kind: b})
            say(kind, min(b["rollouts"], budget), budget, f"best training objective {b['best_J']:.4f}")
    if "run_s" not in ck.state:  # wall time of the invocation that finished the tuners (a resumed run: its last part)
        ck.put(run_s=time.time() - t_run)
    return _finish(spec, ck, out_dir)


def _finish(spec: TuneSpec, ck: _Checkpoint, out_dir: str) -> dict:
    """The outputs of a finished run (from its checkpoint alone)."""
    from tuning import report

    return report.write(spec, ck, out_dir)
