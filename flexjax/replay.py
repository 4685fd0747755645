"""One push trial of a sweep, simulated in full and explained (`flexjax replay`).

A sweep (`flexjax.sweep`) keeps only verdicts: its trials stop at their first failed sample and
hand their slot on (`flexjax.trials`). `replay` runs one trial of the same sweep (the same
`SweepSpec`: size, weights, v_ref, double-support form, recovery criteria, solver) from the initial
state to the end of its window with `flexjax.closed_loop`, next to the unpushed reference run, and
says why it is or is not recovered: the first sample of the window that rules recovery out and the
test it failed (`recovery.sample_failed`: a solve not SOLVED, a saturated CoP, a fall), or the
averaged velocity's distance from the reference's at the window's end. Its verdict and recovery
time are `recovery.assess`'s, which the sweep's trials reproduce (tests/test_trials.py), and
nothing counts as recovered where the reference itself fails, as in the sweep.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np

from flexjax import recovery
from flexjax.exceptions import ConfigError
from flexjax.qp import Status
from flexjax.closed_loop import Trajectory, simulate
from flexjax.search import batch_setup, limits, push_velocities
from flexjax.sweep_spec import METHODS, SweepSpec


@dataclasses.dataclass(frozen=True)
class Replay:
    """A replayed push trial (numpy arrays; K samples).

    Attributes:
        trajectory, reference: `Trajectory` (K, ...) of the pushed and the unpushed run.
        dv_mps: (2,) the push [m/s]. T_s: the sample time [s].
        push_index: sample of the push (K: the unpushed run never reached the push step, and
            nothing is pushed). window_end_index: last sample of the window.
        recovered: what the sweep counts: the pushed run passes `recovery.assess` and the reference
            passes its own tests (`reference_ok`). recovery_time_s: inf unless recovered.
        reference_ok: the unpushed run reached the push step, passed every sample test up to the
            window's end, and its K samples hold the window (the sweep's `AtPush`).
        window_complete: the K samples hold the whole window after the push (`recovery.window_complete`).
        deviation_mps: (K,) distance of the averaged CoM velocity from the reference's
            (`recovery.velocity_deviation`), tested against tol_mps at the window's end.
        failure, reference_failure: None, or the first sample that rules recovery out, of the
            pushed run within the window [push_index, window_end_index], of the reference up to
            window_end_index: {"sample", "t_s", "reasons"} (one or more of "solve <STATUS>",
            "CoP saturated by <d> m", "fell").
        capture_limit_mps: the capturability limit along this direction from the reference's state
            at the push (`flexjax.capture`; the sweep's own `capture_limits`), the bound no
            controller can beat; NaN if the reference never reached the push.
        timing_limit_mps: the same for the method's own step timing (`capture_limits` with
            config.timing: for fixed timing every step t_step; for variable timing the same number).
    """

    trajectory: Trajectory
    reference: Trajectory
    dv_mps: np.ndarray
    T_s: float
    push_index: int
    window_end_index: int
    recovered: bool
    recovery_time_s: float
    reference_ok: bool
    window_complete: bool
    deviation_mps: np.ndarray
    failure: dict | None
    reference_failure: dict | None
    capture_limit_mps: float
    timing_limit_mps: float

    def summary(self) -> dict:
        """The verdict as plain JSON-able values (None where the run never reached the push)."""
        pushed = self.push_index < len(self.trajectory.t)
        limit = self.capture_limit_mps
        return {"recovered": self.recovered, "recovery_time_s": self.recovery_time_s,
                "reference_ok": self.reference_ok, "window_complete": self.window_complete,
                "failure": self.failure, "reference_failure": self.reference_failure,
                "push_index": self.push_index if pushed else None,
                "push_time_s": self.push_index * self.T_s if pushed else None,
                "window_end_index": self.window_end_index if pushed else None,
                "window_end_time_s": self.window_end_index * self.T_s if pushed else None,
                "deviation_at_window_end_mps": float(self.deviation_mps[self.window_end_index]) if pushed else None,
                "capture_limit_mps": limit if pushed else None,
                "timing_limit_mps": self.timing_limit_mps if pushed else None,
                "push_over_capture_limit": (float(np.linalg.norm(self.dv_mps)) / limit if limit > 0 else math.inf)
                if pushed else None}


def _first_failure(tr: Trajectory, mask) -> dict | None:
    """The first sample where `mask` (K,) and `recovery.sample_failed`, and why, or None."""
    bad = np.asarray(recovery.sample_failed(tr.status, tr.cop_violation, tr.fallen)) & np.asarray(mask)
    if not bad.any():
        return None
    i = int(np.argmax(bad))
    reasons = []
    if int(tr.status[i]) != Status.SOLVED:
        reasons.append(f"solve {Status(int(tr.status[i])).name}")
    if float(tr.cop_violation[i]) > recovery.COP_TOL:
        reasons.append(f"CoP saturated by {float(tr.cop_violation[i]):.4g} m")
    if bool(tr.fallen[i]):
        reasons.append("fell")
    return {"sample": i, "t_s": float(tr.t[i]), "reasons": reasons}


def replay(spec: SweepSpec, method: str, direction_deg: float, push_mps: float) -> Replay:
    """Simulate one push trial of the sweep `spec` in full, with its reference, and explain its verdict.

    The trial is set up by the sweep's own code (`search.batch_setup`: validation, params in the
    sweep's dtype, the reference's push sample, `reference_ok` and capture limit; the push vector
    rounded as the sweep rounds it, `search.push_velocities`), then simulated from the initial state
    with `flexjax.simulate` and the sweep's plant; the reference is the unpushed run that the
    set-up simulated, the one the sweep's trials compare with.

    Args:
        spec: the sweep's `SweepSpec` (its directions, methods, resolution, v_max, chunking and
            slots do not matter here). method: "variable" or "fixed".
        direction_deg: push direction [deg] (90 = +x, 0 = -y). push_mps: push size [m/s], >= 0.

    Returns:
        `Replay`. Not differentiable (numpy results); differentiate `flexjax.closed_loop` itself.
    """
    if method not in METHODS:
        raise ConfigError(f"method {method!r} unknown; choose from {sorted(METHODS)}")
    if not (math.isfinite(direction_deg) and math.isfinite(push_mps) and push_mps >= 0):
        raise ConfigError(f"need a finite direction and a finite push >= 0, got {direction_deg!r} deg, {push_mps!r} m/s")
    if spec.dtype == "float64" and not jax.config.jax_enable_x64:
        raise ConfigError("a float64 replay needs 64-bit JAX (jax.config.update('jax_enable_x64', True))")
    config, params, crit = spec.config(method), spec.params(), spec.criteria()
    init = spec.init(config)
    bt = batch_setup([direction_deg], params, config, init, crit,  # validates params and state
                      keep_reference_runs=True, plant=spec.plant_model())
    K = bt.spec.K
    dv = push_velocities(bt, np.full((bt.Bp, 1), push_mps))[0, 0]
    first = lambda tree: jax.tree_util.tree_map(lambda a: np.asarray(a)[0], tree)  # the batch's one direction
    row = first(bt.params)
    push = recovery.push_of(dv, config, crit)
    tr = jax.tree_util.tree_map(np.asarray, simulate(init, row, config, K, push, bt.spec.plant))
    ref = first(bt.reference_runs)  # the sweep's own reference run
    rec, rt = recovery.assess(tr, ref, row, config, crit)
    i0 = int(np.asarray(bt.pool.i0)[0])
    i_end, n_avg = recovery.window_end(i0, K, row, config, crit, np)
    ref_ok = bool(bt.at_push.ok[0])
    limit, own = (float(x[0]) for x in limits(bt)) if i0 < K else (math.nan, math.nan)
    recovered = bool(rec) and ref_ok
    return Replay(trajectory=tr, reference=ref, dv_mps=np.asarray(dv), T_s=config.T, push_index=i0,
                  window_end_index=int(i_end), recovered=recovered,
                  recovery_time_s=float(rt) if recovered else math.inf, reference_ok=ref_ok,
                  window_complete=bool(recovery.window_complete(i0, K, row, config, crit, np)),
                  deviation_mps=np.asarray(recovery.velocity_deviation(tr.com_vel, ref.com_vel, n_avg)),
                  failure=_first_failure(tr, recovery.window_mask(i0, K, row, config, crit, np)),
                  reference_failure=_first_failure(ref, np.arange(K) <= int(i_end)), capture_limit_mps=limit, timing_limit_mps=own)
