"""flexjax.step_search (`timing="search"`): the plan's objective value against the QP's own cost, the
search against solving each of its candidates alone, the durations and footholds it may choose, and
the nominal gait it keeps."""

import dataclasses

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
import pytest

import flexjax as fj
from flexjax import mpc, step_search
from flexjax.qp import Status
from flexjax.samples import random_states

CFG = fj.MPCConfig.herdt(timing="search")  # T = 0.1 s: durations 0.3 .. 1.0 s, 8 choices
# a6 prices a duration's distance from t_step: Table 2's 1e-4 lets the walking terms pick the
# shortest step even at the nominal state; the "search" set's 30 keeps the nominal gait
P = fj.Params.with_weights("search", v_ref=np.array([0.4, 0.0]))


def test_plan_value_is_the_qp_objective():
    """`plan_value` of the trajectories of any z equals 1/2 z^T H z + g^T z of the QP on that
    schedule up to one constant: the differences between two points agree (fixed timing, random
    states, random points)."""
    cfg = CFG.replace(timing="fixed")
    rng = np.random.default_rng(0)
    for state in (jax.tree_util.tree_map(lambda a: a[i], random_states(rng, P, cfg, 4)) for i in range(4)):
        H, g, _, _, _, (mx, my) = mpc.build_qp(state, P, cfg)
        N, M = cfg.N, cfg.M

        def value_pair(z):
            zx, zy = z[:cfg.n_axis], z[cfg.n_axis:]
            col = lambda f: jnp.stack([f(mx, zx), f(my, zy)], axis=-1)
            pl = dict(com=col(lambda m, v: m.com_A @ v + m.com_b), com_vel=col(lambda m, v: m.vel_A @ v + m.vel_b),
                      com_acc=col(lambda m, v: m.acc_A @ v + m.acc_b), cop=col(lambda m, v: m.cop_A @ v + m.cop_b),
                      footholds=jnp.stack([zx[N:N + M], zy[N:N + M]], -1), step_durations=jnp.stack([zx[-1], zy[-1]]))
            return step_search.plan_value(type("P", (), pl), state, P, cfg), 0.5 * z @ H @ z + g @ z

        z1, z2 = (jnp.asarray(rng.normal(0.0, 0.05, g.shape)) for _ in range(2))
        (v1, q1), (v2, q2) = value_pair(z1), value_pair(z2)
        np.testing.assert_allclose(v2 - v1, q2 - q1, rtol=1e-8, atol=1e-10)


def _each_candidate(state, params, config):
    """Each duration planned alone (fixed timing on its schedule) and valued: (durations, values, statuses)."""
    n, valid = (np.asarray(a) for a in step_search.candidate_samples(state, params, config))
    out = []
    for c, ok in zip(n, valid):
        pl = _alone(state.replace(n_step=jnp.asarray(c, jnp.int32)), params, config.replace(timing="fixed"))
        pl = dataclasses.replace(pl, step_durations=jnp.full((2,), c * config.T), step_duration=c * config.T)
        out.append((c * config.T, float(_value(pl, state, params, config)) if ok else np.inf, int(pl.status), pl))
    return out


_alone = jax.jit(mpc.plan_unchecked, static_argnums=2)  # one compile for every candidate's schedule
_value = jax.jit(step_search.plan_value, static_argnums=3)


