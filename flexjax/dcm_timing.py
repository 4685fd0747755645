"""Exact DCM step timing (`MPCConfig(timing="exact")`): the duration of the current step from one
small convex QP in the next step and tau = exp(omega T_step) (after Khadiv et al. 2016, 2020), then
the flexible MPC's plan (eqs. 4-24) on that duration.

The divergent component of motion xi = c + c_dot / omega of the LIP (eq. 4) moves away from the CoP
p as xi_dot = omega (xi - p). With the CoP at the stance foot u_0 once the double support is over,
the DCM at the landing is exactly

    xi(T_step) = u_0 + tau (a - beta P),        tau = exp(omega T_step)          (`landing_terms`)

for any T_step past the double support, with P the CoP over the double support still under way
(free in the feet's box; beta = 0 once it is over): linear in tau and in w = tau P, and so is the
offset b = xi(T_step) - u_1 of the landing DCM from the next foothold u_1 = u_0 + d. The QP, in
(d, tau, w, v) (`timing_qp`):

    min  W_FOOT |d - s|^2 + W_TAU (tau - tau_nom)^2 + PENALTY v + v^2 (+ W_REG |w|^2)
    s.t. the first step's limits on d (eqs. 23-24: |dx| <= Delta_dx; laterally no crossing),
         exp(omega max(t_step_min, (k + 1) T)) <= tau <= exp(omega t_step_max),
         tau P_lo <= w <= tau P_hi,
         e_j . b <= h_j + v for the sides j of the viable region's polygon,  v >= 0,

with s the walking reference's step (eq. 12) and tau_nom = exp(omega t_step). The polygon holds
the capturability region of the new stance foot (`landing_region`): an offset outside it cannot be
captured by any later steps (along x with no double support its bound is Koolen's d_inf = r +
Delta_dx / (exp(omega t_step_min) - 1)). So the nominal step and duration are kept wherever the
landing DCM is viable with them; otherwise the QP changes the step and the duration (priced by
W_FOOT and W_TAU) as little as keeps it viable, and where no step and duration can, takes the
smallest violation (the penalty is exact). Unlike the paper's rule (eq. 25) it shortens the step
when that is what capture needs, along both axes at once. The single support's CoP is held at the
foot's centre in this prediction, so the MPC keeps the CoP's reach within the foot as its margin.

The MPC then plans on the chosen duration rounded to the sample grid (and clipped to the limits
and to k + 1), as fixed timing on that schedule: its CoM / CoP plan is the one of the duration it
reports. The step d of the timing QP only sets the duration; the MPC places the feet itself.

Cost per solve: one QP of 6 variables and 27 rows, and one MPC QP.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from flexjax import capture
from flexjax.config import MPCConfig, Params, step_samples
from flexjax.gait import GaitState, axis_setup
from flexjax.qp import Settings, Status, solve_qp

#: Prices of the timing QP's changes: W_FOOT [1/m^2] per step change squared, W_TAU per unit of tau
#: squared. 0.1 s changes tau by about 1.5 at t_step = 0.5 s (omega = 3.13 / s), priced as 5 cm of step.
W_FOOT, W_TAU = 1.0, 1e-3
#: [1/m^2] a small price on the double support's CoP (which the region's rows leave free), so the QP is
#: strictly convex.
W_REG = 1e-6
#: [1/m] price of the viable region's violation: far above its rows' multipliers (at most about
#: 2 W_FOOT Delta_d ~ 1), so the penalty is exact: no violation where one can be avoided.
PENALTY = 1e3
_SETTINGS = Settings(backend="ipm", iterations=40, tol=1e-10)


#: Directions of the polygon that holds the viable region of the landing DCM (`landing_region`).
REGION_DIRECTIONS = 16


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Timing:
    """The timing QP's answer for one instance.

    Attributes:
        duration: () the optimal step duration ln(tau) / omega [s] (continuous).
        samples: () int32, the duration the MPC plans with, in samples of T.
        foothold: (2,) the QP's next foothold u_1 [m].
        offset: (2,) the landing DCM's offset from it, b = xi(T_step) - u_1 [m].
        violation: () how far b lies beyond the viable region's polygon [m] (0 where it is viable).
        status: () int32 `flexjax.qp.Status` of the timing QP.
    """

    duration: jax.Array
    samples: jax.Array
    foothold: jax.Array
    offset: jax.Array
    violation: jax.Array
    status: jax.Array


def landing_region(state: GaitState, params: Params, config: MPCConfig):
    """((U, 2) unit directions e_j, (U,) h_j [m]) with U = `REGION_DIRECTIONS`: the landing DCM offset b
    keeps the robot capturable only if e_j . b <= h_j for all j, h_j the support function of the
    infinite-step viable region of the new stance foot (`flexjax.capture.viable_support`; its next step
    goes to the side the current stance foot is on), for the sampled loop's double support
    (`capture.sampled`). The double support that starts at the landing is not credited (its term
    depends on the foothold), so the region is slightly smaller than the true one."""
    side = jnp.where(state.other[1] >= state.stance[1], 1.0, -1.0)  # the current swing goes to `side`
    dtype = jnp.result_type(state.com, float)
    th = jnp.arange(REGION_DIRECTIONS) * (2.0 * jnp.pi / REGION_DIRECTIONS)
    e = jnp.stack([jnp.cos(th), jnp.sin(th)], axis=-1).astype(dtype)
    return e, capture.viable_support(e, jnp.zeros((2,), dtype), -side, capture.sampled(params, config.T))


def landing_terms(state: GaitState, params: Params, config: MPCConfig):
    """The LIP's DCM at the landing, exactly (eq. 4: xi_dot = omega (xi - p), the CoP held over each
    sample): with the CoP at P (relative to the stance foot u_0; its mean over the double support still
    ahead, weighted by the exponential) until the double support ends at t_ds (on the sample grid, as
    the loop keeps it) and at the stance foot's centre after it,

        xi(T_step) - u_0 = tau (a - beta P),   tau = exp(omega T_step), for any T_step >= t_ds,

    a = exp(-omega t) (xi_t - u_0) from the measured DCM xi_t at t = k T, beta = exp(-omega t) -
    exp(-omega t_ds) (0 once the double support is over).

    Returns (a (2,) [m], beta (), P_lo (2,), P_hi (2,) [m]): P's range, per axis the box of both feet's
    eq. (14) boxes relative to u_0."""
    omega = params.omega
    T = config.T
    _, n_ds, _, _ = step_samples(params, T)
    e_t = jnp.exp(-omega * state.k * T)
    beta = e_t - jnp.exp(-omega * jnp.maximum(n_ds, state.k) * T)
    a = e_t * (state.com + state.com_vel / omega - state.stance)
    other = state.other - state.stance
    m = params.cop_margins
    lo = jnp.minimum(other, 0.0) - jnp.stack([m[0], m[2]])
    hi = jnp.maximum(other, 0.0) + jnp.stack([m[1], m[3]])
    return a, beta, lo, hi


def _tau_limits(state: GaitState, params: Params, config: MPCConfig):
    """tau's range: exp(omega T) for T from max(t_step_min, (k + 1) T) to t_step_max (at least the former)."""
    omega = params.omega
    tau_lo = jnp.exp(omega * jnp.maximum(params.t_step_min, (state.k + 1) * config.T))
    return tau_lo, jnp.maximum(jnp.exp(omega * params.t_step_max), tau_lo)


