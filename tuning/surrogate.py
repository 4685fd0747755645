"""A differentiable surrogate of the maximum recoverable push in one direction.

The sweep's metric (`flexjax.search.max_recoverable_push`) is the largest push whose pushed closed
loop passes the recovery tests (`flexjax.recovery`): no fall over the window after the push, and at
its end the averaged CoM velocity within `tol_mps` of the unpushed run's. It is discrete, so its
gradient is zero almost everywhere. The surrogate is a smooth margin of both tests:

* the viability margin of a sample, m_k = min_u (h_C(u) - u . (xi_k - f_0)) over the unit
  directions u of `flexjax.capture.outside_viable`'s polygon [m]: positive inside the region from
  which some sequence of steps can still capture the capture point, negative once the loop has
  fallen (the state freezes then, so the margin stays negative);
* the settling margin (tol - d_end) / omega [m]: d_end the distance at the window's last sample
  between the pushed and the unpushed run's centred moving averages of the CoM velocity
  (`flexjax.recovery.velocity_deviation`), divided by omega to put it in metres (a velocity error
  e moves the capture point by e / omega);
* the run's margin g(theta, v) = the soft-min of the m_k over the directions and the window's
  samples and of the settling margin, temperature `SurrogateSpec.temperature` [m];
* the critical push v*(theta) with g(theta, v*) = 0, found by a batched grid and bisection on v;
* its gradient by the implicit function theorem, dv*/dtheta = -(dg/dtheta) / (dg/dv), from one
  reverse pass through the pushed and the unpushed closed loop at v* (the QP solves' implicit
  gradients, `flexjax.qp.solve_qp`): the bisection is not differentiated.

theta are the natural logarithms of the weights a1..a6 (`log_weights`), so every setting is legal
(positive) and a step in theta is a relative change. With the default landing on the sample grid,
step durations reach the closed loop as whole sample counts (`flexjax.closed_loop`) and their path
contributes nothing to the gradient; with `MPCConfig.landing = "exact"` the foot lands at the planned
duration inside its sample, and the gradient includes the path through the landing times.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from flexjax import capture, recovery
from flexjax.closed_loop import Push, simulate_unchecked
from flexjax.config import MPCConfig, Params
from flexjax.exceptions import ConfigError
from flexjax.gait import GaitState


@jax.tree_util.register_static
@dataclasses.dataclass(frozen=True)
class SurrogateSpec:
    """Static settings of the surrogate.

    Attributes:
        config: the method's `MPCConfig` (its timing mode).
        t_step: the nominal step duration of the params it is used with [s] (sets the samples
            simulated, `n_samples`, and the velocity averaging, 2 t_step; step timing is not tuned).
        push_step: the push comes at the start (double support) of this 0-based step.
        window_s: the recovery window after the push [s] (`flexjax.recovery.RecoveryCriteria`).
        tol_mps: the velocity tolerance at the window's end [m/s] (the same criteria's).
        temperature: soft-min temperature [m] (small: close to the hard minimum).
        v_max: upper end of the search for v* [m/s].
        grid: points of the coarse grid over (0, v_max] (one batched evaluation).
        halvings: bisection steps after the grid (v* to v_max / grid / 2^halvings).
    """

    config: MPCConfig
    t_step: float = 0.5
    push_step: int = 4
    window_s: float = 6.0
    tol_mps: float = 0.05
    temperature: float = 2e-3
    v_max: float = 1.5
    grid: int = 10
    halvings: int = 14

    def __post_init__(self):
        for name in ("t_step", "window_s", "tol_mps", "temperature", "v_max"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ConfigError(f"surrogate {name} must be a finite number > 0, got {v!r}")
        for name, low in (("grid", 1), ("halvings", 0), ("push_step", 0)):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < low:
                raise ConfigError(f"surrogate {name} must be an integer >= {low}, got {v!r}")
        self.window  # the window against T, as the sweep's recovery test takes it

    @property
    def criteria(self) -> recovery.RecoveryCriteria:
        """The recovery test whose verdict the surrogate smooths (window, tolerance, push step)."""
        return recovery.RecoveryCriteria(window_s=self.window_s, tol_mps=self.tol_mps, push_step=self.push_step)

    @property
    def window(self) -> int:
        """Samples of the window after the push (`flexjax.recovery.window_samples`)."""
        return recovery.window_samples(self.config, self.criteria)

    @property
    def n_avg(self) -> int:
        """Samples of the velocity averaging (two nominal steps, as the recovery test's)."""
        return max(1, int(round(2 * self.t_step / self.config.T)))

    @property
    def n_samples(self) -> int:
        """Samples simulated: to the nominal push sample, one step to spare, the window and half an
        averaging."""
        n_nom = max(1, int(round(self.t_step / self.config.T)))
        return (self.push_step + 2) * n_nom + self.window + self.n_avg // 2 + 2


def log_weights(weights) -> jax.Array:
    """theta (..., 6): the natural logarithms of the weights a1..a6 (> 0)."""
    return jnp.log(jnp.asarray(weights))


def with_theta(params: Params, theta) -> Params:
    """`params` with weights exp(theta)."""
    return params.replace(weights=jnp.exp(theta))


def sample_margins(tr, params: Params, T: float):
    """(K, U) viability margins [m] of every sample of a trajectory (`flexjax.capture.viable_margins`,
    the closed loop's fall test's polygon): > 0 inside the region."""
    p = capture.sampled(params, T)

    def one(xi, stance, other, k):
        side = jnp.where(other[1] >= stance[1], 1.0, -1.0)
        return capture.viable_margins(xi - stance, other - stance, side, p, k * T)

    return jax.vmap(one)(tr.capture_point, tr.stance, tr.other, tr.k)


def reference_velocity(theta, params: Params, init: GaitState, spec: SurrogateSpec):
    """(K, 2) CoM velocity [m/s] of the unpushed closed loop with weights exp(theta) (6,), the run
    the settling margin compares with (one instance; differentiable in theta)."""
    return simulate_unchecked(init, with_theta(params, theta), spec.config, spec.n_samples).com_vel


def margin_against(theta, v, e, params: Params, init: GaitState, spec: SurrogateSpec, ref_vel):
    """`margin` against a given unpushed run's CoM velocity ref_vel (K, 2) [m/s]."""
    p = with_theta(params, theta)
    K = spec.n_samples
    push = Push(dv=v * e, step=jnp.asarray(spec.push_step), k=jnp.asarray(0))
    tr = simulate_unchecked(init, p, spec.config, K, push)
    per = sample_margins(tr, p, spec.config.T)
    i0 = recovery.push_index(tr, spec.push_step)
    i_end, n_avg = recovery.window_end(i0, K, p, spec.config, spec.criteria)
    inside = recovery.window_mask(i0, K, p, spec.config, spec.criteria)
    dev = recovery.velocity_deviation(tr.com_vel, ref_vel, n_avg)[i_end]
    settle = (spec.tol_mps - dev) / p.omega
    tau = spec.temperature
    terms = jnp.concatenate([jnp.where(inside[:, None], -per / tau, -jnp.inf).reshape(-1), (-settle / tau)[None]])
    return -tau * jax.scipy.special.logsumexp(terms)


def margin(theta, v, e, params: Params, init: GaitState, spec: SurrogateSpec):
    """g(theta, v) [m]: the soft-min of the viability margins over the window after a push of v
    [m/s] along the unit direction e (2,) at the start of step `spec.push_step`, and of the
    settling margin at the window's end, with weights exp(theta) (6,).

    One instance (vmap for batches). Differentiable (reverse mode) in theta, v and the leaves of
    params, through every solve of the pushed and the unpushed run (not through the integer step
    durations)."""
    return margin_against(theta, v, e, params, init, spec, reference_velocity(theta, params, init, spec))


@jax.jit
def _references(theta, params, init, spec):
    return jax.vmap(reference_velocity, in_axes=(0, 0, None, None))(theta, params, init, spec)


@jax.jit
def _margins(theta, v, e, params, init, spec, ref_vel):
    return jax.vmap(margin_against, in_axes=(0, 0, 0, 0, None, None, 0))(theta, v, e, params, init, spec, ref_vel)


@jax.jit
def _margins_and_grads(theta, v, e, params, init, spec):
    f = jax.value_and_grad(margin, argnums=(0, 1))
    return jax.vmap(f, in_axes=(0, 0, 0, 0, None, None))(theta, v, e, params, init, spec)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Critical:
    """The surrogate's critical pushes of B rows (numpy arrays).

    Attributes:
        v: (B,) v* [m/s], where g(theta, v*) = 0 (v_max where g stays positive).
        grad: (B, 6) dv*/dtheta [m/s per unit log-weight] (implicit function theorem; zero where
            not `smooth`).
        g: (B,) g at v* [m] (the bisection's residual). dg_dv: (B,) [m per m/s].
        smooth: (B,) bool, g decreases through v* (dg/dv < 0) and v* < v_max: the gradient is
            that of the crossing.
        rollouts: closed-loop runs simulated (grid, bisection and the gradient's).
    """

    v: np.ndarray
    grad: np.ndarray
    g: np.ndarray
    dg_dv: np.ndarray
    smooth: np.ndarray
    rollouts: int


def critical_push(theta, directions_deg, params: Params, init: GaitState, spec: SurrogateSpec) -> Critical:
    """v*(theta) per row and its gradient: B rows of (theta (B, 6), direction (B,) [deg]).

    A coarse grid of `spec.grid` pushes over (0, v_max] for every row at once brackets the first
    sign change of g, `spec.halvings` bisection rounds narrow it, and v* is the secant root of the
    final bracket, every margin against its row's unpushed run (simulated once). The gradient comes
    from one reverse pass at v* through both runs: dv*/dtheta = -g_theta / g_v.

    Args:
        theta: (B, 6) log-weights. directions_deg: (B,) push directions [deg] (90 = +x, 0 = -y).
        params: unbatched `Params` (weights ignored); init: unbatched `GaitState`; spec: static.
    """
    theta = jnp.asarray(theta)
    dirs = np.asarray(directions_deg, float).reshape(-1)
    B = dirs.shape[0]
    if theta.shape != (B, 6):
        raise ConfigError(f"theta must have shape ({B}, 6) (one row of log-weights per direction), got {theta.shape}")
    if not np.all(np.isfinite(np.asarray(theta))):
        raise ConfigError("theta (log-weights) must be finite")
    e = capture.push_direction(jnp.asarray(dirs, theta.dtype))
    pb = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(jnp.asarray(a, theta.dtype),
                                                           (B,) + jnp.shape(a)), params)
    G = spec.grid
    grid = np.arange(1, G + 1) * (spec.v_max / G)
    rep = lambda a: jnp.repeat(a, G, axis=0)
    ref = _references(theta, pb, init, spec)  # the unpushed runs, once per row
    g_grid = np.asarray(_margins(rep(theta), jnp.tile(jnp.asarray(grid, theta.dtype), B), rep(e),
                                 jax.tree_util.tree_map(rep, pb), init, spec, rep(ref))).reshape(B, G)
    neg = g_grid <= 0
    first = np.where(neg.any(axis=1), np.argmax(neg, axis=1), G)
    saturated = first == G
    lo = np.where(first > 0, grid[np.maximum(first - 1, 0)], 0.0)
    hi = np.where(saturated, spec.v_max, grid[np.minimum(first, G - 1)])
    g_lo = np.where(first > 0, g_grid[np.arange(B), np.maximum(first - 1, 0)], np.inf)
    g_hi = np.where(saturated, g_grid[:, -1], g_grid[np.arange(B), np.minimum(first, G - 1)])
    rollouts = B * (G + 1)
    for _ in range(spec.halvings):
        mid = 0.5 * (lo + hi)
        gm = np.asarray(_margins(theta, jnp.asarray(mid, theta.dtype), e, pb, init, spec, ref))
        rollouts += B
        pos = gm > 0
        lo, g_lo = np.where(pos & ~saturated, mid, lo), np.where(pos & ~saturated, gm, g_lo)
        hi, g_hi = np.where(~pos & ~saturated, mid, hi), np.where(~pos & ~saturated, gm, g_hi)
    # secant root of the bracket (lo: g > 0, or v = 0; hi: g <= 0)
    frac = np.where(np.isfinite(g_lo), g_lo / np.where(g_lo - g_hi > 0, g_lo - g_hi, 1.0), 0.0)
    v = np.where(saturated, spec.v_max, lo + np.clip(frac, 0.0, 1.0) * (hi - lo))
    g, (g_theta, g_v) = _margins_and_grads(theta, jnp.asarray(v, theta.dtype), e, pb, init, spec)
    rollouts += 2 * B  # the pushed and the unpushed run, differentiated
    g, g_theta, g_v = np.asarray(g), np.asarray(g_theta), np.asarray(g_v)
    smooth = (g_v < 0) & ~saturated & np.all(np.isfinite(g_theta), axis=1)
    grad = np.where(smooth[:, None], -g_theta / np.where(smooth, g_v, -1.0)[:, None], 0.0)
    return Critical(v=v, grad=grad, g=g, dg_dv=g_v, smooth=smooth, rollouts=rollouts)
