import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
import pytest

import flexjax as fj
from flexjax import capture, recovery, scenarios
from flexjax.closed_loop import Push, simulate, simulate_unchecked
from flexjax.sweep import SweepSpec
from conftest import cast_tree
from test_support import feet_hull, outside

DS_FORMS = ("rotated", "midpoint", "coincide", "hull")


@pytest.fixture(scope="module")
def walks():
    """Nominal walking (tracking weights) with each double-support form, plus a pushed run."""
    out = {}
    p = fj.Params.with_weights("tracking", v_ref=np.array([0.4, 0.0]))
    for form in DS_FORMS:
        cfg = fj.MPCConfig.herdt(ds_form=form)
        init = fj.initial_state(p, cfg)
        out[form] = (cfg, p, simulate(init, p, cfg, 60, None))
    cfg = fj.MPCConfig.herdt()
    init = fj.initial_state(p, cfg)
    out["pushed"] = (cfg, p, simulate(init, p, cfg, 60, Push(dv=np.array([0.3, 0.1]), step=np.asarray(4), k=np.asarray(0))))
    return out


def _lip_hold(c, v, p, omega, dt):
    """The closed-form LIP (cosh / sinh) under the CoP p held for dt [s], both axes."""
    ch, sh = np.cosh(omega * dt), np.sinh(omega * dt)
    return p + (c - p) * ch + v / omega * sh, (c - p) * omega * sh + v * ch


def _lip_rollout(com0, vel0, cop, omega, T, dv=None, push_at=None):
    """Independent closed-form LIP solution per sample, both axes."""
    c, v = np.array(com0, float), np.array(vel0, float)
    cs, vs = [], []
    for j in range(cop.shape[0]):
        if push_at is not None and j == push_at:
            v = v + dv
        cs.append(c.copy()); vs.append(v.copy())
        c, v = _lip_hold(c, v, cop[j], omega, T)
    return np.array(cs), np.array(vs)


@pytest.mark.parametrize("name", [*DS_FORMS, "pushed"])
def test_com_follows_exact_lip_for_realised_cop(walks, name):
    cfg, p, tr = walks[name]
    cop = np.asarray(tr.cop)
    push_at = None
    dv = None
    if name == "pushed":
        push_at = int(np.flatnonzero((np.asarray(tr.step_index) == 4) & (np.asarray(tr.k) == 0))[0])
        dv = np.array([0.3, 0.1])
    cs, vs = _lip_rollout(tr.com[0], tr.com_vel[0], cop, np.sqrt(9.81), cfg.T, dv, push_at)
    fallen = np.asarray(tr.fallen)
    # after a fall the state freezes; compare up to and including the first fallen sample
    K = int(np.argmax(fallen)) + 1 if fallen.any() else len(fallen)
    assert K > 5
    np.testing.assert_allclose(np.asarray(tr.com)[:K], cs[:K], atol=1e-9)
    np.testing.assert_allclose(np.asarray(tr.com_vel)[:K], vs[:K], atol=1e-9)


def test_coincide_form_falls_sideways_from_standing(walks):
    """Fig. 6c from a standing start (DESIGN.md): with the "coincide" double support the CoP cannot
    move between the feet, so the planner, solving every sample, keeps the realised CoP in the stance
    foot's box also in double support, the CoM drifts sideways and the capture point
    leaves the viable region sideways (its lateral offset from the stance foot more than twice its
    forward one; measured at the fall, sample 11: 0.23 m against 0.065 m, the CoM 0.19 m to the side).
    The rotated form from the same start, weights and reference walks, its CoM within 5 cm of the
    walking line (measured: 2 cm), so the fall is the form's, not the start's or the controller's."""
    cfg, p, tr = walks["coincide"]
    assert np.asarray(tr.fallen).any()
    i = int(np.argmax(np.asarray(tr.fallen)))
    assert i <= 3 * 5  # by the start of the fourth step (measured: sample 11, 1.1 s, in the third)
    assert np.all(np.asarray(tr.status)[:i + 1] == fj.Status.SOLVED)  # not a failed solve
    cop, st, com, xi = (np.asarray(a)[:i + 1] for a in (tr.cop, tr.stance, tr.com, tr.capture_point))
    m = np.asarray(p.cop_margins)
    rel = cop - st  # double support included: the CoP stays on the stance foot
    assert np.all(rel[:, 0] >= -m[0] - 1e-9) and np.all(rel[:, 0] <= m[1] + 1e-9)
    assert np.all(rel[:, 1] >= -m[2] - 1e-9) and np.all(rel[:, 1] <= m[3] + 1e-9)
    off = np.abs(xi[i] - st[i])
    assert off[1] > 2.0 * off[0], off  # sideways
    assert abs(com[i, 1]) > 0.1, com[i]
    cfg_r, p_r, tr_r = walks["rotated"]
    np.testing.assert_array_equal(np.asarray(p_r.weights), np.asarray(p.weights))
    assert not np.asarray(tr_r.fallen).any()
    assert np.max(np.abs(np.asarray(tr_r.com)[:, 1])) < 0.05