class _Terms(NamedTuple):
    """What the timing QP and its answer are built from: tau's limits, `landing_terms`, `landing_region`."""

    tau_lo: jax.Array
    tau_hi: jax.Array
    a: jax.Array
    beta: jax.Array
    P_lo: jax.Array
    P_hi: jax.Array
    e: jax.Array
    h_region: jax.Array


def _terms(state: GaitState, params: Params, config: MPCConfig) -> _Terms:
    return _Terms(*_tau_limits(state, params, config), *landing_terms(state, params, config),
                  *landing_region(state, params, config))


def timing_qp(state: GaitState, params: Params, config: MPCConfig):
    """The timing QP of the module docstring for one instance, as (H (6, 6), g (6,), G (m, 6), h (m,),
    S (6,)): min 1/2 y^T H y + g^T y s.t. G y <= h in the scaled variables y = z / S, z = (d_x, d_y, tau,
    w_x, w_y, v): d = u_1 - u_0 [m], tau = exp(omega T_step), w = tau P [m] the double support's CoP
    times tau (`landing_terms`; P in its box is tau P_lo <= w <= tau P_hi, linear), v >= 0 the
    violation of the viable region [m]. tau and w are scaled by tau_nom so that the QP is well
    conditioned. Rows: the step limits (4), w's box (4), the region's sides (`REGION_DIRECTIONS`),
    v >= 0, tau's limits (2)."""
    return _qp(_terms(state, params, config), state, params, config)


