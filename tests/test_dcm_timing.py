"""flexjax.dcm_timing (`timing="exact"`): the landing DCM against an integration of the LIP, the viable
region against Koolen's capturability formula, the timing QP against a CPU reference solver and its
gradient against finite differences, and the durations and footholds of its plans."""

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
import pytest

import flexjax as fj
from flexjax import capture, dcm_timing, mpc
from flexjax.qp import Status
from flexjax.samples import random_states
from tests.conftest import index, reference_solve

CFG = fj.MPCConfig.herdt(timing="exact")
P = fj.Params.with_weights("tracking", v_ref=np.array([0.4, 0.0]))


def _pushed(dv, k=0):
    s = fj.initial_state(P, CFG, com_vel=(0.4, 0.0))
    return s.replace(com_vel=s.com_vel + jnp.asarray(dv), k=jnp.asarray(k, jnp.int32))


def test_landing_terms_are_the_lips_dcm():
    """`landing_terms` against an RK4 integration of xi_dot = omega (xi - p) with the CoP held at a point
    of its box over the double support still ahead and at the stance foot after it, for states inside
    and after the double support, CoPs at the box's corners and inside, and several landing times."""
    rng = np.random.default_rng(3)
    omega = float(P.omega)
    T = CFG.T
    n_ds = fj.config.step_samples(P, T, np)[1]
    for k in (0, 1, 3):
        s = index(random_states(rng, P, CFG, 1), 0).replace(k=jnp.asarray(k, jnp.int32))
        a, beta, lo, hi = (np.asarray(x) for x in dcm_timing.landing_terms(s, P, CFG))
        u0 = np.asarray(s.stance)
        xi0 = np.asarray(s.com) + np.asarray(s.com_vel) / omega
        t0, t_ds = k * T, max(n_ds, k) * T
        for frac in (0.0, 1.0, 0.3):
            P_ds = lo + frac * (hi - lo)
            for T_land in (0.45, 0.7):
                xi, t = xi0.copy(), t0
                while t < T_land - 1e-12:
                    p = u0 + (P_ds if t < t_ds - 1e-12 else 0.0)
                    dt = min(1e-4, T_land - t, (t_ds - t) if t < t_ds - 1e-12 else 1e-4)
                    f = lambda x: omega * (x - p)
                    k1 = f(xi); k2 = f(xi + dt / 2 * k1); k3 = f(xi + dt / 2 * k2); k4 = f(xi + dt * k3)
                    xi, t = xi + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), t + dt
                tau = np.exp(omega * T_land)
                np.testing.assert_allclose(u0 + tau * (a - beta * P_ds), xi, atol=1e-9)
    # the box: both feet's eq. (14) boxes, relative to the stance foot
    s = _pushed((0.0, 0.0))
    _, _, lo, hi = (np.asarray(x) for x in dcm_timing.landing_terms(s, P, CFG))
    m = np.asarray(P.cop_margins)
    np.testing.assert_allclose(lo, [-m[0], -m[2]])
    np.testing.assert_allclose(hi, [m[1], 0.2 + m[3]])


def test_landing_region_is_koolens_capture_distance():
    """With no double support, the region's bound along x is d_inf = r + Delta_dx / (exp(omega t_step_min)
    - 1) (Koolen et al. 2012, eq. 26; `capture.standing_limit` / omega); laterally, towards the side the
    next step cannot go, it is the CoP reach alone."""
    p = P.replace(t_double=0.0)
    e, h = (np.asarray(x) for x in dcm_timing.landing_region(_pushed((0.0, 0.0)), p, CFG))
    d_inf = float(capture.standing_limit(p) / p.omega)
    plus_x, minus_x = np.argmax(e[:, 0]), np.argmin(e[:, 0])
    np.testing.assert_allclose([h[plus_x], h[minus_x]], [d_inf, d_inf], rtol=1e-12)
    # the swing foot lands at +y; the step after it goes to -y: towards +y only the foot's CoP reach
    np.testing.assert_allclose(h[np.argmax(e[:, 1])], float(P.cop_margins[3]), rtol=1e-12)
    assert h[np.argmin(e[:, 1])] > float(P.cop_margins[2]) + 0.1


