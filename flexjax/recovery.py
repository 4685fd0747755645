"""Recovered or not, and the recovery time, of a pushed run against its unpushed reference (the
search for the maximum recoverable push that uses them is `flexjax.search.max_recoverable_push`).

Definitions (documented in the README):

* The reference is the same robot's unpushed run over the same time window (not v_ref: a sluggish
  gait would otherwise count a forward push as help).
* Velocities are compared as centred moving averages over two nominal steps (2 t_step), which
  removes the lateral sway of walking and the phase shift that step timing introduces.
* recovered: over the window after the push, every solve succeeded, the realised CoP never had to
  be saturated (it stayed in the support region), the capture point stayed in the viable region of
  the step limits (`flexjax.capture`), and at the end of the window the averaged CoM velocity is
  within `tol` (Euclidean, m/s) of the unpushed run's.
* recovery time: time from the push until the averaged velocity returns to, and stays within,
  `tol` of the unpushed run's.
* maximum recoverable push (`flexjax.sweep`): a coarse grid over (0, v_max] refined by bisection
  per direction, assuming the recoverable set is an interval [0, v*] along each direction; the
  result is the largest push verified as recovered, within `resolution` of the boundary.
"""

from __future__ import annotations

import dataclasses
import math
import numbers

import jax.numpy as jnp

from flexjax.config import MPCConfig, Params
from flexjax.exceptions import ConfigError
from flexjax.qp import Status
from flexjax.closed_loop import Push, Trajectory

COP_TOL = 1e-6  # [m] commanded minus realised CoP beyond which the CoP counts as saturated


@dataclasses.dataclass(frozen=True)
class RecoveryCriteria:
    """Static settings of the recovery test.

    Attributes:
        window_s: time after the push over which the robot must stay up and recover [s].
        tol_mps: velocity tolerance against the unpushed run [m/s].
        push_step: the push is applied in this step (0-based: 4 is the paper's 5th step).
        push_at_s: ... this long after the step starts [s] (0: at its first sample, in double
            support, as in the paper); a whole number of samples of the loop's period, less than
            the nominal step duration (`push_sample`).
    """

    window_s: float = 6.0
    tol_mps: float = 0.05
    push_step: int = 4
    push_at_s: float = 0.0

    def __post_init__(self):
        for name in ("window_s", "tol_mps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not (math.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be a finite number > 0, got {v!r}")
        if isinstance(self.push_step, bool) or not isinstance(self.push_step, numbers.Integral) or self.push_step < 0:
            raise ConfigError(f"push_step must be an integer >= 0 (0-based step index), got {self.push_step!r}")
        v = self.push_at_s
        if isinstance(v, bool) or not isinstance(v, numbers.Real) or not (math.isfinite(v) and v >= 0):
            raise ConfigError(f"push_at_s must be a finite number >= 0 [s], got {v!r}")


def window_samples(config: MPCConfig, crit: RecoveryCriteria) -> int:
    """Samples of the window after the push: window_s / T, which must be a whole number >= 1
    (ConfigError otherwise: a window of no sample would test only the push sample, and one
    rounded to samples would be tabled with a length it does not have)."""
    ratio = crit.window_s / config.T
    n = int(round(ratio))
    if n < 1 or abs(ratio - n) > 1e-9 * max(1.0, ratio):
        raise ConfigError(f"window_s {crit.window_s} s must be a whole number >= 1 of samples of T = {config.T} s")
    return n


def push_sample(config: MPCConfig, crit: RecoveryCriteria, params_t_step: float | None = None) -> int:
    """The sample within its step at which the push comes: push_at_s / T, which must be a whole
    number, and (given the nominal step duration `params_t_step` [s]) less than the nominal step's
    samples, so that the step is still under way (ConfigError otherwise)."""
    ratio = crit.push_at_s / config.T
    k = int(round(ratio))
    if abs(ratio - k) > 1e-9 * max(1.0, ratio):
        raise ConfigError(f"push_at_s {crit.push_at_s} s must be a whole number of samples of T = {config.T} s")
    if params_t_step is not None and k >= _nominal_samples(params_t_step, config):
        raise ConfigError(f"push_at_s {crit.push_at_s} s must come before the nominal step of {params_t_step} s ends")
    return k


def push_of(dv, config: MPCConfig, crit: RecoveryCriteria) -> Push:
    """The `Push` of velocity change dv (2,) [m/s] that the criteria describe (step `push_step`,
    its sample `push_sample`)."""
    return Push(dv=jnp.asarray(dv), step=jnp.asarray(crit.push_step), k=jnp.asarray(push_sample(config, crit)))


def _nominal_samples(params_t_step: float, config: MPCConfig) -> int:
    return max(1, int(round(params_t_step / config.T)))


def n_samples(params_t_step: float, config: MPCConfig, crit: RecoveryCriteria) -> int:
    """Samples to simulate: up to the nominal push sample (steps of the nominal duration rounded to
    samples, and the push's sample within its step) plus one nominal step to spare (the unpushed
    steps of variable timing may run longer), the window, and half an averaging window
    (`window_complete` tells whether they sufficed)."""
    n_nom = _nominal_samples(params_t_step, config)
    return (crit.push_step + 1) * n_nom + push_sample(config, crit, params_t_step) + window_samples(config, crit) \
        + n_nom + 2