@pytest.mark.parametrize("form", ["rotated", "midpoint", "hull"])
def test_realised_cop_in_support_and_steps_within_limits(walks, form):
    cfg, p, tr = walks[form]
    assert np.all(np.asarray(tr.status) == fj.Status.SOLVED)
    assert not np.asarray(tr.fallen).any()
    # the plan's first CoP already lies in the support region: no saturation needed
    assert np.max(np.asarray(tr.cop_violation)) < 1e-7
    cop, st, ot, sup = (np.asarray(a) for a in (tr.cop, tr.stance, tr.other, tr.support))
    m = np.asarray(p.cop_margins)
    ss = sup > 0
    rel = cop[ss] - st[ss]
    assert np.all(rel[:, 0] >= -m[0] - 1e-9) and np.all(rel[:, 0] <= m[1] + 1e-9)
    assert np.all(rel[:, 1] >= -m[2] - 1e-9) and np.all(rel[:, 1] <= m[3] + 1e-9)
    # realised footholds against eqs. (23), (24)
    idx = np.flatnonzero(np.diff(np.asarray(tr.step_index)) > 0) + 1
    feet = np.concatenate([st[:1], st[idx]])
    d = np.diff(feet, axis=0)
    assert len(d) >= 8
    assert np.all(np.abs(d[:, 0]) <= 0.3 + 1e-9)
    assert np.all(np.abs(d[:, 1]) <= 0.3 + 1e-9) and np.all(np.abs(d[:, 1]) >= 0.2 - 1e-9)
    assert np.all(np.sign(d[1:, 1]) == -np.sign(d[:-1, 1]))  # alternating sides, no crossing


@pytest.mark.parametrize("ds_form", ["rotated", "hull"])
def test_double_support_cop_stays_in_the_feet(ds_form):
    """A 0.25 m/s push to the right (0 deg) at the start of the 5th step, the sweep's setting: the
    realised CoP never leaves the feet's convex hull (scipy's, tests/test_support.py) in double
    support nor the stance foot's box in single support. The "hull" planner never commands a CoP
    the feet cannot realise and recovers; the rotated box (eqs. 17-20) commands one outside the
    hull, so the CoP is saturated, which rules the trial out (`recovery.sample_failed`)."""
    spec = SweepSpec(ds_form=ds_form)
    cfg, p = spec.config("variable"), spec.params()
    dv = 0.25 * np.asarray(capture.push_direction(np.array([0.0])))[0]
    tr = simulate(spec.init(cfg), p, cfg, 80, Push(dv=dv, step=np.asarray(4), k=np.asarray(0)))
    cop, st, ot, sup = (np.asarray(a) for a in (tr.cop, tr.stance, tr.other, tr.support))
    assert np.all(np.asarray(tr.status) == fj.Status.SOLVED)
    for i in range(cop.shape[0]):
        if sup[i] == 0:
            assert outside(feet_hull(ot[i], st[i]), cop[i]) < 1e-9, i
        else:
            m = np.asarray(p.cop_margins)
            rel = cop[i] - st[i]
            assert -m[0] - 1e-9 <= rel[0] <= m[1] + 1e-9 and -m[2] - 1e-9 <= rel[1] <= m[3] + 1e-9, i
    saturated = np.asarray(tr.cop_violation) > recovery.COP_TOL
    if ds_form == "hull":
        assert not saturated.any() and not np.asarray(tr.fallen).any()
    else:
        assert saturated.any() and np.all(sup[saturated] == 0)