def test_timing_qp_matches_the_reference_solver_and_finite_differences():
    """The timing QP's solution, batched under vmap, against quadprog at random states, and d duration /
    d com_vel of a state where the duration is interior against central differences."""
    rng = np.random.default_rng(5)
    states = random_states(rng, P, CFG, 16)
    batch = jax.jit(jax.vmap(lambda s: dcm_timing.solve_timing(s, P, CFG)))(states)
    assert np.all(np.asarray(batch.status) == Status.SOLVED)
    for i in range(16):
        s = index(states, i)
        H, g, G, h, S = dcm_timing.timing_qp(s, P, CFG)
        ref, _ = reference_solve(H, g, G, h)
        z = ref * np.asarray(S)
        np.testing.assert_allclose(np.asarray(batch.foothold[i]), np.asarray(s.stance) + z[:2], atol=1e-7)
        np.testing.assert_allclose(float(batch.duration[i]), np.log(z[2]) / float(P.omega), atol=1e-7)
    # a lateral push towards the swing side: the duration shortens continuously with the push
    dur = lambda v: dcm_timing.solve_timing(_pushed((0.0, v)), P, CFG).duration
    v0 = 0.1
    t0 = float(dur(v0))
    assert 0.31 < t0 < 0.49, t0  # an interior duration
    grad = float(jax.grad(dur)(v0))
    eps = 1e-5
    fd = (float(dur(v0 + eps)) - float(dur(v0 - eps))) / (2 * eps)
    np.testing.assert_allclose(grad, fd, rtol=1e-5)
    assert grad < 0


def test_nominal_walking_keeps_the_nominal_step_and_pushes_shorten_it():
    """At the nominal state the duration is t_step; a push towards the swing side or forward shortens it
    to no less than t_step_min; one away from the swing side keeps it. Every plan's footholds obey the
    step limits and no crossing (eqs. 23-24)."""
    plan = jax.jit(lambda s: mpc.plan_unchecked(s, P, CFG))
    durations = {}
    for name, dv in (("nominal", (0.0, 0.0)), ("forward", (0.3, 0.0)), ("to swing side", (0.0, 0.3)),
                     ("away", (0.0, -0.3)), ("diagonal", (0.5, 0.3))):
        s = _pushed(dv)
        pl = plan(s)
        assert int(pl.status) == Status.SOLVED, name
        durations[name] = float(pl.step_duration)
        steps = np.diff(np.concatenate([np.asarray(s.stance)[None], np.asarray(pl.footholds)]), axis=0)
        assert np.all(np.abs(steps[:, 0]) <= float(P.step_max[0]) + 1e-7), name
        sides = np.where(np.arange(CFG.M) % 2 == 0, 1.0, -1.0)  # the first step goes to +y (the other foot's side)
        lateral = steps[:, 1] * sides
        assert np.all(lateral >= float(P.lateral_min) - 1e-7) and np.all(lateral <= float(P.step_max[1]) + 1e-7), name
    assert durations["nominal"] == durations["away"] == float(P.t_step)
    for name in ("forward", "to swing side", "diagonal"):
        assert float(P.t_step_min) - 1e-9 <= durations[name] < float(P.t_step), (name, durations)


@pytest.mark.parametrize("name", ["walk_push", "recover_one"])
def test_the_papers_pushes_are_recovered_with_exact_timing(name):
    """The walking push of Figs. 8-11 and the one-step push recovery of Fig. 14 at the Herdt size: the
    paper's rule falls; exact timing goes on to the scenario's end without a fall (the closed loop's fall
    test: the capture point leaving the viable region), every solve solved, and after the push
    recovery it stands still."""
    from flexjax import scenarios

    rule = scenarios.make(name + "_variable" if name == "walk_push" else name)
    assert np.asarray(fj.simulate(rule.init, rule.params, rule.config, rule.n_samples, rule.push).fallen).any()
    sc = scenarios.make(name + "_exact")
    tr = fj.simulate(sc.init, sc.params, sc.config, sc.n_samples, sc.push)
    assert not np.asarray(tr.fallen).any() and np.all(np.asarray(tr.status) == Status.SOLVED)
    if name == "recover_one":
        assert np.all(np.abs(np.asarray(tr.com_vel)[-10:].mean(axis=0)) < 0.01)


def test_a_bad_instance_does_not_poison_the_batch():
    """A NaN state in a batch of exact-timing plans comes back unsolved with finite outputs; the other
    instances are the plans they get in a batch without it."""
    clean = random_states(np.random.default_rng(8), P, CFG, 3)
    com = np.array(clean.com)
    com[1, 0] = np.nan
    batch = jax.jit(jax.vmap(lambda s: mpc.plan_unchecked(s, P, CFG)))
    plans, good = batch(clean.replace(com=com)), batch(clean)
    status = np.asarray(plans.status)
    assert status[1] != Status.SOLVED and status[0] == status[2] == Status.SOLVED
    assert np.all(np.isfinite(np.asarray(plans.cop))) and np.all(np.isfinite(np.asarray(plans.step_duration)))
    for i in (0, 2):
        np.testing.assert_allclose(np.asarray(plans.cop[i]), np.asarray(good.cop[i]), atol=1e-12)
        assert float(plans.step_duration[i]) == float(good.step_duration[i])
