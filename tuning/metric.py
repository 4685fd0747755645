"""The true, non-differentiable robustness metric of weight settings, batched: the sweep's
maximum recoverable push (`flexjax.search`) for K settings x D directions in one batched search,
with the closed-loop rollouts it simulated counted (the budget the tuners are compared on)."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from flexjax import recovery, search
from flexjax.config import Params
from flexjax.exceptions import ConfigError
from flexjax.gait import GaitState
from flexjax.sweep_spec import METHODS, SweepSpec


@dataclasses.dataclass(frozen=True)
class Problem:
    """What is tuned against: the problem size, the timing mode, the walking reference and the
    recovery test of the sweep (static, hashable).

    Attributes:
        size: "herdt", "fine" or "paper" (`flexjax.scenarios.SIZES`).
        method: the step decisions, a method of `flexjax.sweep_spec.METHODS` ("variable", "fixed",
            "search", "search_swing", "exact").
        v_ref: (2,) walking velocity reference [m/s].
        window_s, tol_mps, push_step: `flexjax.recovery.RecoveryCriteria`.
        resolution_mps, v_max_mps: the search's resolution and upper end [m/s].
        landing: `MPCConfig.landing` ("sample", or "exact": the landing time, and so the step
            duration, reaches the closed loop continuously; methods "variable" and "fixed").
        push_at_s: the push comes this long after its step starts [s] (`RecoveryCriteria.push_at_s`:
            a whole number of samples, before the nominal step ends).
    """

    size: str = "fine"
    method: str = "variable"
    v_ref: tuple = (0.4, 0.0)
    window_s: float = 6.0
    tol_mps: float = 0.05
    push_step: int = 4
    resolution_mps: float = 0.01
    v_max_mps: float = 1.5
    landing: str = "sample"
    push_at_s: float = 0.0

    def __post_init__(self):
        if self.method not in METHODS:
            raise ConfigError(f"method must be one of {sorted(METHODS)}, got {self.method!r}")
        object.__setattr__(self, "v_ref", tuple(float(v) for v in self.v_ref))
        self.sweep  # validates the size, the reference, the recovery test and the push time as the sweep does

    @functools.cached_property
    def sweep(self) -> SweepSpec:
        """The `flexjax sweep` whose table this problem's metric reproduces (one method; the sweep's
        scenario, criteria and initial state are the metric's, so the two cannot drift apart)."""
        return SweepSpec(methods=(self.method,), size=self.size, v_ref=self.v_ref, window_s=self.window_s,
                         tol_mps=self.tol_mps, push_step=self.push_step, resolution_mps=self.resolution_mps,
                         v_max_mps=self.v_max_mps, landing=self.landing, push_at_s=self.push_at_s)

    def config(self):
        return self.sweep.config(self.method)

    def params(self, weights=None) -> Params:
        """The sweep's `Params` with `weights` (6,) (default: the sweep's, "tracking")."""
        p = self.sweep.params()
        return p if weights is None else p.replace(weights=np.asarray(weights, float))

    def criteria(self) -> recovery.RecoveryCriteria:
        return self.sweep.criteria()

    def init(self) -> GaitState:
        return self.sweep.init(self.config())


@dataclasses.dataclass(frozen=True)
class Evaluation:
    """The true metric of K settings in D directions (numpy arrays).

    Attributes:
        max_push: (K, D) maximum recoverable push [m/s]. limit: (K, D) capture limit [m/s] of each
            run's own state at the push, for the decisions the method may take (with the swing choice,
            either foot stepping; otherwise the alternating feet's limit, also for fixed timing).
            rollouts: closed-loop trials simulated.
    """

    max_push: np.ndarray
    limit: np.ndarray
    rollouts: int


def evaluate(weights, directions_deg, problem: Problem, progress=None) -> Evaluation:
    """The maximum recoverable push of K weight settings (K, 6) in D directions [deg]: one batched
    search over the K x D rows (`flexjax.search.search_batch`), every row independent of the others
    (the same numbers as K separate sweeps)."""
    w = np.asarray(weights, float)
    if w.ndim != 2 or w.shape[1] != 6:
        raise ConfigError(f"weights must have shape (K, 6), got {w.shape}")
    dirs = np.asarray(directions_deg, float).reshape(-1)
    K, D = w.shape[0], dirs.shape[0]
    params = problem.params().replace(weights=np.repeat(w, D, axis=0))
    bt = search.batch_setup(np.tile(dirs, K), params, problem.config(), problem.init(), problem.criteria())
    count = [0]

    def rounds(i, mags, want, compute):
        count[0] += int(np.sum(want)) * mags.shape[1]
        return compute()

    r = search.search_batch(bt, problem.resolution_mps, problem.v_max_mps, 1, None, progress, rounds=rounds)
    limit = r.timing_limit_mps if problem.config().swing_choice else r.capture_limit_mps
    return Evaluation(max_push=r.max_push_mps.reshape(K, D), limit=limit.reshape(K, D), rollouts=count[0])