def test_search_takes_the_best_of_its_candidates():
    """Against each candidate solved alone: the search's plan is the SOLVED candidate of least value
    (ties to the shorter step), batched as single; every chosen duration lies within the limits
    and is not shorter than the step already lasted, every foothold within the step limits."""
    states = random_states(np.random.default_rng(1), P, CFG, 6)
    batched = jax.jit(jax.vmap(lambda s: mpc.plan_unchecked(s, P, CFG)))(states)
    chosen = set()
    for i in range(6):
        st = jax.tree_util.tree_map(lambda a: a[i], states)
        cands = _each_candidate(st, P, CFG)
        values = [v if s == Status.SOLVED else np.inf for _, v, s, _ in cands]
        best = int(np.argmin(values))
        T_best, pl_best = cands[best][0], cands[best][3]
        assert np.isclose(float(batched.step_duration[i]), T_best), (i, values)
        np.testing.assert_allclose(batched.cop[i], pl_best.cop, atol=1e-8)
        np.testing.assert_allclose(batched.footholds[i], pl_best.footholds, atol=1e-8)
        assert P.t_step_min - 1e-9 <= T_best <= P.t_step_max + 1e-9 and T_best >= (int(st.k) + 1) * CFG.T - 1e-9
        feet = np.concatenate([np.asarray(st.stance)[None], np.asarray(batched.footholds[i])])
        d = np.diff(feet, axis=0)
        assert np.all(np.abs(d[:, 0]) <= P.step_max[0] + 1e-7)
        assert np.all((np.abs(d[:, 1]) >= P.lateral_min - 1e-7) & (np.abs(d[:, 1]) <= P.step_max[1] + 1e-7))
        side = np.sign(np.asarray(st.other)[1] - np.asarray(st.stance)[1])
        assert np.all(np.sign(d[:, 1]) == side * np.array([1, -1, 1]))  # alternating: no crossing
        chosen.add(round(T_best, 6))
    one = mpc.plan_unchecked(jax.tree_util.tree_map(lambda a: a[0], states), P, CFG)
    np.testing.assert_allclose(one.cop, batched.cop[0], atol=1e-12)
    assert len(chosen) > 1  # the states are diverse enough to need different durations


def test_nominal_walking_keeps_the_nominal_step_and_a_push_changes_it():
    """From the nominal state the search plans the nominal 0.5 s and walks with it; after the
    walking push of Figs. 8-11 it takes another duration for some step, and recovers."""
    init = fj.initial_state(P, CFG)
    assert np.isclose(float(fj.plan(init, P, CFG).step_duration), 0.5)
    for dv, changed in (((0.0, 0.0), False), ((0.3, 0.1), True)):
        tr = fj.simulate(init, P, CFG, 80, fj.Push(dv=np.array(dv), step=np.asarray(4), k=np.asarray(0)))
        landings = np.flatnonzero(np.diff(np.asarray(tr.step_index)) > 0)
        durations = np.diff(landings) * CFG.T
        assert not np.asarray(tr.fallen).any() and len(durations) >= 5
        assert np.any(~np.isclose(durations, 0.5)) == changed, durations


def test_search_refuses_durations_beyond_its_grid():
    with pytest.raises(fj.ParamsError, match="timing 'search' plans step durations up to"):
        fj.plan(fj.initial_state(P, CFG), P.replace(t_step_max=np.array(1.2)), CFG)


def test_gradients_are_those_of_the_chosen_plan():
    """Differentiated through the search, a plan's CoP has the gradient of the chosen candidate's
    plan alone (fixed timing on its schedule; those gradients are checked against finite
    differences in test_qp.py), in the weights and in the initial CoM state."""
    st = jax.tree_util.tree_map(lambda a: a[3], random_states(np.random.default_rng(2), P, CFG, 4))
    n = int(round(float(mpc.plan_unchecked(st, P, CFG).step_duration) / CFG.T))
    chosen = dict(state=st.replace(n_step=jnp.asarray(n, jnp.int32)), config=CFG.replace(timing="fixed"))
    for name, f in (("weights", lambda w, s, c: mpc.plan_unchecked(s, P.replace(weights=w), c)),
                    ("com", lambda x, s, c: mpc.plan_unchecked(s.replace(com=x), P, c))):
        x0 = P.weights if name == "weights" else st.com
        g_search = jax.grad(lambda x: jnp.sum(f(x, st, CFG).cop[:5] ** 2))(jnp.asarray(x0))
        g_chosen = jax.grad(lambda x: jnp.sum(f(x, chosen["state"], chosen["config"]).cop[:5] ** 2))(jnp.asarray(x0))
        assert np.all(np.isfinite(g_search)) and np.any(np.asarray(g_search) != 0), name
        np.testing.assert_allclose(g_search, g_chosen, rtol=1e-7, atol=1e-9 * float(np.max(np.abs(g_chosen))), err_msg=name)


