"""The stage-wise QP (flexjax.stagewise) and its Riccati interior point solver (flexjax.qp.riccati):
the stage-wise QP is build_qp's QP; riccati plans agree with a CPU reference on random states at
both sizes; infeasible and NaN instances in a batch; implicit gradients against finite
differences; the closed loop; float32 plans against float64 plans.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flexjax as fj
from flexjax import stagewise
from flexjax.mpc import plan_unchecked, build_qp
from flexjax.qp import riccati, stage_qp, stage_solve
from flexjax.qp.status import Status

from conftest import assert_plan_obeys_lip, cast_tree, index, nan_cotangent, random_states, reference_solve
from test_qp import (CONFIGS, P64, _GROUPS, _NTHETA, _perturbed, batch_params, check_gradient_groups, group_errors,
                     v_ref_batch)

RICCATI = fj.SolverConfig(backend="riccati")


def _ric(config):
    return config.replace(solver=RICCATI)


# stagewise.build compiled (one program per config; run op by op it takes ~0.8 s per state at the Herdt size)
_build = jax.jit(stagewise.build, static_argnums=2)


@functools.lru_cache(maxsize=None)
def ric_plan_and_qp(config):
    """jit(vmap) of (riccati plan, build_qp's (H, g, G, h)) over states and params."""
    def one(state, params):
        return plan_unchecked(state, params, _ric(config)), build_qp(state, params, config)[:4]

    return jax.jit(jax.vmap(one))


@pytest.mark.slow
def test_stage_qp_is_build_qp():
    """Same optimum: quadprog on the condensed stage-wise QP (`stage_qp.condense`, plus the
    closed-form step durations) against quadprog on build_qp's QP, at both sizes. (Every paper
    ds_form, objective and timing: `test_riccati_agrees_with_reference`; the "hull" form:
    test_qp's `test_hull_form_agrees_with_reference`.)"""
    rng = np.random.default_rng(21)
    worst = 0.0
    build = jax.jit(stagewise.build, static_argnums=2)
    for config in CONFIGS[:2] + [fj.MPCConfig.paper()]:  # rotated + walk, midpoint + recover_one; paper
        states = random_states(rng, P64, config, 2)
        for i in range(2):
            s = index(states, i)
            qp, _, Ts = build(s, P64, config)
            z_st, _ = reference_solve(*stage_qp.condense(qp))
            z_ref, _ = reference_solve(*build_qp(s, P64, config)[:4])
            assert (z_st is None) == (z_ref is None)
            if z_ref is None:
                continue
            u, f = stage_qp.split_z(qp, jnp.asarray(z_st))
            z = stagewise.to_paper(u, jnp.stack([f[:config.M], f[config.M:]], -1), Ts, config)
            worst = max(worst, float(np.max(np.abs(np.asarray(z) - z_ref))))
    print(f"\n[stage-wise = condensed] max |dz| = {worst:.1e}")
    assert worst < 1e-8


@pytest.fixture(scope="module")
def agreement():
    """Riccati plans of random states over CONFIGS (128 each) and their reference solutions."""
    rng = np.random.default_rng(4321)
    out = []
    for config in CONFIGS:
        n = 128
        states = random_states(rng, P64, config, n)
        params = batch_params(P64, n, v_ref=v_ref_batch(rng, n))
        plans, qp = jax.block_until_ready(ric_plan_and_qp(config)(states, params))
        H, g, G, h = (np.asarray(a) for a in qp)
        refs = [reference_solve(H[i], g[i], G[i], h[i])[0] for i in range(n)]
        out.append((config, plans, G, h, refs, states))
    return out


def test_riccati_agrees_with_reference(agreement):
    """Measured (2 CPU cores): 512 states, max |z - z_ref| 2.9e-10 (1024 states: the same), all SOLVED."""
    total = infeasible = 0
    worst = 0.0
    for config, plans, G, h, refs, states in agreement:
        assert_plan_obeys_lip(plans, states, P64, config)
        z, status = np.asarray(plans.z), np.asarray(plans.status)
        for i, ref in enumerate(refs):
            total += 1
            if status[i] != Status.SOLVED:
                assert status[i] == Status.PRIMAL_INFEASIBLE and ref is None, (config, i, Status(int(status[i])).name)
                infeasible += 1
                continue
            assert ref is not None, (config, i)
            err = float(np.max(np.abs(z[i] - ref)))
            worst = max(worst, err)
            assert err <= 1e-6, (config, i, err)
            assert np.max(G[i] @ z[i] - h[i]) <= 1e-7
    print(f"\n[riccati agreement] {total} states, {infeasible} infeasible, max |z - z_ref| = {worst:.1e}")
    assert total == 128 * len(agreement) and infeasible <= total // 100, (total, infeasible)  # measured: none


def test_riccati_paper_size_agrees_with_reference():
    """At the paper's size (N = 150): riccati plans equal quadprog's (to 1e-7) on 6 random states,
    all SOLVED, every output finite."""
    config = fj.MPCConfig.paper()
    states = random_states(np.random.default_rng(22), P64, config, 6)
    ric = jax.jit(jax.vmap(lambda s: plan_unchecked(s, P64, _ric(config))))(states)
    assert np.all(np.asarray(ric.status) == Status.SOLVED)
    for i in range(6):
        ref, _ = reference_solve(*build_qp(index(states, i), P64, config)[:4])
        assert np.max(np.abs(np.asarray(ric.z[i]) - ref)) < 1e-7
    for leaf in jax.tree_util.tree_leaves(ric):
        assert np.all(np.isfinite(np.asarray(leaf)))


@pytest.mark.slow
def test_riccati_batch_with_infeasible_and_nan():
    """1024 herdt states, 5 % contradictory (traced) limits and 5 % NaN (half in the measured CoM,
    half in the weights, so in the stage costs): finite solver outputs, BAD_INPUT for NaN, never
    SOLVED for infeasible, SOLVED and unchanged for the rest. Contradictory step times
    (t_step_min > t_step_max, which the stage QP does not hold: its step durations are clipped in
    closed form) are PRIMAL_INFEASIBLE, as the dense backend reports them."""
    config = CONFIGS[0]
    assert config.timing == "variable"
    n = 1024
    rng = np.random.default_rng(98)
    states = random_states(rng, P64, config, n)
    kind = rng.permutation(np.repeat([0, 1, 2, 3], [n - 3 * (n // 20), n // 20, n // 20, n // 20]))
    nan = kind == 2
    in_com = nan & (np.cumsum(nan) % 2 == 0)
    states = states.replace(com=np.where(in_com[:, None], np.nan, states.com))
    weights = np.where((nan & ~in_com)[:, None], np.nan, np.broadcast_to(np.asarray(P64.weights), (n, 6)))
    params = batch_params(P64, n, lateral_min=np.where(kind == 1, 0.35, float(P64.lateral_min)), weights=weights,
                          t_step_min=np.where(kind == 3, 0.8, float(P64.t_step_min)),
                          t_step_max=np.where(kind == 3, 0.6, float(P64.t_step_max)))
    plans, _ = ric_plan_and_qp(config)(states, params)
    status = np.asarray(plans.status)
    assert np.all(status[kind == 3] == Status.PRIMAL_INFEASIBLE), np.bincount(status[kind == 3], minlength=4)
    dense = jax.jit(jax.vmap(lambda s, p: plan_unchecked(s, p, config)))  # the dense backend says the same
    pick = np.where(kind == 3)[0][:8]
    assert np.all(np.asarray(dense(index(states, pick), index(params, pick)).status) == Status.PRIMAL_INFEASIBLE)
    for name in ("z", "footholds"):
        assert np.all(np.isfinite(np.asarray(getattr(plans, name)))), name
    assert np.all(np.isfinite(np.asarray(plans.cop)[~nan | in_com]))
    assert np.all(status[nan] == Status.BAD_INPUT)
    bad = status[kind == 1]
    assert np.all(np.isin(bad, [Status.PRIMAL_INFEASIBLE, Status.MAX_ITERATIONS])), np.bincount(bad, minlength=4)
    assert np.mean(bad == Status.PRIMAL_INFEASIBLE) >= 0.9, np.bincount(bad, minlength=4)
    assert np.all(status[kind == 0] == Status.SOLVED), np.bincount(status[kind == 0], minlength=4)
    for leaf in jax.tree_util.tree_leaves(plans):
        assert np.all(np.isfinite(np.asarray(leaf)[~nan])), "non-finite output of a finite instance"
    single = jax.jit(lambda s, p: plan_unchecked(s, p, _ric(config)))
    for i in rng.choice(np.where(kind == 0)[0], 8, replace=False):
        ref = single(index(states, i), index(params, i))
        assert np.max(np.abs(np.asarray(ref.z) - np.asarray(plans.z[i]))) <= 1e-8
    print(f"\n[riccati batch {n}] statuses {np.bincount(status, minlength=4).tolist()}")


@pytest.mark.slow  # ~50 s each; the default run checks the same backward against the dense IPM (through lam and s)
@pytest.mark.parametrize("block", [1, 4], ids=["stages", "blocks4"])
def test_riccati_gradients_match_finite_differences(block):
    """jax.grad through a riccati plan vs central differences of the riccati plan (step 1e-6) on
    50+ problems with a stable active set, per parameter group (weights in log space, step_max,
    cop_margins, com, com_vel) relative 1e-4, as test_qp's dense test; the scalar includes the
    step durations. Measured (2-core CPU, the stage-wise backward): 56 problems, max 1.5e-6
    (weights). Slow; the default run compares the same backward with the dense IPM, whose gradients
    the default run checks against finite differences (test_riccati_gradients_through_lam_and_s).
    `blocks4`: the stages merged in blocks of 4 (`SolverConfig.block`, `stage_qp.blocked`), whose
    gradients pass through the merge by autodiff."""
    rng = np.random.default_rng(17)
    w_cop = jnp.asarray(rng.normal(size=(CONFIGS[0].N, 2)))
    w_feet = jnp.asarray(rng.normal(size=(CONFIGS[0].M, 2)))
    w_T = jnp.asarray([0.7, -1.3])  # the step durations (closed form outside the QP) too
    grads, fds, stables = [], [], []
    for config in CONFIGS[:1]:
        cfg = config.replace(solver=fj.SolverConfig(backend="riccati", block=block))
        rec = stage_qp.Recursion.of(cfg.solver)
        states = random_states(rng, P64, config, 56)

        def value(theta, state):
            s, p = _perturbed(theta, state, P64)
            plan = plan_unchecked(s, p, cfg)
            return jnp.sum(plan.cop * w_cop) + jnp.sum(plan.footholds * w_feet) + jnp.sum(plan.step_durations * w_T)

        def value_and_pattern(theta, state):
            s, p = _perturbed(theta, state, P64)
            with jax.default_matmul_precision("highest"):
                qp, _, Ts = stagewise.build(s, p, cfg)
                z, lam, sl, status = riccati.solve(qp, rec=rec)
                tr = stagewise.trajectory(qp, z, p.omega, cfg)
            val = jnp.sum(tr.cop * w_cop) + jnp.sum(tr.footholds * w_feet) + jnp.sum(jnp.asarray(Ts) * w_T)
            return val, lam > sl, jnp.any((lam < 1e-9) & (sl < 1e-9)), status

        eps = 1e-6
        steps = jnp.asarray(np.concatenate([eps * np.eye(_NTHETA), -eps * np.eye(_NTHETA)]))
        val0, grad = jax.jit(jax.vmap(jax.value_and_grad(value), in_axes=(None, 0)))(jnp.zeros(_NTHETA), states)
        vals, pattern, degenerate, status = jax.jit(
            jax.vmap(jax.vmap(value_and_pattern, in_axes=(0, None)), in_axes=(None, 0)))(steps, states)
        np.testing.assert_allclose(0.5 * (vals[:, 0] + vals[:, _NTHETA]), val0, rtol=1e-8, atol=1e-8)
        fds.append((np.asarray(vals[:, :_NTHETA]) - np.asarray(vals[:, _NTHETA:])) / (2 * eps))
        pattern = np.asarray(pattern)
        stables.append(np.all(pattern == pattern[:, :1], axis=(1, 2)) & ~np.any(np.asarray(degenerate), axis=1)
                       & np.all(np.asarray(status) == Status.SOLVED, axis=1))
        grads.append(np.asarray(grad))
    grad, fd, stable = (np.concatenate(a) for a in (grads, fds, stables))
    lines = check_gradient_groups(grad, fd, stable)
    print(f"\n[riccati gradients, block {block}] {stable.sum()} problems; " + "; ".join(lines))


@pytest.mark.slow
def test_riccati_closed_loop_equals_ipm():
    """The walking-push scenario (Herdt size, 8 s) with the riccati backend, cold and warm
    started, gives the dense IPM's trajectory."""
    from flexjax import scenarios
    from flexjax.closed_loop import simulate

    sc = scenarios.make("walk_push_variable")
    runs = {}
    for name, solver in [("ipm", sc.config.solver), ("riccati", RICCATI),
                         ("riccati warm", fj.SolverConfig(backend="riccati", warm_start=True))]:
        tr = simulate(sc.init, sc.params, sc.config.replace(solver=solver), sc.n_samples, sc.push)
        assert np.all(np.asarray(tr.status) == Status.SOLVED), name
        runs[name] = np.asarray(tr.com)
    assert np.max(np.abs(runs["riccati"] - runs["ipm"])) < 1e-8
    assert np.max(np.abs(runs["riccati warm"] - runs["ipm"])) < 1e-8


@pytest.mark.slow
@pytest.mark.parametrize("size,n", [("herdt", 64), ("paper", 8)])
def test_riccati_float32_plans_match_float64(size, n):
    """float32 riccati plans (states and params in float32, the stage QP built and solved in
    float32) agree with float64 riccati plans to 1e-4 relative (max |dz| / max |z|), all SOLVED.
    (Slow, ~100 s at the Herdt size on the 2-core machine; the default run checks float32 riccati
    solves against quadprog: test_riccati_float32_unbatched_solved_means_accurate.)

    Measured on 2 CPU cores: herdt median 3.1e-7, max 2.5e-6; paper median 9.0e-7, max 1.5e-6.
    Solver level (float64-built QPs rounded, 256 herdt / 96 paper states at the full random
    velocities): max 3.3e-5 / 1.7e-5.
    A polish that does not prefer its fixed point and refine each EQP fails this: measured, 25 of
    256 herdt states 1e-4 to 0.34 off, most of them reported SOLVED."""
    config = fj.MPCConfig.herdt() if size == "herdt" else fj.MPCConfig.paper()
    states = random_states(np.random.default_rng(31), P64, config, n)
    states = states.replace(com_vel=0.3 * states.com_vel)  # typical walking speeds, as test_qp's float32 test
    params = batch_params(P64, n)
    plans64, _ = ric_plan_and_qp(config)(states, params)
    plans32, _ = ric_plan_and_qp(config)(cast_tree(states, jnp.float32), cast_tree(params, jnp.float32))
    a, b = np.asarray(plans32.z, np.float64), np.asarray(plans64.z)
    rel = np.max(np.abs(a - b), axis=1) / np.max(np.abs(b), axis=1)
    print(f"\n[riccati float32 {size}] rel err of z: median {np.median(rel):.1e}, max {rel.max():.1e}; "
          f"statuses {np.bincount(np.asarray(plans32.status), minlength=4).tolist()}")
    assert plans32.z.dtype == jnp.float32
    assert np.all(np.asarray(plans64.status) == Status.SOLVED)
    assert np.all(np.asarray(plans32.status) == Status.SOLVED)
    assert rel.max() < 1e-4


def test_riccati_float32_unbatched_solved_means_accurate():
    """float32 solves one at a time (jit, no vmap) of the bench's 32 Herdt-size stage QPs (full
    random velocities, up to 0.8 m/s per axis; float64 QPs rounded to float32), against quadprog on
    the float64 QP, and seed 2's state 1: all 33 SOLVED, within 1e-4 (relative, max |dz| / max |z|).

    Seed 0's state 1 checks the retry: its first float32 attempt breaks down (the IPM's weights
    lam / s span ~1e17 when a Cholesky factor fails, which stops it at mu ~ 1e-4 with one row of the
    active set wrong; the polish's active-set steps then cycle) and ends MAX_ITERATIONS, 8.5e-2 off.
    `riccati.solve` solves such a float32 instance once more, warm-started from its best point
    (fresh slacks and multipliers): 1.5e-7 for this state (measured, 2-core CPU). Seed 2's state 1
    checks the cycle guard: without `polish`'s `break_cycles` it comes back as an accurate-looking
    wrong answer (SOLVED, 7.9e-2 off, a float32 KKT error of 1.0e-7), which the 1e-4 bound catches;
    with it 1.9e-6."""
    from flexjax import samples
    config = fj.MPCConfig.herdt()
    one = jax.jit(lambda qp: riccati.solve(qp)[::3])
    statuses, rels = [], []
    for seed, states in ((0, range(32)), (2, [1])):
        qps = samples.stage_qps(samples.random_states(np.random.default_rng(seed), P64, config, 32), P64, config)
        dense = [np.asarray(a) for a in jax.jit(jax.vmap(stage_qp.condense))(qps)]
        for i in states:
            z, status = one(cast_tree(index(qps, i), jnp.float32))
            ref = reference_solve(*(a[i] for a in dense))[0]
            assert z.dtype == jnp.float32 and np.all(np.isfinite(np.asarray(z)))
            statuses.append(int(status))
            rels.append(float(np.max(np.abs(np.asarray(z, np.float64) - ref)) / np.max(np.abs(ref))))
    print(f"\n[riccati float32 unbatched] statuses {np.bincount(statuses, minlength=4).tolist()}, "
          f"max rel err {max(rels):.1e} (seed 0 state 1: {rels[1]:.1e}, seed 2 state 1: {rels[32]:.1e})")
    assert statuses == [Status.SOLVED] * 33, statuses
    assert max(rels) < 1e-4, max(rels)


@pytest.mark.slow  # ~50 s
def test_riccati_gradients_of_a_batch_with_infeasible_and_nan():
    """jax.grad through a batch of 16 riccati plans: 10 good, 3 with contradictory (traced) limits,
    3 with NaN (in the CoM or the weights). The good instances' gradients are finite (two of them,
    the first and the last, equal their unbatched gradients), the infeasible ones' are zero (the solve is not SOLVED), and the NaN
    instances do not reach any other instance (their own gradient may be NaN: so is their loss)."""
    config = _ric(CONFIGS[0])
    n = 16
    rng = np.random.default_rng(98)
    states = random_states(rng, P64, config, n)
    kind = np.repeat([0, 1, 2], [10, 3, 3])
    nan_com = (kind == 2) & (np.arange(n) % 2 == 0)
    states = states.replace(com=np.where(nan_com[:, None], np.nan, states.com))
    weights = np.where(((kind == 2) & ~nan_com)[:, None], np.nan, np.broadcast_to(np.asarray(P64.weights), (n, 6)))
    params = batch_params(P64, n, lateral_min=np.where(kind == 1, 0.35, float(P64.lateral_min)), weights=weights)
    w_cop, w_feet = rng.standard_normal((n, config.N, 2)), rng.standard_normal((n, config.M, 2))

    def value(theta, s, p, wc, wf):
        plan = plan_unchecked(*_perturbed(theta, s, p), config)
        return jnp.sum(plan.cop * wc) + jnp.sum(plan.footholds * wf), plan.status

    grad = jax.grad(value, has_aux=True)
    g, status = jax.jit(jax.vmap(grad))(jnp.zeros((n, _NTHETA)), states, params, w_cop, w_feet)
    g, status = np.asarray(g), np.asarray(status)
    assert np.all(status[kind == 0] == Status.SOLVED) and np.all(status[kind == 2] == Status.BAD_INPUT), status
    assert not np.any(status[kind == 1] == Status.SOLVED), status
    assert np.all(np.isfinite(g[kind != 2]))
    assert np.all(g[kind == 1] == 0.0)
    assert np.all(np.max(np.abs(g[kind == 0]), axis=1) > 1.0)
    single = jax.jit(grad)
    for i in (0, 9):
        gi, _ = single(jnp.zeros(_NTHETA), index(states, i), index(params, i), w_cop[i], w_feet[i])
        assert np.max(np.abs(np.asarray(gi) - g[i])) <= 1e-9 * np.max(np.abs(g[i]))


def _scalar_of(solve, qp, cz, cl, cs):
    z, lam, s = solve(qp)[:3]
    return jnp.dot(cz, z) + jnp.dot(cl, lam) + jnp.dot(cs, s)


def _dense_zls(qp):
    sol = fj.qp.solve_qp(*stage_qp.condense(qp), fj.SolverConfig(backend="ipm", iterations=100))
    return sol.z, sol.lam, sol.s


@jax.jit
def _grads_new_and_dense(qp, cz, cl, cs):
    """jax.grad in the StageQP of c_z.z + c_lam.lam + c_s.s through `solve_stage_qp`, and the same
    through the dense IPM on `condense(qp)` (the same QP, lam and s in the same layout; its implicit
    gradients are checked against finite differences in test_qp)."""
    return tuple(jax.grad(lambda q: _scalar_of(f, q, cz, cl, cs))(qp) for f in (stage_solve.solve_stage_qp, _dense_zls))


@jax.jit
def _grad_and_status(qp, cz):
    """jax.grad in the StageQP of c_z.z through `solve_stage_qp`, and that solve's status."""
    def value(q):
        z, _, _, status = stage_solve.solve_stage_qp(q)
        return jnp.dot(cz, z), status
    return jax.grad(value, has_aux=True)(qp)


def _rel_tree(a, b):
    """max |a - b| / max |b| over every leaf of two StageQP cotangents (Q, R, Hf symmetrised: only
    their symmetric part is a derivative, the stage QP being symmetric in them)."""
    sym = lambda t: dataclasses.replace(t, Q=0.5 * (t.Q + t.Q.T), R=0.5 * (t.R + t.R.T), Hf=0.5 * (t.Hf + t.Hf.T))
    fa, fb = (np.concatenate([np.ravel(np.asarray(x)) for x in jax.tree_util.tree_leaves(sym(t))]) for t in (a, b))
    return float(np.max(np.abs(fa - fb)) / np.max(np.abs(fb)))


def test_riccati_gradients_through_lam_and_s():
    """Cotangents on the multipliers and slacks (not only z; `flexjax.plan` passes z alone): the
    StageQP gradient of c_z.z + c_lam.lam + c_s.s through `solve_stage_qp` against the dense IPM's on
    the condensed QP, 8 Herdt-size stage QPs (hull form), all SOLVED. Measured: within 3.1e-12 relative
    (2-core CPU)."""
    rng = np.random.default_rng(12)
    worst = 0.0
    for config in (fj.MPCConfig.herdt(ds_form="hull"),):
        states = random_states(rng, P64, config, 8)
        for i in range(8):
            qp, _, _ = _build(index(states, i), P64, config)
            z, lam, s, status = jax.jit(riccati.solve)(qp)
            assert int(status) == Status.SOLVED
            assert 0 < int(np.sum(np.asarray(lam) > np.asarray(s)))  # some rows active
            cz, cl, cs = (jnp.asarray(rng.standard_normal(a.shape)) for a in (z, lam, s))
            worst = max(worst, _rel_tree(*_grads_new_and_dense(qp, cz, cl, cs)))
    print(f"\n[riccati gradients through z, lam, s] max rel vs dense {worst:.1e}")
    assert worst < 1e-7, worst


def test_riccati_gradient_passes_a_downstream_nan_cotangent_on():
    """The stage-wise implicit VJP, as the dense one: a NaN cotangent of z from the caller's side gives
    NaN in every StageQP leaf (not the zeros of a failed solve), a finite one finite gradients."""
    config = fj.MPCConfig.herdt(ds_form="hull")
    qp, _, _ = _build(index(random_states(np.random.default_rng(13), P64, config, 1), 0), P64, config)
    for wrap, nan in ((lambda z: z, False), (nan_cotangent, True)):
        ct = jax.jit(jax.grad(lambda q: jnp.sum(wrap(stage_solve.solve_stage_qp(q)[0]))))(qp)
        for leaf in jax.tree_util.tree_leaves(ct):
            leaf = np.asarray(leaf)
            assert np.all(np.isnan(leaf)) if nan else np.all(np.isfinite(leaf)), leaf


def test_riccati_gradient_with_an_active_pure_state_row():
    """A stage row with no input coefficient (D_j = 0: the CoM x at mid-horizon bounded above, 2 mm
    below where the plan puts it), active at the solution: the stage-wise EQP can meet it only in
    the least-squares sense, so the adjoint's residual exceeds stage_solve.ADJOINT_TOL and the backward
    pass takes the dense cotangents. The gradient then equals the dense IPM's (measured 1.6e-10 and
    1.0e-9 on the SOLVED ones of 4 such QPs; without the fallback it is 8-30 % off). Instances not
    SOLVED get zero gradients."""
    rng = np.random.default_rng(1)
    config = fj.MPCConfig.herdt()
    states = random_states(np.random.default_rng(5), P64, config, 4)
    solved = 0
    for i in range(4):
        qp, _, _ = _build(index(states, i), P64, config)
        N, nx, _, _, k, _ = qp.dims
        z = jax.jit(riccati.solve)(qp)[0]
        x = np.asarray(stage_qp.rollout(qp, *stage_qp.split_z(qp, z)))
        j = N // 2
        c = next(c for c in range(k) if not np.any(np.asarray(qp.C[j, c])) and not np.any(np.asarray(qp.D[j, c])))
        qp = dataclasses.replace(qp, C=qp.C.at[j, c, 0].set(1.0), hi=qp.hi.at[j, c].set(x[j, 0] - 2e-3),
                                 lo=qp.lo.at[j, c].set(x[j, 0] - 10.0))
        _, lam, s, status = jax.jit(riccati.solve)(qp)
        assert float(lam[j * k + c]) > float(s[j * k + c])  # the row is active
        cz = jnp.asarray(rng.standard_normal(qp.n_var))
        _, ref = _grads_new_and_dense(qp, cz, jnp.zeros_like(lam), jnp.zeros_like(s))
        # the status of the very solve the gradient went through (this QP is fragile: another
        # compiled program of the same solve may round it to another status)
        g, status = _grad_and_status(qp, cz)
        if int(status) != Status.SOLVED:
            assert all(np.all(np.asarray(a) == 0.0) for a in jax.tree_util.tree_leaves(g))
            continue
        solved += 1
        assert _rel_tree(g, ref) < 1e-6, (i, _rel_tree(g, ref))
    assert solved >= 1


@pytest.mark.slow  # ~30 s each; the default run checks the float32 plans and the float64 gradients
@pytest.mark.parametrize("block", [1, 4], ids=["stages", "blocks4"])
def test_riccati_float32_gradients_match_float64(block):
    """jax.grad of a scalar of float32 riccati plans (CoPs, footholds; states, params and the stage
    QP in float32) against the float64 gradient, which test_riccati_gradients_match_finite_differences
    checks against central differences: 24 states at typical speeds (the midpoint form, recover_one,
    fixed timing), all SOLVED in both.

    Per group (relative to the group's largest derivative, floored at 1 % of the whole gradient's,
    as check_gradient_groups): weights, step limits and CoP margins within 5e-4, the initial CoM
    state within 5e-3, the whole gradient within 1e-3 of its largest entry. Measured (2-core CPU):
    weights 1.7e-5, step_max 1.3e-7, cop_margins 5.0e-6, com 5.1e-4, com_vel 1.3e-4, whole 1.3e-4.
    The bounds catch a backward pass that condenses the QP and solves the dense KKT system by LU
    (weights 8.7e-2), and one that takes d/dx0 from the residual's vjp, a sum through the
    open-loop LIP (com 4.6e-2, com_vel 1.5e-2), instead of the adjoint EQP's Riccati costate
    (`stage_solve._solve_bwd`). In blocks of 4 (slow run) the float32 forward solution is cruder (z
    within 5.8e-5 of float64, against 1.7e-6 in stages), and the bounds of weights, step limits and
    margins are 1e-3 (measured: weights 5.3e-4 on one state); the float32 adjoint runs on the stage
    QP, and one run on the blocked QP instead (com 1.1e-1, cop_margins 2.7e-2) fails them."""
    config = _ric(CONFIGS[1])
    config = config.replace(solver=dataclasses.replace(config.solver, block=block))
    rng = np.random.default_rng(3)
    n = 24
    states = random_states(rng, P64, config, n)
    states = states.replace(com_vel=0.3 * states.com_vel)
    params = batch_params(P64, n)
    w_cop, w_feet = rng.standard_normal((n, config.N, 2)), rng.standard_normal((n, config.M, 2))

    def value(theta, s, p, wc, wf):
        plan = plan_unchecked(*_perturbed(theta, s, p), config)
        return jnp.sum(plan.cop * wc) + jnp.sum(plan.footholds * wf), plan.status

    grad = jax.jit(jax.vmap(jax.grad(value, has_aux=True)))
    out = {}
    for dt in (jnp.float64, jnp.float32):
        args = cast_tree((jnp.zeros((n, _NTHETA)), states, params, w_cop, w_feet), dt)
        g, status = grad(*args)
        assert g.dtype == dt
        out[dt] = np.asarray(g, np.float64), np.asarray(status)
    (g64, s64), (g32, s32) = out[jnp.float64], out[jnp.float32]
    assert np.all(s64 == Status.SOLVED) and np.all(s32 == Status.SOLVED), (s64, s32)
    lines = []
    for name, sl in _GROUPS.items():
        rel = group_errors(g32, g64, sl)
        lines.append(f"{name} {rel.max():.1e} (median {np.median(rel):.1e})")
        bound = 5e-3 if name in ("com", "com_vel") else 5e-4 * block ** 0.5  # blocks: a cruder float32 forward
        assert rel.max() <= bound, (name, int(np.argmax(rel)), rel.max())
    rel = group_errors(g32, g64, slice(None))  # the whole gradient, relative to its largest entry
    print(f"\n[riccati float32 gradients] " + ", ".join(lines) + f"; whole {rel.max():.1e}")
    assert rel.max() <= 1e-3, (int(np.argmax(rel)), rel.max())


def test_solve_refuses_a_misshapen_init():
    """A warm start of the wrong shape is refused with the expected shape, before any tracing."""
    config = fj.MPCConfig.herdt()
    state = fj.initial_state(P64, config)
    qp, _, _ = stagewise.build(state, P64, config)
    with pytest.raises(ValueError, match=rf"init must have shape \({qp.n_var},\)"):
        riccati.solve(qp, init=jnp.zeros(qp.n_var + 1))


def test_solve_qp_refuses_riccati():
    with pytest.raises(ValueError, match="stage-wise"):
        fj.qp.solve_qp(jnp.eye(2), jnp.zeros(2), jnp.zeros((1, 2)), jnp.ones(1), RICCATI)
