"""flexjax.qp.stage_qp.Recursion (SolverConfig.unroll, SolverConfig.block):
how the stage recursions run changes, what they compute does not; stages merged into blocks
(`stage_qp.blocked`) are the same QP. (Its own module so that the test runner can schedule it beside
test_riccati.)"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flexjax as fj
from flexjax.config import validate_params
from flexjax.mpc import plan_unchecked
from flexjax.qp.status import Status

from flexjax.mpc import build_qp
from flexjax.qp import stage_qp
from flexjax.qp.stage_qp import Recursion
from flexjax.sweep import SweepSpec

from conftest import cast_tree, index, random_states, reference_solve
from test_qp import P64

CONFIG = fj.MPCConfig.herdt()


@functools.lru_cache(maxsize=None)
def _states(n):
    return random_states(np.random.default_rng(5), P64, CONFIG, n)


def _plans(solver, n, dtype=jnp.float64, states=None):
    cfg = CONFIG.replace(solver=fj.SolverConfig(backend="riccati", **solver))
    params = P64.astype(dtype)
    return jax.jit(jax.vmap(lambda s: plan_unchecked(s, params, cfg)))(cast_tree(_states(n) if states is None else states, dtype))


@functools.lru_cache(maxsize=None)
def _sequential(n):
    p = _plans({}, n)
    assert np.all(np.asarray(p.status) == Status.SOLVED)
    return np.asarray(p.z)


@pytest.mark.slow
def test_unrolled_recursions_give_the_same_plans():
    """unroll 7 (does not divide N = 16; slow: lax.scan's own unrolling, ~22 s of compiling) gives the
    sequential plans to rounding at the Herdt size (8 states), float64."""
    p = _plans(dict(unroll=7), 8)
    assert np.all(np.asarray(p.status) == Status.SOLVED)
    np.testing.assert_allclose(np.asarray(p.z), _sequential(8), rtol=0, atol=1e-10)


def test_recursion_settings_are_validated():
    for bad in (0, -2, 2.0, True):
        with pytest.raises(fj.ConfigError, match="block"):
            fj.SolverConfig(backend="riccati", block=bad)
    for backend in ("ipm", "osqp"):  # settings no other backend has: an error, not ignored
        for setting in ({"block": 2}, {"unroll": 2}):
            with pytest.raises(fj.ConfigError, match=f"{next(iter(setting))} applies to the riccati backend only"):
                fj.SolverConfig(backend=backend, **setting)
    with pytest.raises(fj.ConfigError, match="must divide the horizon N = 16"):
        fj.MPCConfig.herdt(solver=fj.SolverConfig(backend="riccati", block=5))
    # float32 blocks spanning omega * block * T > 1.26 (Herdt size: 8 stages, 2.5) are refused before any
    # compilation (measured up to 1.7e-2 off, every solve SOLVED); 4 stages (1.25) and float64 are not
    p32 = fj.Params().astype(jnp.float32)
    for block, refused in ((8, True), (4, False)):
        cfg = fj.MPCConfig.herdt(solver=fj.SolverConfig(backend="riccati", block=block))
        if refused:
            with pytest.raises(fj.ConfigError, match="use a block of at most 4, or float64"):
                validate_params(p32, cfg)
        else:
            validate_params(p32, cfg)
        validate_params(fj.Params(), cfg)
    with pytest.raises(ValueError, match="divides the 16 stages"):
        stage_qp.blocked(_stage_qp(CONFIG), 3)
    with pytest.raises(fj.ConfigError, match="must divide the horizon N = 150"):
        SweepSpec(size="paper", backend="riccati", block=4)
    for setting in ({"block": 2}, {"unroll": 10}):
        with pytest.raises(fj.ConfigError, match="riccati backend only"):
            SweepSpec(**setting)
    assert SweepSpec(backend="riccati", block=2).key() != SweepSpec(backend="riccati").key()
    assert Recursion.of(fj.SolverConfig(backend="riccati", block=4)).block == 4
    with pytest.raises(fj.ConfigError, match="unroll"):
        fj.SolverConfig(backend="riccati", unroll=0)
    # "auto" (the default) chooses by the horizon: the dense interior point for the Herdt and fine
    # sizes, the stage-wise form in blocks of 10 for the paper's; a block given with it overrides that
    assert fj.SolverConfig().backend == "auto"
    assert fj.MPCConfig.herdt().solver == fj.SolverConfig(backend="ipm", block=1)
    assert fj.MPCConfig.fine().solver.backend == "ipm"
    assert fj.MPCConfig.paper().solver == fj.SolverConfig(backend="riccati", block=10)
    assert fj.MPCConfig.paper(solver=fj.SolverConfig(block=5)).solver.block == 5
    assert SweepSpec(size="paper").key() == SweepSpec(size="paper", backend="riccati", block=10).key()
    assert SweepSpec().key() == SweepSpec(backend="ipm", block=1).key()
    with pytest.raises(fj.ConfigError, match="unroll"):
        fj.SolverConfig(backend="riccati", unroll=2.0)


def _stage_qp(config, seed=11):
    """One random stage QP (`flexjax.samples.stage_qps`)."""
    from flexjax.samples import stage_qps

    qps = stage_qps(random_states(np.random.default_rng(seed), P64, config, 1), P64, config)
    return index(jax.tree_util.tree_map(jnp.asarray, qps), 0)


@pytest.mark.parametrize("size,blocks", [("herdt", (2, 4, 8, 16)), ("paper", (10,))], ids=["herdt", "paper"])
def test_blocked_is_the_same_qp(size, blocks):
    """`stage_qp.blocked` merges stages, not the problem: the condensed form (`stage_qp.condense`: the
    QP in z with its Hessian, gradient and rows, no solver involved) of the blocked QP equals the
    original's to rounding: blocks of 2, 4, 8 and 16 stages at the Herdt size (16: one block, full
    condensing), of 10 at the paper's."""
    cfg = CONFIG if size == "herdt" else fj.MPCConfig.paper()
    qp = _stage_qp(cfg, seed=3)
    ref = stage_qp.condense(qp)
    for b in blocks:
        bq = stage_qp.blocked(qp, b)
        assert bq.dims[0] == cfg.N // b and bq.dims[2] == 2 * b and bq.dims[4] == 4 * b
        for name, a, c in zip("HgGh", ref, stage_qp.condense(bq)):
            a, c = np.asarray(a), np.asarray(c)
            assert np.max(np.abs(a - c)) <= 1e-12 * (1 + np.max(np.abs(a))), (b, name, np.max(np.abs(a - c)))