@pytest.mark.parametrize("name", ["walk_push_search", "recover_multi_search"])
def test_the_papers_pushes_are_recovered_with_searched_timing(name):
    """The walking push of Figs. 8-11 (`flexjax walk`'s default) and the push recovery of Fig. 15 at
    the Herdt size: the paper's rule falls (3.4 s, 0.4 s), the search walks on to the scenario's end
    without a fall (the closed loop's fall test: the capture point leaving the viable region), and
    after the push recovery it stands still."""
    from flexjax import scenarios

    sc = scenarios.make(name)
    rule = scenarios.make(name.replace("_search", "_variable" if name.startswith("walk") else ""))
    fell = np.asarray(fj.simulate(rule.init, rule.params, rule.config, rule.n_samples, rule.push).fallen)
    assert fell.any()
    tr = fj.simulate(sc.init, sc.params, sc.config, sc.n_samples, sc.push)
    assert not np.asarray(tr.fallen).any() and np.all(np.asarray(tr.status) == Status.SOLVED)
    if name.startswith("recover"):
        assert np.all(np.abs(np.asarray(tr.com_vel)[-10:].mean(axis=0)) < 0.01)


HULL = CFG.replace(ds_form="hull")  # the sweep's double-support form
SWING = HULL.replace(swing_choice=True)


def test_swing_choice_needs_the_search():
    with pytest.raises(fj.ConfigError, match="swing_choice"):
        fj.MPCConfig.herdt(timing="variable", swing_choice=True)


def test_swing_choice_alternates_in_walking_and_steps_with_the_other_foot_after_a_push():
    """Walking unpushed, the swing choice keeps the alternating feet and plans what the search plans.
    Pushed towards the swing side at a step's start (180 deg, 0.44 m/s: above the alternating feet's
    capture limit of this state), the search falls and the swing choice recovers: it stands on the
    foot the push moves it towards and steps with the other, each step within the limits and
    without crossing; its push stays below the limit of its own decisions (either foot standing,
    `search.capture_limits(..., swing_choice=True)`)."""
    from flexjax.search import AtPush, capture_limits

    init = fj.initial_state(P, HULL)
    plain = fj.simulate(init, P, HULL, 40)
    swing = fj.simulate(init, P, SWING, 40)
    np.testing.assert_allclose(np.asarray(swing.cop), np.asarray(plain.cop), atol=1e-12)
    # the same feet (another foot would be ~0.2 m off); the two programs' footholds differ by rounding
    np.testing.assert_allclose(np.asarray(swing.stance), np.asarray(plain.stance), rtol=0, atol=1e-9)

    dv = 0.44 * np.asarray(fj.capture.push_direction(180.0))
    push = fj.Push(dv=dv, step=np.asarray(4), k=np.asarray(0))
    at = int(np.flatnonzero(np.asarray(plain.step_index) == 4)[0])
    ref = fj.simulate(init, P, HULL, 80)
    at_push = AtPush(capture_point=np.asarray(ref.capture_point)[at][None], stance=np.asarray(ref.stance)[at][None],
                     other=np.asarray(ref.other)[at][None], ok=np.ones(1, bool))
    rows = jax.tree_util.tree_map(lambda a: np.asarray(a)[None], P)  # one params row per push
    alternating = float(capture_limits([180.0], at_push, rows, HULL.T)[0])
    either = float(capture_limits([180.0], at_push, rows, HULL.T, swing_choice=True)[0])
    assert alternating < 0.44 < either
    assert np.asarray(fj.simulate(init, P, HULL, 80, push).fallen).any()
    tr = fj.simulate(init, P, SWING, 80, push)
    assert not np.asarray(tr.fallen).any() and np.all(np.asarray(tr.status) == Status.SOLVED)
    stance, other = np.asarray(tr.stance), np.asarray(tr.other)
    assert np.array_equal(stance[at], np.asarray(ref.other)[at])  # the feet exchanged at the push
    for i in range(len(stance)):  # the swing foot's target never crosses to the stance foot's other side
        side = 1.0 if other[i, 1] >= stance[i, 1] else -1.0
        f1 = np.asarray(tr.footholds)[i, 0]
        assert side * (f1[1] - stance[i, 1]) >= float(P.lateral_min) - 1e-7
        assert abs(f1[0] - stance[i, 0]) <= float(P.step_max[0]) + 1e-7