def _qp(t: _Terms, state: GaitState, params: Params, config: MPCConfig):
    dtype = jnp.result_type(state.com, state.com_vel, params.weights, float)
    tau_nom = jnp.exp(params.omega * params.t_step)
    a, beta, P_lo, P_hi = (jnp.asarray(x, dtype) for x in (t.a, t.beta, t.P_lo, t.P_hi))
    lims = [axis_setup(state, params, config, i) for i in range(2)]
    s_nom = jnp.stack([lim.offsets[0] for lim in lims]).astype(dtype)
    eye = jnp.eye(6, dtype=dtype)
    D, TAU, W, V = eye[:2], eye[2], eye[3:5], eye[5]
    H = jnp.diag(jnp.stack([2 * W_FOOT, 2 * W_FOOT, 2 * W_TAU, W_REG, W_REG, 2.0]).astype(dtype))
    g = jnp.concatenate([-2 * W_FOOT * s_nom, jnp.stack([-2 * W_TAU * tau_nom, 0.0, 0.0, PENALTY]).astype(dtype)])
    # the landing offset b = xi(T_step) - u_1 = a tau - beta w - d: e_j . b - v <= h_j
    b_rows = a[:, None] * TAU[None] - beta * W - D  # (2, 6): b = b_rows @ z
    region = t.e @ b_rows - V[None]
    w_box = jnp.concatenate([W - P_hi[:, None] * TAU[None], P_lo[:, None] * TAU[None] - W])
    G = jnp.concatenate([D, -D, w_box, region, -V[None], TAU[None], -TAU[None]])
    h = jnp.concatenate([jnp.stack([lims[0].hi_step[0], lims[1].hi_step[0], -lims[0].lo_step[0], -lims[1].lo_step[0]]),
                         jnp.zeros((4,)), t.h_region, jnp.zeros((1,)), jnp.stack([t.tau_hi, -t.tau_lo])]).astype(dtype)
    S = jnp.stack([1.0, 1.0, tau_nom, tau_nom, tau_nom, 1.0]).astype(dtype)
    return H * jnp.outer(S, S), g * S, G * S, h, S


def solve_timing(state: GaitState, params: Params, config: MPCConfig) -> Timing:
    """The timing QP (`timing_qp`) solved for one instance (vmap for batches). Differentiable in the
    float leaves of state and params through the QP's solution (implicit function theorem);
    `samples` is a whole number and has no gradient. Where the QP is not solved, `samples` is the
    nominal duration within the limits (the MPC's own status then tells)."""
    T = config.T
    t = _terms(state, params, config)
    H, g, G, h, S = _qp(t, state, params, config)
    sol = solve_qp(H, g, G, h, _SETTINGS)
    z = sol.z * S
    tau = jnp.clip(z[2], t.tau_lo, t.tau_hi)
    duration = jnp.log(tau) / params.omega
    n_nom, _, n_min, n_max = step_samples(params, T)
    n_lo = jnp.maximum(n_min, state.k + 1)
    n_hi = jnp.maximum(n_max, n_lo)
    samples = jnp.where(sol.status == Status.SOLVED, jnp.round(jax.lax.stop_gradient(duration) / T), n_nom)
    samples = jnp.clip(samples.astype(jnp.int32), n_lo, n_hi)
    d = z[:2]
    b = t.a * tau - t.beta * z[3:5] - d
    return Timing(duration=duration, samples=samples, foothold=state.stance + d, offset=b,
                  violation=jnp.maximum(jnp.max(t.e @ b - t.h_region), 0.0), status=sol.status)


def plan(state: GaitState, params: Params, config: MPCConfig, init=None):
    """The exact-timing plan (a `flexjax.mpc.Plan` whose step_duration is the chosen duration, on the
    sample grid) for one instance; arguments as `flexjax.plan`, config.timing == "exact". Jittable
    and vmappable over states and params. Differentiable with respect to the float leaves of state
    and params through the MPC's plan on the chosen duration (the duration is a whole number of
    samples: no gradient flows through it)."""
    from flexjax.mpc import plan_on_duration  # (mpc dispatches timing "exact" here)

    return plan_on_duration(state, solve_timing(state, params, config).samples, params, config, init)
