"""One push trial of a sweep, simulated in full and explained (`flexjax replay`).

A sweep (`flexjax.sweep`) keeps only verdicts: its trials stop at their first failed sample and
hand their slot on (`flexjax.trials`). `replay` runs one trial of the same sweep (the same
`SweepSpec`: size, weights, v_ref, double-support form, recovery criteria, solver) from the initial
state to the end of its window with `flexjax.simulate`, next to the unpushed reference run, and
says why it is or is not recovered: the first sample of the window that rules recovery out and the
test it failed (`recovery.sample_failed`: a solve not SOLVED, a saturated CoP, a fall), or the
averaged velocity's distance from the reference's at the window's end. Its verdict and recovery
time are `recovery.assess`'s, which the sweep's trials reproduce (tests/test_trials.py), and
nothing counts as recovered where the reference itself fails, as in the sweep.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from flexjax import capture, recovery
from flexjax.exceptions import ConfigError
from flexjax.qp import Status
from flexjax.simulate import Push, Trajectory, simulate
from flexjax.sweep import METHODS, SweepSpec, _at_push, capture_limits
from flexjax.trials import TrialSpec


@dataclasses.dataclass(frozen=True)
class Replay:
    """A replayed push trial (numpy arrays; K samples).

    Attributes:
        trajectory, reference: `Trajectory` (K, ...) of the pushed and the unpushed run.
        dv_mps: (2,) the push [m/s]. push_index: sample of the push (K: the run never reached the
            push step). window_end_index: last sample of the window.
        recovered: what the sweep counts (the pushed run passes `recovery.assess` and the reference
            passes its own tests, `reference_ok`). recovery_time_s: inf unless recovered.
        reference_ok: the unpushed run passed every sample test up to the window's end and its K
            samples hold the window (`sweep._at_push`).
        deviation_mps: (K,) distance of the averaged CoM velocity from the reference's
            (`recovery.velocity_deviation`), tested against tol_mps over the window.
        failure: None, or the first sample of the window [push_index, window_end_index] that rules
            recovery out: {"sample", "t_s", "reasons"} (one or more of "solve <STATUS>", "CoP saturated
            by <d> m", "fell").
        capture_limit_mps: the capturability limit along this direction from the reference's state
            at the push (`flexjax.capture`), the bound no controller can beat.
    """

    trajectory: Trajectory
    reference: Trajectory
    dv_mps: np.ndarray
    push_index: int
    window_end_index: int
    recovered: bool
    recovery_time_s: float
    reference_ok: bool
    deviation_mps: np.ndarray
    failure: dict | None
    capture_limit_mps: float

    def summary(self) -> dict:
        """The verdict as plain JSON-able values."""
        T = float(self.trajectory.t[1] - self.trajectory.t[0])
        i_end = self.window_end_index
        return {"recovered": self.recovered, "recovery_time_s": self.recovery_time_s,
                "reference_ok": self.reference_ok, "failure": self.failure,
                "push_index": self.push_index, "push_time_s": self.push_index * T,
                "window_end_index": i_end, "window_end_time_s": i_end * T,
                "deviation_at_window_end_mps": float(self.deviation_mps[min(i_end, len(self.deviation_mps) - 1)]),
                "capture_limit_mps": self.capture_limit_mps,
                "push_over_capture_limit": float(np.linalg.norm(self.dv_mps)) / self.capture_limit_mps
                if self.capture_limit_mps > 0 else math.inf}


@functools.partial(jax.jit, static_argnums=(2, 3))
def _runs(init, params, config, K, dv, step):
    """The pushed run (push dv at the start of step `step`) and the unpushed one, as one vmapped
    `simulate` (one compilation for both)."""
    run = lambda d, s: simulate(init, params, config, K, Push(dv=d, step=s, k=jnp.asarray(0)))
    return jax.vmap(run)(jnp.stack([dv, jnp.zeros_like(dv)]), jnp.stack([step, jnp.asarray(-1)]))


def replay(spec: SweepSpec, method: str, direction_deg: float, push_mps: float) -> Replay:
    """Simulate one push trial of the sweep `spec` in full, with its reference, and explain its verdict.

    Args:
        spec: the sweep's `SweepSpec` (its directions, resolution, v_max, chunking and slots do
            not matter here). method: one of `spec.methods`' names ("variable" or "fixed").
        direction_deg: push direction [deg] (90 = +x, 0 = -y). push_mps: push size [m/s], >= 0.

    Returns:
        `Replay`. Not differentiable (numpy results); differentiate `flexjax.simulate` itself.
    """
    if method not in METHODS:
        raise ConfigError(f"method {method!r} unknown; choose from {sorted(METHODS)}")
    if not (math.isfinite(direction_deg) and math.isfinite(push_mps) and push_mps >= 0):
        raise ConfigError(f"need a finite direction and a finite push >= 0, got {direction_deg!r} deg, {push_mps!r} m/s")
    if spec.dtype == "float64" and not jax.config.jax_enable_x64:
        raise ConfigError("a float64 replay needs 64-bit JAX (jax.config.update('jax_enable_x64', True))")
    config, params, crit = spec.config(method), spec.params(), spec.criteria()
    init = spec.init(config)
    K = recovery.n_samples(float(np.max(np.asarray(params.t_step))), config, crit)
    dtype = jnp.dtype(spec.dtype)
    e = np.asarray(capture.push_direction(np.asarray([direction_deg], float)))[0]
    dv = jnp.asarray(e * push_mps, dtype)
    both = _runs(init, params, config, K, dv, jnp.asarray(crit.push_step))
    tr, ref = (jax.tree_util.tree_map(lambda a, i=i: np.asarray(a[i]), both) for i in (0, 1))
    rec, rt = recovery.assess(tr, ref, params, config, crit)
    i0 = int(recovery.push_index(ref, crit.push_step))
    i_end, n_avg = recovery.window_end(i0, K, params, config, crit)
    i_end = int(i_end)
    at = _at_push(jax.tree_util.tree_map(lambda a: a[None], ref), np.asarray([i0]),
                  jax.tree_util.tree_map(lambda a: np.asarray(a)[None], params), TrialSpec(config, crit, K))
    ref_ok = bool(at["ok"][0])
    limit = float(capture_limits([direction_deg], at, jax.tree_util.tree_map(lambda a: np.asarray(a)[None], params))[0])
    failed = np.asarray(recovery.sample_failed(tr.status, tr.cop_violation, tr.fallen))
    in_window = (np.arange(K) >= i0) & (np.arange(K) <= i_end)
    failure = None
    if (failed & in_window).any():
        i = int(np.argmax(failed & in_window))
        reasons = []
        if int(tr.status[i]) != Status.SOLVED:
            reasons.append(f"solve {Status(int(tr.status[i])).name}")
        if float(tr.cop_violation[i]) > recovery.COP_TOL:
            reasons.append(f"CoP saturated by {float(tr.cop_violation[i]):.4g} m")
        if bool(tr.fallen[i]):
            reasons.append("fell")
        failure = {"sample": i, "t_s": float(tr.t[i]), "reasons": reasons}
    recovered = bool(rec) and ref_ok
    return Replay(trajectory=tr, reference=ref, dv_mps=np.asarray(dv), push_index=i0, window_end_index=i_end,
                  recovered=recovered, recovery_time_s=float(rt) if recovered else math.inf, reference_ok=ref_ok,
                  deviation_mps=np.asarray(recovery.velocity_deviation(tr.com_vel, ref.com_vel, n_avg)),
                  failure=failure, capture_limit_mps=limit)