def test_nominal_walking_reaches_reference(walks):
    cfg, p, tr = walks["rotated"]
    v = np.asarray(tr.com_vel)
    assert abs(v[-20:, 0].mean() - 0.4) < 0.01
    assert abs(v[-20:, 1].mean()) < 0.01


def test_paper_weights_walk_slowly(walks):
    """Table 2's weights read literally (the CoM-acceleration term dominates; the README's reading of the weights) walk,
    but accelerate from rest towards the 0.4 m/s reference slowly and level off far below it: the
    forward velocity rises at every sample, its rise over the last step is under a quarter of that
    over the first, and it ends between 0.04 and 0.1 m/s (measured: 0.053 m/s after 6 s; the rise
    0.0123 then 0.0007 m/s per step). It is a working closed loop nonetheless: every solve SOLVED, no
    fall, a step every nominal 0.5 s on alternating sides, the first plan and the realised CoM the
    exact LIP's response to their CoPs. The tracking weights on the same configuration, start and
    reference reach 0.4 m/s within 0.01. A controller that does nothing (the CoM at rest) fails the
    rise, one that tracks the reference fails the bound."""
    from conftest import assert_plan_obeys_lip

    p = fj.Params(v_ref=np.array([0.4, 0.0]))
    np.testing.assert_array_equal(np.asarray(p.weights), fj.config.WEIGHT_SETS["paper"])
    cfg = fj.MPCConfig.herdt()
    init = fj.initial_state(p, cfg)
    tr = simulate(init, p, cfg, 60, None)
    assert np.all(np.asarray(tr.status) == fj.Status.SOLVED) and not np.asarray(tr.fallen).any()
    cs, vs = _lip_rollout(tr.com[0], tr.com_vel[0], np.asarray(tr.cop), float(p.omega), cfg.T)
    np.testing.assert_allclose(np.asarray(tr.com), cs, atol=1e-9)
    np.testing.assert_allclose(np.asarray(tr.com_vel), vs, atol=1e-9)
    batched = lambda tree: jax.tree_util.tree_map(lambda a: jnp.asarray(a)[None], tree)
    assert_plan_obeys_lip(batched(fj.plan(init, p, cfg)), batched(init), p, cfg)
    vx = np.asarray(tr.com_vel)[:, 0]
    assert vx[0] == 0.0 and np.all(np.diff(vx) > 0), vx  # from rest, rising at every sample
    assert vx[-1] - vx[-6] < 0.25 * (vx[5] - vx[0]), vx  # levelling off
    assert 0.04 < vx[-1] < 0.1, vx[-1]
    assert np.asarray(tr.com_vel)[-20:, 0].mean() < 0.1
    steps = np.asarray(tr.step_index)
    np.testing.assert_array_equal(np.flatnonzero(np.diff(steps)) + 1, np.arange(5, 60, 5))
    dy = np.diff(np.asarray(tr.stance)[np.arange(0, 60, 5), 1])
    assert np.all(np.sign(dy[1:]) == -np.sign(dy[:-1])) and np.all(np.abs(dy) >= float(p.lateral_min) - 1e-9), dy
    cfg_t, p_t, tr_t = walks["rotated"]
    assert cfg_t == cfg and np.array_equal(np.asarray(p_t.v_ref), np.asarray(p.v_ref))
    assert abs(np.asarray(tr_t.com_vel)[-20:, 0].mean() - 0.4) < 0.01


def test_variable_timing_shortens_steps_after_forward_push():
    res = {}
    for timing in ("variable", "fixed"):
        sc = scenarios.make("walk_push_variable")
        cfg = sc.config.replace(timing=timing)
        p = sc.params.replace(v_ref=np.array([0.4, 0.0]))
        tr = simulate(fj.initial_state(p, cfg), p, cfg, 50, Push(dv=np.array([0.5, 0.0]), step=np.asarray(4), k=np.asarray(0)))
        res[timing] = tr
    n_var = np.asarray(res["variable"].n_step)
    assert n_var.min() < 5 and n_var.min() >= 3  # shortened, never below t_step_min = 0.3 s
    assert np.all(np.asarray(res["fixed"].n_step) == 5)
    assert not np.asarray(res["variable"].fallen).any()
    assert np.asarray(res["fixed"].fallen).any()


