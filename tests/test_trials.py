"""Push trials with early exit and slot refill (flexjax.trials) against full closed-loop runs."""

import functools

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
import pytest

import flexjax as fj
from flexjax import recovery, trials
from flexjax.config import broadcast_params
from flexjax.closed_loop import Push, loop_init, simulate_unchecked

CRIT = recovery.RecoveryCriteria(window_s=3.0)


@pytest.fixture(scope="module")
def setup():
    """Two reference rows (different velocity references), variable timing, Herdt size."""
    p = fj.Params.with_weights("tracking", v_ref=np.array([0.4, 0.0]))
    cfg = fj.MPCConfig.herdt(timing="variable")
    init = fj.initial_state(p, cfg)
    rows_p = broadcast_params(p, (2,)).replace(v_ref=jnp.array([[0.4, 0.0], [0.2, 0.05]]))
    spec = trials.TrialSpec(cfg, CRIT, recovery.n_samples(float(p.t_step), cfg, CRIT), segment=2)
    refs, pool = trials.references(init, rows_p, spec)
    return p, cfg, init, rows_p, spec, refs, pool


def _row(tree, r):
    return jax.tree_util.tree_map(lambda a: a[r], tree)


@functools.partial(jax.jit, static_argnums=(2, 3))
def _full_runs(init, params, cfg, K, dv, step):
    """Batched full closed-loop runs from the initial state (the slow path the trials replace)."""
    run = lambda p, d, s: simulate_unchecked(init, p, cfg, K, Push(dv=d, step=s, k=jnp.asarray(0)))
    return jax.vmap(run)(params, dv, step)


@functools.partial(jax.jit, static_argnums=(3, 4))
def _assessed(trs, refs, params, cfg, crit):
    return jax.vmap(lambda t, r, p: recovery.assess(t, r, p, cfg, crit))(trs, refs, params)


def test_references_are_the_unpushed_runs_and_start_at_the_push(setup):
    """`references` gives `simulate`'s unpushed run, and its pool state at the push sample continues it."""
    p, cfg, init, rows_p, spec, refs, pool = setup
    fulls = _full_runs(init, rows_p, cfg, spec.K, jnp.zeros((2, 2)), jnp.full((2,), -1))
    for r in range(2):
        full = _row(fulls, r)
        np.testing.assert_allclose(np.asarray(refs.com[r]), np.asarray(full.com), rtol=0, atol=1e-9)
        i0 = int(pool.i0[r])
        assert i0 == int(recovery.push_index(full, CRIT.push_step)) and 0 < i0 < spec.K
        assert int(full.step_index[i0]) == CRIT.push_step and int(full.k[i0]) == 0
        start = _row(pool.start, r)
        np.testing.assert_allclose(np.asarray(start.gait.stance), np.asarray(full.stance[i0]), atol=1e-12)
        np.testing.assert_allclose(np.asarray(start.plant[0]), np.asarray(full.com[i0]), atol=1e-12)
        assert int(start.step) == CRIT.push_step and not bool(start.pushed)
    init_loop = loop_init(init, cfg)
    assert init_loop.z_prev.shape == (cfg.n_var,) and bool(jnp.all(jnp.isnan(init_loop.z_prev)))


def test_trials_match_full_runs_assessed(setup):
    """Every trial's verdict and recovery time equal `recovery.assess` of the full run from the
    initial state, with fewer slots than trials (slots are refilled) and trials given in any order;
    the set mixes recovered pushes and falls."""
    p, cfg, init, rows_p, spec, refs, pool = setup
    rng = np.random.default_rng(3)
    n = 14
    rows = rng.integers(0, 2, n)
    ang = rng.uniform(0, np.pi, n)
    mag = rng.uniform(0.05, 0.9, n)
    dv = np.stack([np.sin(ang), -np.cos(ang)], axis=1) * mag[:, None]
    rec, rt = trials.run(pool, rows, dv, spec, slots=4)
    pr = _row(rows_p, rows)
    trs = _full_runs(init, pr, cfg, spec.K, jnp.asarray(dv), jnp.full((n,), CRIT.push_step))
    want_rec, want_rt = (np.asarray(a) for a in _assessed(trs, _row(refs, rows), pr, cfg, CRIT))
    np.testing.assert_array_equal(rec, want_rec)
    assert 3 <= rec.sum() <= n - 3, rec  # both outcomes are exercised
    np.testing.assert_allclose(rt, want_rt, rtol=0, atol=1e-9)
    assert np.all(np.isfinite(rt) == rec)
    # one slot per trial, and the reverse order: the same verdicts
    rec2, rt2 = trials.run(pool, rows[::-1], dv[::-1], spec, slots=n)
    np.testing.assert_array_equal(rec2[::-1], rec)
    np.testing.assert_array_equal(rt2[::-1], rt)


def test_bad_trial_input_is_rejected(setup):
    *_, spec, refs, pool = setup
    with pytest.raises(fj.ConfigError, match="one dv per trial"):
        trials.run(pool, np.zeros(3, int), np.zeros((2, 2)), spec)
    with pytest.raises(fj.ConfigError, match="slots"):
        trials.run(pool, np.zeros(2, int), np.zeros((2, 2)), spec, slots=0)
    assert trials.slot_count(10, None) == 4 and trials.slot_count(10, 64) == 10
    assert trials.slot_count(1, None, n_devices=4) == 4


def test_continued_on_the_same_plant_is_the_same_run(setup):
    """Trials moved to a plant at the push sample (`trials.continued`, `search.on_plant`) start from the
    state the reference run measured there: on the same plant, the same runs, pool and verdicts."""
    from flexjax import search

    p, cfg, init, rows_p, spec, refs, pool = setup
    runs, moved = trials.continued(pool, refs, spec.plant, spec)
    for name in ("com", "com_vel", "cop", "stance", "footholds", "capture_point"):
        np.testing.assert_allclose(np.asarray(getattr(runs, name)), np.asarray(getattr(refs, name)), rtol=0,
                                   atol=1e-9, err_msg=name)
    np.testing.assert_array_equal(np.asarray(runs.status), np.asarray(refs.status))
    np.testing.assert_array_equal(np.asarray(moved.i0), np.asarray(pool.i0))
    np.testing.assert_allclose(np.asarray(moved.start.plant[1]), np.asarray(pool.start.plant[1]), rtol=0, atol=0)
    rows = np.array([0, 1, 0, 1])
    dv = np.array([[0.0, 0.2], [0.3, -0.1], [0.0, 0.8], [-0.5, 0.0]])
    for a, b in zip(trials.run(moved, rows, dv, spec, slots=4), trials.run(pool, rows, dv, spec, slots=4)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)
    bt = search.batch_setup([0.0, 90.0], p, cfg, init, CRIT)
    with pytest.raises(ValueError, match="keep_reference_runs"):
        search.on_plant(bt, spec.plant)
    bt = search.batch_setup([0.0, 90.0], p, cfg, init, CRIT, keep_reference_runs=True)
    other = search.on_plant(bt, spec.plant)
    np.testing.assert_array_equal(other.at_push.ok, bt.at_push.ok)
    np.testing.assert_allclose(other.at_push.capture_point, bt.at_push.capture_point, rtol=0, atol=1e-12)
    np.testing.assert_allclose(search.limits(other)[0], search.limits(bt)[0], rtol=0, atol=1e-12)