def test_blocked_plans_agree_with_reference():
    """Plans with the stages merged in blocks of 4 (SolverConfig.block) on 512 random Herdt-size
    states against quadprog on build_qp's QP (1e-8), all SOLVED. With the Riccati recursion's P
    formed through the explicit inverse of the block input Hessian the IPM breaks down on 7 of these
    states (MAX_ITERATIONS; P indefinite at row weights ~1e13; 2 in blocks of 2), which this catches;
    the square-root form solves all (measured: 1.3e-10 from quadprog in blocks of 2 and 4, 7e-12
    and 3e-12 from the stage-wise plans)."""
    n = 512
    states = random_states(np.random.default_rng(1), P64, CONFIG, n)
    qps = jax.jit(jax.vmap(lambda s: build_qp(s, P64, CONFIG)[:4]))(states)
    refs = [reference_solve(*(np.asarray(a[i]) for a in qps))[0] for i in range(n)]
    assert all(r is not None for r in refs)
    p = _plans(dict(block=4), n, states=states)
    assert np.all(np.asarray(p.status) == Status.SOLVED), np.bincount(np.asarray(p.status), minlength=4)
    err = np.max(np.abs(np.asarray(p.z) - np.stack(refs)))
    print(f"\n[block 4] {n} states: max |z - z_ref| {err:.1e}")
    assert err <= 1e-8


@pytest.mark.slow
def test_blocked_paper_size_plans_agree_with_reference():
    """The paper's size (N = 150) in blocks of 10 and 15: plans equal quadprog's (1e-7) on 6 random
    states, all SOLVED."""
    cfg = fj.MPCConfig.paper()
    states = random_states(np.random.default_rng(22), P64, cfg, 6)
    refs = [reference_solve(*build_qp(index(states, i), P64, cfg)[:4])[0] for i in range(6)]
    for b in (10, 15):
        c = cfg.replace(solver=fj.SolverConfig(backend="riccati", block=b))
        p = jax.jit(jax.vmap(lambda s: plan_unchecked(s, P64, c)))(states)
        assert np.all(np.asarray(p.status) == Status.SOLVED)
        assert max(np.max(np.abs(np.asarray(p.z[i]) - refs[i])) for i in range(6)) < 1e-7


def test_blocked_gradients_equal_the_stagewise_ones():
    """jax.grad of a scalar of the plan (CoPs, footholds, step durations) in the weights, limits and
    initial state, with the stages in blocks of 4 (the backward runs on the blocked QP and autodiff
    pulls it back through `stage_qp.blocked`) equals the stage-wise gradient (checked against finite
    differences: test_riccati) to 1e-7 relative, on 16 Herdt-size states. The finite-difference
    check of the blocked gradients themselves: the slow `test_riccati_gradients_match_finite_differences[blocks4]`."""
    from test_qp import _NTHETA, _perturbed

    rng = np.random.default_rng(8)
    w_cop, w_feet = jnp.asarray(rng.normal(size=(CONFIG.N, 2))), jnp.asarray(rng.normal(size=(CONFIG.M, 2)))
    states = _states(16)

    def grads(solver):
        cfg = CONFIG.replace(solver=fj.SolverConfig(backend="riccati", **solver))

        def value(theta, state):
            s, p = _perturbed(theta, state, P64)
            plan = plan_unchecked(s, p, cfg)
            return jnp.sum(plan.cop * w_cop) + jnp.sum(plan.footholds * w_feet) + jnp.sum(plan.step_durations)

        return np.asarray(jax.jit(jax.vmap(jax.grad(value), in_axes=(None, 0)))(jnp.zeros(_NTHETA), states))

    g1, g4 = grads({}), grads(dict(block=4))
    assert np.all(np.isfinite(g4)) and np.max(np.abs(g1)) > 0
    rel = np.max(np.abs(g4 - g1), axis=1) / np.max(np.abs(g1), axis=1)
    print(f"\n[block 4 gradients] max relative difference {rel.max():.1e}")
    assert rel.max() <= 1e-7