@pytest.mark.parametrize("name", ["walk_push_variable", pytest.param("recover_multi", marks=pytest.mark.slow)])
def test_warm_start_gives_the_cold_start_trajectory(name):
    """SolverConfig(warm_start=True) starts each closed-loop solve from the previous plan advanced
    by one sample: where it starts changes, the solutions (hence the trajectory) do not."""
    sc = scenarios.make(name)
    warm_cfg = sc.config.replace(solver=fj.SolverConfig(warm_start=True))
    cold = simulate(sc.init, sc.params, sc.config, sc.n_samples, sc.push)
    warm = simulate(sc.init, sc.params, warm_cfg, sc.n_samples, sc.push)
    assert np.all(np.asarray(warm.status) == np.asarray(cold.status))
    for field in ("com", "com_vel", "cop", "footholds", "step_duration"):
        np.testing.assert_allclose(np.asarray(getattr(warm, field)), np.asarray(getattr(cold, field)), atol=1e-8,
                                   err_msg=field)


@pytest.mark.parametrize("backend", ["ipm", "riccati"])
def test_warm_start_is_used_in_the_closed_loop(backend):
    """The start matters where the solver is short of iterations. Riccati, 6 iterations per solve:
    the warm-started closed loop solves most samples and walks through the push, the cold one
    solves few (measured, 2-core CPU: 94 % against 15 %). The dense IPM's polish reaches the active
    set even from crude IPM points (6 iterations: 96 % cold, 98 % warm), so there the start shows at
    2 iterations as a different closed loop (measured: 85 % cold, 26 % warm, the statuses differ at
    66 % of the samples, and the warm run falls at sample 25 while the cold one walks on; with a fall
    test whose viable region leaves the double supports out, 85 % and 86 %, differing at 19 %).
    Fails if the previous plan never reaches the solver (the two runs would be identical)."""
    sc = scenarios.make("walk_push_variable")
    iterations = {"ipm": 2, "riccati": 6}[backend]
    runs = {warm: simulate(sc.init, sc.params, sc.config.replace(
        solver=fj.SolverConfig(backend=backend, iterations=iterations, warm_start=warm)), sc.n_samples, sc.push)
        for warm in (False, True)}
    solved = {warm: np.mean(np.asarray(tr.status) == fj.Status.SOLVED) for warm, tr in runs.items()}
    if backend == "riccati":
        assert solved[True] > 0.85 and solved[False] < 0.5, solved
        assert not np.asarray(runs[True].fallen).any()
    else:
        differ = np.mean(np.asarray(runs[True].status) != np.asarray(runs[False].status))
        apart = np.max(np.abs(np.asarray(runs[True].com) - np.asarray(runs[False].com)))
        assert differ > 0.1 and apart > 0.05, (differ, apart, solved)


def _pushed_loop(cfg, K: int = 30):
    """(run, loss) of a K-sample closed loop pushed by (0.2, 0.05) m/s at the 5th step, both of
    (theta (16,), params, init): theta perturbs the log-weights (0:6), step_max (6:8), cop_margins
    (8:12), the initial CoM velocity (12:14) and the push (14:16), in theta's dtype. loss: weighted
    sums of the CoM position, velocity and realised CoP."""
    def run(theta, params, init):
        p = params.replace(weights=params.weights * jnp.exp(theta[:6]), step_max=params.step_max + theta[6:8],
                           cop_margins=params.cop_margins + theta[8:12])
        push = Push(dv=jnp.array([0.2, 0.05], theta.dtype) + theta[14:16], step=jnp.asarray(4), k=jnp.asarray(0))
        return simulate_unchecked(init.replace(com_vel=init.com_vel + theta[12:14]), p, cfg, K, push)

    def loss(theta, params, init):
        tr = run(theta, params, init)
        w = jnp.linspace(0.5, 1.5, K, dtype=theta.dtype)[:, None]
        return jnp.sum(w * tr.com) + jnp.sum(w * tr.com_vel) + 0.3 * jnp.sum(tr.cop)

    return run, loss