def _centred_average(v, n: int):
    """Centred moving average over n samples along axis 0 (edges: shorter windows)."""
    K = v.shape[0]
    c = jnp.concatenate([jnp.zeros((1,) + v.shape[1:], v.dtype), jnp.cumsum(v, axis=0)])
    i = jnp.arange(K)
    lo = jnp.clip(i - n // 2, 0, K)
    hi = jnp.clip(i - n // 2 + n, 0, K)
    return (c[hi] - c[lo]) / (hi - lo)[:, None]


def velocity_deviation(com_vel, ref_com_vel, n_avg):
    """(K,) |v_avg - v_ref_avg| [m/s]: the Euclidean distance between the centred moving averages
    over n_avg samples of a run's CoM velocity and its reference's ((K, 2) each), which the
    recovery test holds against `tol_mps`. Differentiable where the runs coincide too (zero gradient
    there, where the norm's own would be NaN)."""
    sq = jnp.sum((_centred_average(com_vel, n_avg) - _centred_average(ref_com_vel, n_avg)) ** 2, axis=-1)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def push_index(ref: Trajectory, push_step: int, push_k: int = 0):
    """Sample at which the push is applied: sample `push_k` (`push_sample`) of step `push_step` in
    the unpushed run (its number of samples K where the run never gets there)."""
    hit = (ref.step_index == push_step) & (ref.k == push_k)
    return jnp.where(jnp.any(hit), jnp.argmax(hit), ref.t.shape[0])


def window_end(i0, K: int, params: Params, config: MPCConfig, crit: RecoveryCriteria, xp=jnp):
    """Last sample of the window after the push at sample i0, and the averaging length n_avg (ints;
    the window is cut short where K samples do not hold it: `window_complete`)."""
    n_avg = xp.maximum(1, xp.round(2 * xp.asarray(params.t_step) / config.T)).astype(xp.int32)
    return xp.minimum(i0 + window_samples(config, crit), K - 1 - n_avg // 2), n_avg


def window_mask(i0, K: int, params: Params, config: MPCConfig, crit: RecoveryCriteria, xp=jnp):
    """(K,) bool: the samples of the window after the push at i0, [i0, `window_end`], over which
    every sample must pass (`sample_failed`)."""
    i_end, _ = window_end(i0, K, params, config, crit, xp)
    idx = xp.arange(K)
    return (idx >= i0) & (idx <= i_end)


def window_complete(i0, K: int, params: Params, config: MPCConfig, crit: RecoveryCriteria, xp=jnp):
    """bool: K samples hold the whole window after the push at i0 and its averaging."""
    i_end, _ = window_end(i0, K, params, config, crit, xp)
    return (i0 < K) & (i_end - i0 == window_samples(config, crit))


def sample_failed(status, cop_violation, fallen):
    """bool: this sample rules recovery out (a solve failed, the CoP was saturated, or the robot fell)."""
    return (status != Status.SOLVED) | (cop_violation > COP_TOL) | fallen


def verdict(com_vel, failed, ref_com_vel, i0, params: Params, config: MPCConfig, crit: RecoveryCriteria):
    """Recovered flag and recovery time from a pushed run's velocities against its reference's.

    Args:
        com_vel, ref_com_vel: (K, 2) CoM velocity of the pushed and the unpushed run [m/s] (the
            pushed run's entries before i0 are the unpushed run's).
        failed: () bool, `sample_failed` at some sample of the window [i0, window_end].
        i0: () int, sample of the push (K: never pushed).

    Returns:
        (recovered () bool, recovery_time_s () float, inf when not recovered; never recovered where
        the K samples do not hold the whole window, `window_complete`).
    """
    T = config.T
    K = com_vel.shape[0]
    i_end, n_avg = window_end(i0, K, params, config, crit)
    idx = jnp.arange(K)
    after = (idx >= i0) & (idx <= i_end)
    dev = velocity_deviation(com_vel, ref_com_vel, n_avg)
    ok_dev = (dev <= crit.tol_mps) | ~after
    end_ok = dev[i_end] <= crit.tol_mps
    # only a window the K samples hold (a push too late in the record has none: its i_end would lie
    # before i0, and the test at i_end would read a sample before the push)
    recovered = ~failed & end_ok & window_complete(i0, K, params, config, crit)
    # first sample after which every later sample (to i_end) is within tolerance
    bad_after = jnp.flip(jnp.cumsum(jnp.flip(~ok_dev))) > 0  # some violation at or after idx
    first_ok = jnp.argmax(~bad_after & after)
    rt = jnp.where(recovered, (first_ok - i0) * T, jnp.inf)
    return recovered, rt


def assess(tr: Trajectory, ref: Trajectory, params: Params, config: MPCConfig, crit: RecoveryCriteria):
    """Recovered flag and recovery time of one pushed run against its unpushed reference.

    Returns:
        (recovered () bool, recovery_time_s () float, inf when never within tolerance).
    """
    i0 = push_index(ref, crit.push_step, push_sample(config, crit))
    failed = jnp.any(sample_failed(tr.status, tr.cop_violation, tr.fallen)
                     & window_mask(i0, tr.t.shape[0], params, config, crit))
    return verdict(tr.com_vel, failed, ref.com_vel, i0, params, config, crit)