@pytest.mark.parametrize("timing", [pytest.param("fixed", marks=pytest.mark.slow), "variable"])  # fixed: slow run (time)
def test_closed_loop_gradient_matches_finite_differences(timing):
    """jax.grad of a scalar of a 30-sample pushed closed loop (weighted sums of CoM position,
    velocity and realised CoP; push (0.2, 0.05) m/s at the 5th step, the "hull" double support, no
    fall, no saturation) with respect to the log-weights, step limits, CoP margins, the initial CoM
    velocity and the push, against central differences (step 1e-6). Measured (2-core CPU): within
    1.2e-5 of the largest derivative, both timings. (With the rotated or midpoint form and the
    default margins the commanded CoP lies on a face of the feet's hull, where the plant's
    saturation has a kink: d/d cop_margins[0] is then 3.4-3.8 off, the one-sided derivatives
    differing.)"""
    sc = scenarios.make("walk_push_variable")
    run_, loss_ = _pushed_loop(sc.config.replace(timing=timing, ds_form="hull"))
    run = lambda theta: run_(theta, sc.params, sc.init)
    loss = lambda theta: loss_(theta, sc.params, sc.init)
    zero = jnp.zeros(16)
    tr = jax.jit(run)(zero)
    assert np.all(np.asarray(tr.status) == fj.Status.SOLVED) and not np.asarray(tr.fallen).any()
    assert np.max(np.asarray(tr.cop_violation)) < recovery.COP_TOL
    assert np.any(np.asarray(tr.step_index) >= 5)  # the push happened and a step followed
    grad = np.asarray(jax.jit(jax.grad(loss))(zero))
    f = jax.jit(loss)
    eye = np.eye(16) * 1e-6
    fd = np.array([(float(f(jnp.asarray(e))) - float(f(jnp.asarray(-e)))) / 2e-6 for e in eye])
    assert np.sum(np.abs(fd) > 1e-3) >= 10  # most parameters matter
    assert np.max(np.abs(grad - fd)) <= 1e-4 * np.max(np.abs(fd)), (grad, fd)


@pytest.mark.slow
def test_closed_loop_float32_gradient_matches_float64():
    """The closed loop of test_closed_loop_gradient_matches_finite_differences (variable timing,
    30 samples, pushed) with the Riccati backend, every input in float32: its jax.grad of the same
    scalar against the float64 gradient (which that test checks against central differences, with
    the IPM; the two backends solve the same QPs). Within 5e-5 of the largest derivative. Measured
    (2-core CPU): 2.0e-6 (fixed timing 2.5e-6; the dense IPM 1.1e-5). The closed loop chains every
    solve's initial-state derivative through the next, so a backward pass that sums d/dx0 through
    the open-loop LIP fails this (measured: 2.5e-3). Slow (~40 s alone, ~80 s beside another
    module); the default run's guard of the same backward pass is
    test_riccati.py::test_riccati_float32_gradients_match_float64."""
    sc = scenarios.make("walk_push_variable")
    _, loss = _pushed_loop(sc.config.replace(ds_form="hull", solver=fj.SolverConfig(backend="riccati")))
    grad = jax.jit(jax.grad(loss))
    g = {}
    for dt in (jnp.float64, jnp.float32):
        out = grad(*cast_tree((jnp.zeros(16), sc.params, sc.init), dt))
        assert out.dtype == dt
        g[dt] = np.asarray(out, np.float64)
    assert np.sum(np.abs(g[jnp.float64]) > 1e-3) >= 10  # most parameters matter
    err = np.max(np.abs(g[jnp.float32] - g[jnp.float64])) / np.max(np.abs(g[jnp.float64]))
    print(f"\n[closed-loop float32 gradient, riccati] {err:.1e} of the largest derivative")
    assert err <= 5e-5, (g[jnp.float32], g[jnp.float64])


def test_solver_config_rejects_non_bool_warm_start():
    with pytest.raises(fj.FlexjaxError, match="warm_start"):
        fj.SolverConfig(warm_start=1)


def test_plan_init_is_a_start_not_a_constraint():
    """plan(..., init=z) solves the same QP from a given start; a wrong-shaped init is rejected."""
    from flexjax.mpc import advance_solution

    cfg = fj.MPCConfig.herdt()
    p = fj.Params.with_weights("tracking", v_ref=np.array([0.4, 0.0]))
    state = fj.initial_state(p, cfg, com_vel=(0.2, 0.0))
    cold = fj.plan(state, p, cfg)
    for init in (advance_solution(cold.z, state, cfg), np.zeros(cfg.n_var), np.full(cfg.n_var, np.nan)):
        warm = fj.plan(state, p, cfg, init=init)
        assert int(warm.status) == fj.Status.SOLVED
        np.testing.assert_allclose(np.asarray(warm.z), np.asarray(cold.z), atol=1e-8)
    with pytest.raises(fj.FlexjaxError, match="init must have shape"):
        fj.plan(state, p, cfg, init=np.zeros(cfg.n_var + 1))


def test_failed_solves_keep_the_last_plan():
    """Solves that do not converge (six Riccati interior-point iterations: some end SOLVED, most not;
    the dense IPM's polish solves nearly all samples even after one iteration) do
    not steer the feet: the swing foot lands where the last successful plan put it (not at a failed
    iterate's foothold), within the step limits; the applied CoP stays finite."""
    p = fj.Params.with_weights("tracking", v_ref=np.array([0.4, 0.0]))
    cfg = fj.MPCConfig.herdt(solver=fj.SolverConfig(backend="riccati", iterations=6))
    init = fj.initial_state(p, cfg)
    tr = simulate(init, p, cfg, 12)
    status, steps = np.asarray(tr.status), np.asarray(tr.step_index)
    first = int(np.argmax(steps == 1))  # the first sample after the first landing
    assert status[first - 1] != fj.Status.SOLVED and (status[:first] == fj.Status.SOLVED).any(), status
    last_ok = int(np.flatnonzero(status[:first] == fj.Status.SOLVED)[-1])
    landed, planned = np.asarray(tr.stance)[first], np.asarray(tr.footholds)
    np.testing.assert_allclose(landed, planned[last_ok, 0], atol=1e-12)
    assert np.max(np.abs(landed - planned[first - 1, 0])) > 1e-3  # the failed iterate's foothold differs
    np.testing.assert_allclose(np.asarray(tr.other)[first], np.asarray(init.stance), atol=1e-12)
    d = np.abs(landed - np.asarray(init.stance))
    assert d[0] <= float(p.step_max[0]) + 1e-12 and float(p.lateral_min) - 1e-12 <= d[1] <= float(p.step_max[1]) + 1e-12
    assert np.all(np.isfinite(np.asarray(tr.cop)))


def _landing_times(tr):
    """Times [s] at which the swing foot landed: the touchdown inside the sample before each new step."""
    steps, t, td = np.asarray(tr.step_index), np.asarray(tr.t), np.asarray(tr.touchdown)
    i = np.flatnonzero(np.diff(steps))
    return t[i] + td[i]


def _two_piece_lip(tr, omega, T, push_at, dv):
    """Independent closed-form LIP per sample (`_lip_hold`): `cop` up to the touchdown, `cop_after` from it."""
    com, vel = np.asarray(tr.com), np.asarray(tr.com_vel)
    cop, after, td = np.asarray(tr.cop), np.asarray(tr.cop_after), np.asarray(tr.touchdown)
    c, v, cs, vs = com[0].copy(), vel[0].copy(), [], []
    for j in range(len(td)):
        if j == push_at:
            v = v + dv
        cs.append(c.copy()); vs.append(v.copy())
        for dt, p in ((td[j], cop[j]), (T - td[j], after[j])):
            c, v = _lip_hold(c, v, p, omega, dt)
    return np.array(cs), np.array(vs)


@pytest.mark.parametrize("timing", ["fixed", "variable"])
def test_exact_landing_steps_last_the_planned_duration_and_follows_the_lip(timing):
    """With MPCConfig(landing="exact") the foot lands at the planned duration inside its sample (Herdt size,
    T = 0.1 s): fixed timing with t_step = 0.473 s steps every 0.473 s; variable timing after a forward
    push of 0.5 m/s shortens steps to durations off the sample grid, never below t_step_min. The CoM
    follows the LIP with the CoP held piecewise constant around each touchdown, to 1e-9."""
    cfg = fj.MPCConfig.herdt(timing=timing, ds_form="hull", landing="exact")
    p = fj.Params.with_weights("tracking", v_ref=np.array([0.4, 0.0]),
                               t_step=np.array(0.473 if timing == "fixed" else 0.5))
    dv = np.array([0.2, 0.05]) if timing == "fixed" else np.array([0.5, 0.0])
    tr = simulate(fj.initial_state(p, cfg), p, cfg, 50, Push(dv=dv, step=np.asarray(4), k=np.asarray(0)))
    assert not np.asarray(tr.fallen).any() and np.all(np.asarray(tr.status) == fj.Status.SOLVED)
    durations = np.diff(_landing_times(tr))
    td = np.asarray(tr.touchdown)
    assert np.sum(td < cfg.T - 1e-9) >= 3  # landings inside samples
    if timing == "fixed":
        np.testing.assert_allclose(durations, 0.473, atol=1e-9)
    else:
        off_grid = np.abs(durations / cfg.T - np.round(durations / cfg.T)) > 1e-3
        assert durations.min() < 0.45 and durations.min() >= 0.3 - 1e-9 and off_grid.any(), durations
    push_at = int(np.flatnonzero((np.asarray(tr.step_index) == 4) & (np.asarray(tr.k) == 0))[0])
    cs, vs = _two_piece_lip(tr, float(p.omega), cfg.T, push_at, dv)
    np.testing.assert_allclose(np.asarray(tr.com), cs, atol=1e-9)
    np.testing.assert_allclose(np.asarray(tr.com_vel), vs, atol=1e-9)


def test_exact_landing_on_the_grid_is_the_sample_landing():
    """Nominal walking with steps of whole samples (t_step 0.5 s at T = 0.1 s): exact landing gives the
    sample grid's run, to the solver's accuracy."""
    p = fj.Params.with_weights("tracking", v_ref=np.array([0.4, 0.0]))
    cfg = fj.MPCConfig.herdt(ds_form="hull")
    a = simulate(fj.initial_state(p, cfg), p, cfg, 40)
    b = simulate(fj.initial_state(p, cfg), p, cfg.replace(landing="exact"), 40)
    np.testing.assert_array_equal(np.asarray(a.step_index), np.asarray(b.step_index))
    np.testing.assert_allclose(np.asarray(b.com), np.asarray(a.com), atol=1e-6)
    np.testing.assert_array_equal(np.asarray(a.touchdown), cfg.T)


def test_exact_landing_gradient_through_the_landing_time_matches_finite_differences():
    """d/dt_step of the CoM state after the first and second landings (fine size, fixed timing, t_step =
    0.473 s, exact landing: the path runs through the touchdown inside the sample) against central
    differences; each output on its own and their sum, since a backward pass that drops a solve for one
    cotangent and not another is not linear (the dense QP's adjoint once zeroed a solve whose refinement
    reached 1e-13 but not its stop test)."""
    cfg = fj.MPCConfig.fine(timing="fixed", ds_form="hull", landing="exact")
    p = fj.Params.with_weights("tracking", v_ref=np.array([0.4, 0.0]), t_step=np.array(0.473))
    init = fj.initial_state(p, cfg)

    def outs(ts):
        tr = simulate_unchecked(init, p.replace(t_step=ts), cfg, 22)
        return jnp.stack([tr.com[11, 0], tr.com_vel[11, 1], tr.com[21, 1], tr.com_vel[21, 0]])

    f = jax.jit(outs)
    h = 1e-4
    fd = (np.asarray(f(jnp.asarray(0.473 + h))) - np.asarray(f(jnp.asarray(0.473 - h)))) / (2 * h)
    grads = [float(jax.jit(jax.grad(lambda ts, i=i: outs(ts)[i]))(jnp.asarray(0.473))) for i in range(4)]
    total = float(jax.jit(jax.grad(lambda ts: jnp.sum(outs(ts))))(jnp.asarray(0.473)))
    assert np.max(np.abs(fd)) > 1e-2  # the landing time moves the state
    np.testing.assert_allclose(grads, fd, rtol=1e-4, atol=1e-6 * np.max(np.abs(fd)))
    np.testing.assert_allclose(total, np.sum(fd), rtol=1e-4)


def test_exact_landing_is_refused_where_it_does_not_apply():
    with pytest.raises(fj.FlexjaxError, match="landing"):
        fj.MPCConfig(landing="sometimes")
    with pytest.raises(fj.FlexjaxError, match="timing 'variable' or 'fixed'"):
        fj.MPCConfig(timing="search", landing="exact")
    with pytest.raises(fj.FlexjaxError, match="landing 'exact'"):
        SweepSpec(methods=("variable", "exact"), landing="exact")

    from flexjax.plants import LIPPlant

    class Coarse(LIPPlant):
        lands_inside_sample = False

    p = fj.Params.with_weights("tracking")
    cfg = fj.MPCConfig.herdt(landing="exact")
    with pytest.raises(fj.FlexjaxError, match="inside a sample"):
        simulate(fj.initial_state(p, cfg), p, cfg, 3, None, Coarse())
