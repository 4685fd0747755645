"""QP solver tests: agreement with CPU reference solvers on random gait states, infeasibility and
NaN handling in batches, implicit gradients against finite differences, float32, jit(vmap), and
the jaxopt OSQP backend.

Numbers measured on a 2-core CPU are quoted in the comments; run with `-s` to see the summaries.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import flexjax as fj
from flexjax.mpc import plan_unchecked, build_qp, qp_layout
from flexjax.qp import ipm, osqp, solve_qp
from flexjax.qp.status import Status

from conftest import assert_plan_obeys_lip, cast_tree, index, nan_cotangent, random_states, reference_solve

P64 = fj.Params().astype(jnp.float64)

# Every paper ds_form, objective and timing appears; the rotated form (the hardest QP) twice. The "hull"
# form (not the paper's): test_hull_form_agrees_with_reference.
CONFIGS = [
    fj.MPCConfig.herdt(ds_form="rotated", objective="walk", timing="variable"),
    fj.MPCConfig.herdt(ds_form="midpoint", objective="recover_one", timing="fixed"),
    fj.MPCConfig.herdt(ds_form="coincide", objective="recover_multi", timing="variable"),
    fj.MPCConfig.herdt(ds_form="rotated", objective="recover_multi", timing="fixed"),
]
# The first config runs 1024 states (this is also the jit(vmap(plan)) float64 run), the others 128.
N_STATES = [1024, 128, 128, 128]


def batch_params(params: fj.Params, n: int, **override) -> fj.Params:
    """`params` with every leaf broadcast to a leading batch axis of size n (then overrides)."""
    p = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(jnp.asarray(a), (n,) + jnp.shape(a)), params)
    return p.replace(**{k: jnp.asarray(v) for k, v in override.items()})


@functools.lru_cache(maxsize=None)
def plan_and_qp(config: fj.MPCConfig):
    """jit(vmap) of (plan, (H, g, G, h)) over states and params (one compilation per config)."""

    def one(state, params):
        return plan_unchecked(state, params, config), build_qp(state, params, config)[:4]

    return jax.jit(jax.vmap(one))


def v_ref_batch(rng, n):
    return np.stack([rng.uniform(-0.3, 0.6, n), rng.uniform(-0.2, 0.2, n)], axis=-1)


# --------------------------------------------------------------------------------------------
# Agreement with the CPU reference on random states
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def agreement():
    """Plans of 1408 random states over CONFIGS, their QPs and the reference solutions."""
    rng = np.random.default_rng(1234)
    out = []
    for config, n in zip(CONFIGS, N_STATES):
        states = random_states(rng, P64, config, n)
        params = batch_params(P64, n, v_ref=v_ref_batch(rng, n))
        plans, qp = jax.block_until_ready(plan_and_qp(config)(states, params))
        H, g, G, h = (np.asarray(a) for a in qp)
        refs = [reference_solve(H[i], g[i], G[i], h[i])[0] for i in range(n)]
        out.append((config, states, plans, H, g, G, h, refs))
    return out


def test_plan_agrees_with_reference(agreement):
    total = infeasible = 0
    worst_err = worst_viol = 0.0
    for config, states, plans, H, g, G, h, refs in agreement:
        z = np.asarray(plans.z)
        status = np.asarray(plans.status)
        for i, ref in enumerate(refs):
            total += 1
            if status[i] != Status.SOLVED:
                # Only a genuinely infeasible QP may come back unsolved.
                assert status[i] == Status.PRIMAL_INFEASIBLE, (config, i, Status(int(status[i])).name)
                assert ref is None, (config, i, "reference solved a QP reported infeasible")
                infeasible += 1
                continue
            assert ref is not None, (config, i, "reference failed on a QP the IPM solved")
            err = np.max(np.abs(z[i] - ref))
            viol = np.max(G[i] @ z[i] - h[i])
            worst_err, worst_viol = max(worst_err, err), max(worst_viol, viol)
            assert err <= 1e-6, (config, i, err)
            assert viol <= 1e-7, (config, i, viol)
    print(f"\n[agreement] {total} random states, {infeasible} infeasible, "
          f"max |z - z_ref| = {worst_err:.2e}, max(Gz - h) = {worst_viol:.2e}")
    assert total >= 500
    # the random states are legal: a few may be infeasible (measured: none), not a class of them
    assert infeasible <= total // 100, infeasible


@pytest.mark.parametrize("backend", ["ipm", "riccati"])
def test_hull_form_agrees_with_reference(backend):
    """ds_form="hull" (the feet's convex hull in double support; `constraints.coupled_geometry`):
    plans of both backends (the riccati one from the stage-wise builder, an independent path)
    against quadprog on build_qp's QP, 16 random states in each of two configurations. Measured
    (2-core CPU): all SOLVED, max |z - z_ref| 2.1e-11 (ipm) and 2.0e-11 (riccati)."""
    rng = np.random.default_rng(31)
    worst = 0.0
    for cfg in (fj.MPCConfig.herdt(ds_form="hull", objective="walk", timing="variable"),
                fj.MPCConfig.herdt(ds_form="hull", objective="recover_one", timing="fixed")):
        cfg = cfg.replace(solver=fj.SolverConfig(backend=backend))
        n = 16
        states, params = random_states(rng, P64, cfg, n), batch_params(P64, n)
        plans, qp = plan_and_qp(cfg)(states, params)
        H, g, G, h = (np.asarray(a) for a in qp)
        assert np.all(np.asarray(plans.status) == Status.SOLVED)
        for i in range(n):
            ref = reference_solve(H[i], g[i], G[i], h[i])[0]
            z = np.asarray(plans.z[i])
            worst = max(worst, float(np.max(np.abs(z - ref))))
            assert np.max(np.abs(z - ref)) <= 1e-6 * max(1.0, np.max(np.abs(ref))), (cfg, i)
            assert np.max(G[i] @ z - h[i]) <= 1e-7, (cfg, i)
    print(f"\n[hull, {backend}] max |z - z_ref| = {worst:.1e}")


def test_plan_obeys_the_lip(agreement):
    """Plan.com, com_vel and com_acc are the LIP's response to Plan.cop (relative to ~1 m: 1e-9)."""
    for config, states, plans, *_ in agreement[:2]:
        assert_plan_obeys_lip(plans, states, P64, config)


def test_plan_vmap_float64_1024(agreement):
    """jit(vmap(plan)) over 1024 states in float64 (the first agreement batch)."""
    config, states, plans = agreement[0][:3]
    assert plans.z.shape == (1024, config.n_var) and plans.z.dtype == jnp.float64
    assert plans.cop.shape == (1024, config.N, 2)
    for leaf in jax.tree_util.tree_leaves(plans):
        assert np.all(np.isfinite(np.asarray(leaf)))


# --------------------------------------------------------------------------------------------
# Infeasible and non-finite instances
# --------------------------------------------------------------------------------------------


def _infeasible_params():
    """Contradictory limits that validate_params rejects when concrete."""
    return {
        "lateral_min > step_max[1]": P64.replace(lateral_min=jnp.asarray(0.35)),
        "empty CoP box": P64.replace(cop_margins=jnp.asarray([-0.06, -0.06, 0.04, 0.04])),
    }


@pytest.mark.parametrize("case", list(_infeasible_params()))
def test_contradictory_limits_rejected_when_concrete(case):
    config = CONFIGS[0]
    state = fj.initial_state(P64, config, com_vel=(0.2, 0.0))
    with pytest.raises(fj.ParamsError):
        fj.plan(state, _infeasible_params()[case], config)


@pytest.mark.parametrize("backend", ["ipm", "osqp"])
def test_infeasible_traced_params(backend):
    """Traced params bypass validation: the solve reports PRIMAL_INFEASIBLE, outputs stay finite."""
    config = CONFIGS[0].replace(solver=fj.SolverConfig(backend=backend, tol=1e-9 if backend == "ipm" else 1e-5))
    state = fj.initial_state(P64, config, com_vel=(0.2, 0.0))
    cases = list(_infeasible_params().values()) + [P64]  # the last one is feasible
    params = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *cases)
    plans = jax.jit(jax.vmap(lambda p: plan_unchecked(state, p, config)))(params)
    assert np.asarray(plans.status).tolist() == [Status.PRIMAL_INFEASIBLE] * (len(cases) - 1) + [Status.SOLVED]
    for leaf in jax.tree_util.tree_leaves(plans):
        assert np.all(np.isfinite(np.asarray(leaf)))


@pytest.mark.parametrize("n", [1024, pytest.param(4096, marks=pytest.mark.slow)])
def test_batch_with_infeasible_and_nan(n):
    """A herdt batch with 5 % contradictory limits (traced) and 5 % NaN in the measured CoM.

    All solver outputs (z, footholds, step durations, CoP) are finite; the trajectory of a NaN
    state (Plan.com, com_vel, com_acc: affine in the measured state) is NaN by construction.
    n = 1024 reuses the compilation of the agreement test; 4096 (slow) takes ~40 s on 2 CPU cores.
    """
    config = CONFIGS[0]
    rng = np.random.default_rng(99)
    states = random_states(rng, P64, config, n)
    kind = rng.permutation(np.repeat([0, 1, 2], [n - 2 * (n // 20), n // 20, n // 20]))  # 0 good, 1 infeasible, 2 NaN
    lateral_min = np.where(kind == 1, 0.35, float(P64.lateral_min))
    com = np.where((kind == 2)[:, None], np.nan, states.com)
    states = states.replace(com=com)
    params = batch_params(P64, n, lateral_min=lateral_min)
    plans, _ = plan_and_qp(config)(states, params)
    status = np.asarray(plans.status)
    for name in ("z", "cop", "footholds", "step_durations", "step_duration"):
        assert np.all(np.isfinite(np.asarray(getattr(plans, name)))), name
    for leaf in jax.tree_util.tree_leaves(plans):
        assert np.all(np.isfinite(np.asarray(leaf)[kind != 2])), "non-finite output of a finite instance"
    assert np.all(status[kind == 2] == Status.BAD_INPUT)
    # Infeasible: never SOLVED. The IPM's Farkas test certifies most; on 4 of 204 in the 4096 batch
    # the certificate misses its thresholds and the status is MAX_ITERATIONS.
    bad = status[kind == 1]
    assert np.all(np.isin(bad, [Status.PRIMAL_INFEASIBLE, Status.MAX_ITERATIONS])), np.bincount(bad, minlength=4)
    assert np.mean(bad == Status.PRIMAL_INFEASIBLE) >= 0.9, np.bincount(bad, minlength=4)
    assert np.all(status[kind == 0] == Status.SOLVED), np.bincount(status[kind == 0], minlength=4)
    # The good instances do not feel the bad ones: compare a sample with unbatched solves.
    single = jax.jit(lambda s, p: plan_unchecked(s, p, config))
    worst = 0.0
    for i in rng.choice(np.where(kind == 0)[0], 16, replace=False):
        ref = single(index(states, i), index(params, i))
        assert int(ref.status) == Status.SOLVED
        worst = max(worst, float(np.max(np.abs(np.asarray(ref.z) - np.asarray(plans.z[i])))))
    print(f"\n[batch {n}] statuses {np.bincount(status, minlength=4).tolist()} (infeasible ones: "
          f"{np.bincount(bad, minlength=4).tolist()}), "
          f"max |z_batched - z_single| = {worst:.1e}")
    assert worst <= 1e-8


@pytest.mark.parametrize("backend", ["ipm", "osqp"])
def test_solver_contract_nan_input(backend):
    """NaN anywhere in the QP data: finite outputs, status BAD_INPUT, under jit and vmap."""
    solve = {"ipm": ipm.solve, "osqp": osqp.solve}[backend]
    rng = np.random.default_rng(3)
    n, m = 6, 10
    A = rng.normal(size=(n, n))
    H = A @ A.T + np.eye(n)
    g, G, h = rng.normal(size=n), rng.normal(size=(m, n)), rng.uniform(0.5, 1.0, m)
    batch = [np.stack([x] * 4) for x in (H, g, G, h)]
    batch[0][1, 0, 0] = np.nan
    batch[1][2, 3] = np.inf
    batch[3][3, 0] = np.nan
    z, lam, s, status = jax.jit(jax.vmap(functools.partial(solve, iterations=40, tol=1e-6)))(*batch)
    assert status.dtype == jnp.int32
    assert np.asarray(status).tolist() == [Status.SOLVED] + [Status.BAD_INPUT] * 3
    for a in (z, lam, s):
        assert np.all(np.isfinite(np.asarray(a)))
    ref, _ = reference_solve(H, g, G, h)
    assert np.max(np.abs(np.asarray(z[0]) - ref)) < 1e-6


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["ipm", "osqp"])
def test_structured_rows_solve_the_same_qp(backend):
    """build_qp's G has the layout qp_layout(config) (rows [A; -A], x / y / coupled row blocks);
    solving with it gives the dense solve's answer, and a G without it is reported BAD_INPUT."""
    from flexjax.mpc import qp_layout
    from flexjax.qp import Layout

    cfg = fj.SolverConfig(backend=backend, tol=1e-9 if backend == "ipm" else 1e-5)
    rng = np.random.default_rng(11)
    solve = lambda layout: jax.jit(jax.vmap(lambda *a: solve_qp(*a, cfg, layout=layout)))
    for config in (CONFIGS[0], CONFIGS[1]):  # rotated (coupled rows) and midpoint (x and y only)
        states = random_states(rng, P64, config, 8)
        H, g, G, h = jax.vmap(lambda s: build_qp(s, P64, config)[:4])(states)
        k = G.shape[1] // 2
        assert np.array_equal(np.asarray(G[:, k:]), -np.asarray(G[:, :k]))
        layout = qp_layout(config)
        dense = solve(Layout())(H, g, G, h)
        # the mirrored-only layout on the first form (one compile less per form; same code path)
        for lay in ((Layout(mirrored=True), layout) if config is CONFIGS[0] else (layout,)):
            got = solve(lay)(H, g, G, h)
            assert np.array_equal(np.asarray(dense.status), np.asarray(got.status))
            assert np.max(np.abs(np.asarray(dense.z) - np.asarray(got.z))) < 1e-8
            assert np.max(np.abs(np.asarray(dense.lam) - np.asarray(got.lam))) < 1e-6
    # not mirrored, or a non-zero where the layout promises zeros: BAD_INPUT, finite, others fine
    n_a = config.n_axis
    for broken in (G.at[0, 0, 0].add(1.0), G.at[0, 0, n_a].set(1.0).at[0, k, n_a].set(-1.0)):
        out = solve(layout)(H, g, broken, h)
        assert int(out.status[0]) == Status.BAD_INPUT, out.status
        assert np.all(np.asarray(out.status[1:]) != Status.BAD_INPUT)
        assert np.all(np.isfinite(np.asarray(out.z)))
    with pytest.raises(ValueError, match="even number of rows"):
        ipm.solve(H[0], g[0], G[0, :-1], h[0, :-1], layout=Layout(mirrored=True))
    with pytest.raises(ValueError, match="do not cover"):
        ipm.solve(H[0], g[0], G[0], h[0], layout=Layout(mirrored=True, blocks=((3, 0, n_a),)))


# --------------------------------------------------------------------------------------------
# Gradients
# --------------------------------------------------------------------------------------------

# theta = [log-scale of weights (6), step_max (2), cop_margins (4), com (2), com_vel (2)]
_GROUPS = {"weights (log)": slice(0, 6), "step_max": slice(6, 8), "cop_margins": slice(8, 12),
           "com": slice(12, 14), "com_vel": slice(14, 16)}
_NTHETA = 16


def _perturbed(theta, state, params):
    params = params.replace(weights=params.weights * jnp.exp(theta[:6]),
                            step_max=params.step_max + theta[6:8],
                            cop_margins=params.cop_margins + theta[8:12])
    state = state.replace(com=state.com + theta[12:14], com_vel=state.com_vel + theta[14:16])
    return state, params


def _scalar(plan, w_cop, w_feet, w_T=(0.0, 0.0)):
    return jnp.sum(plan.cop * w_cop) + jnp.sum(plan.footholds * w_feet) + jnp.sum(plan.step_durations * jnp.asarray(w_T))


def group_errors(grad, ref, sl):
    """Per problem (rows), the error of grad against ref (problems x _NTHETA) on the parameter group
    `sl`, relative to the group's largest derivative in ref, floored at 1 % of ref's largest."""
    scale = np.maximum(np.max(np.abs(ref[:, sl]), axis=1), 1e-2 * np.max(np.abs(ref), axis=1))
    return np.max(np.abs(grad[:, sl] - ref[:, sl]), axis=1) / scale


def check_gradient_groups(grad, fd, stable):
    """Assert grad matches the central differences fd (problems x _NTHETA) per parameter group on
    the problems with a stable active set (at least 50), and that some have an active step-length
    constraint. Returns a summary line per group."""
    assert stable.sum() >= 50, f"only {stable.sum()} problems with a stable active set"
    lines = []
    for name, sl in _GROUPS.items():
        a, f = grad[stable, sl], fd[stable, sl]
        # Relative to the group's size, floored at 1 % of the whole gradient's: FD noise is
        # ~1e-11 / 2e-6 ~ 5e-6 absolute (solver rounding over the step), which would dominate
        # groups with vanishing derivatives (e.g. a weight whose term is nearly zero).
        rel = group_errors(grad[stable], fd[stable], sl)
        nonzero = int(np.sum(np.max(np.abs(f), axis=1) > 1e-6))
        lines.append(f"{name}: max rel err {rel.max():.1e} (nonzero on {nonzero})")
        assert rel.max() <= 1e-4, (name, rel.max(), a[np.argmax(rel)], f[np.argmax(rel)])
    # Some problems must have an active step-length constraint (nonzero d/d step_max).
    assert np.sum(np.max(np.abs(fd[stable, 6:8]), axis=1) > 1e-6) >= 5
    return lines


def test_gradients_match_finite_differences():
    """jax.grad of a scalar of plan() (CoPs, footholds and step durations: eq. 25's bound makes the
    durations depend on com_vel and step_max, on 10 of the 56 problems) vs central differences
    (step 1e-6, float64) on 50 problems.

    Weights are perturbed in log space (relative steps), the rest absolutely. Per group of
    parameters the error is relative to the group's largest derivative, floored at 1 % of the
    largest derivative of the problem (see below). A problem is skipped
    when the active set (lam > s) differs between +step and -step or a constraint is degenerate
    (lam and s both < 1e-9): finite differences across an active-set change are not derivatives.
    """
    rng = np.random.default_rng(7)
    n_prob = 56
    w_cop = jnp.asarray(rng.normal(size=(CONFIGS[0].N, 2)))
    w_feet = jnp.asarray(rng.normal(size=(CONFIGS[0].M, 2)))
    w_T = jnp.asarray([0.7, -1.3])  # the step durations too (eq. 25's bound makes them depend on com_vel, step_max)
    results = []
    for config in CONFIGS[:2]:
        states = random_states(rng, P64, config, n_prob // 2)

        def value(theta, state):
            s, p = _perturbed(theta, state, P64)
            return _scalar(plan_unchecked(s, p, config), w_cop, w_feet, w_T)

        def value_and_pattern(theta, state):
            # The same scalar from one solve, with its active set. (Calling plan() and a second
            # solve in one program hangs XLA:CPU at this batch size, jaxlib 0.10.2.)
            s, p = _perturbed(theta, state, P64)
            H, g, G, h, _, (mx, my) = build_qp(s, p, config)
            sol = solve_qp(H, g, G, h, config.solver)
            n_a, N, M = config.n_axis, config.N, config.M
            zx, zy = sol.z[:n_a], sol.z[n_a:]
            cop = jnp.stack([mx.cop_A @ zx + mx.cop_b, my.cop_A @ zy + my.cop_b], axis=-1)
            feet = jnp.stack([zx[N:N + M], zy[N:N + M]], axis=-1)
            Ts = jnp.stack([zx[N + M], zy[N + M]])
            val = jnp.sum(cop * w_cop) + jnp.sum(feet * w_feet) + jnp.sum(Ts * w_T)
            return val, sol.lam > sol.s, jnp.any((sol.lam < 1e-9) & (sol.s < 1e-9)), sol.status

        eps = 1e-6
        steps = jnp.asarray(np.concatenate([eps * np.eye(_NTHETA), -eps * np.eye(_NTHETA)]))
        val0, grad = jax.jit(jax.vmap(jax.value_and_grad(value), in_axes=(None, 0)))(jnp.zeros(_NTHETA), states)
        with jax.default_matmul_precision("highest"):
            vals, pattern, degenerate, status = jax.jit(
                jax.vmap(jax.vmap(value_and_pattern, in_axes=(0, None)), in_axes=(None, 0)))(steps, states)
        # the finite-difference scalar is the plan's scalar
        np.testing.assert_allclose(0.5 * (vals[:, 0] + vals[:, _NTHETA]), val0, rtol=1e-8, atol=1e-8)
        fd = (np.asarray(vals[:, :_NTHETA]) - np.asarray(vals[:, _NTHETA:])) / (2 * eps)
        pattern = np.asarray(pattern)
        stable = (np.all(pattern == pattern[:, :1], axis=(1, 2)) & ~np.any(np.asarray(degenerate), axis=1)
                  & np.all(np.asarray(status) == Status.SOLVED, axis=1))
        results.append((np.asarray(grad), fd, stable))
    grad = np.concatenate([r[0] for r in results])
    fd = np.concatenate([r[1] for r in results])
    stable = np.concatenate([r[2] for r in results])
    lines = check_gradient_groups(grad, fd, stable)
    print(f"\n[gradients] {stable.sum()} of {len(stable)} problems used; " + "; ".join(lines))


@pytest.mark.slow  # ~45-60 s; OSQP is the comparison backend
def test_osqp_gradients_equal_the_checked_ipm_gradients():
    """jax.grad of a scalar of plan() (CoPs and footholds) with respect to weights, step limits, CoP
    margins and the initial state, through the OSQP backend (ADMM + the shared active-set polish),
    equals the IPM backend's gradient, which test_gradients_match_finite_differences checks against
    central differences, on 12 random states where both are SOLVED. Measured: equal to the bit (both
    land on the same polished KKT point, and the implicit gradient reads z, lambda and s only); the
    bound is 1e-6 relative. (Step durations are left out of the scalar here.)"""
    rng = np.random.default_rng(4)
    base, n = CONFIGS[1], 12
    states, params = random_states(rng, P64, base, n), batch_params(P64, n)
    w_cop, w_feet = rng.standard_normal((n, base.N, 2)), rng.standard_normal((n, base.M, 2))
    theta = jnp.zeros((n, _NTHETA))
    out = {}
    for backend, tol in (("ipm", 1e-9), ("osqp", 1e-5)):
        cfg = base.replace(solver=fj.SolverConfig(backend=backend, tol=tol))
        plan_of = lambda th, s, p: jax.jit(fj.mpc.plan_unchecked, static_argnums=2)(*_perturbed(th, s, p), cfg)
        grad = jax.vmap(jax.grad(lambda th, s, p, wc, wf: _scalar(plan_of(th, s, p), wc, wf)))
        status = jax.vmap(lambda th, s, p: plan_of(th, s, p).status)
        out[backend] = (np.asarray(jax.jit(grad)(theta, states, params, w_cop, w_feet)),
                        np.asarray(jax.jit(status)(theta, states, params)))
    (g_ipm, s_ipm), (g_osqp, s_osqp) = out["ipm"], out["osqp"]
    both = (s_ipm == Status.SOLVED) & (s_osqp == Status.SOLVED)
    assert both.sum() >= 10, (s_ipm, s_osqp)
    rel = group_errors(g_osqp, g_ipm, slice(None))  # relative to the whole gradient's largest entry
    assert np.max(rel[both]) < 1e-6, rel


def test_solve_qp_gradient_through_z_lam_s():
    """Implicit VJP of solve_qp through all of z, lam and s (= h - G z) vs central differences."""
    rng = np.random.default_rng(11)
    n, m = 5, 12
    A = rng.normal(size=(n, n))
    H = jnp.asarray(A @ A.T + 0.5 * np.eye(n))
    g = jnp.asarray(rng.normal(size=n))
    G = jnp.asarray(rng.normal(size=(m, n)))
    h = jnp.asarray(rng.uniform(-0.2, 0.5, m))
    cz, cl, cs = (jnp.asarray(rng.normal(size=k)) for k in (n, m, m))

    def f(g, h, G):
        sol = solve_qp(H, g, G, h)
        return jnp.dot(cz, sol.z) + jnp.dot(cl, sol.lam) + jnp.dot(cs, sol.s)

    sol = jax.jit(solve_qp)(H, g, G, h)
    assert int(sol.status) == Status.SOLVED and 0 < int(np.sum(sol.lam > sol.s)) < m
    grads = jax.jit(jax.grad(f, argnums=(0, 1, 2)))(g, h, G)
    f = jax.jit(f)
    eps = 1e-6
    for k, (x, gx) in enumerate(zip((g, h, G), grads)):
        x = np.asarray(x)
        fd = np.zeros_like(x)
        for idx in np.ndindex(x.shape):
            d = np.zeros_like(x)
            d[idx] = eps
            args = [g, h, G]
            args[k] = jnp.asarray(x + d)
            fp = f(*args)
            args[k] = jnp.asarray(x - d)
            fd[idx] = (fp - f(*args)) / (2 * eps)
        np.testing.assert_allclose(np.asarray(gx), fd, rtol=1e-5, atol=1e-6 * np.max(np.abs(fd)))


def test_solve_qp_passes_a_downstream_nan_cotangent_on():
    """A NaN cotangent from the caller's side comes out of the implicit VJP as NaN, for a solved and
    for an infeasible instance alike, instead of being zeroed as the gradients of failed solves are
    (which would hide the caller's NaN); finite cotangents still give finite gradients, zero for the
    infeasible instance."""
    rng = np.random.default_rng(11)
    A = rng.normal(size=(5, 5))
    solved = (jnp.asarray(A @ A.T + 0.5 * np.eye(5)), jnp.asarray(rng.normal(size=5)),
              jnp.asarray(rng.normal(size=(12, 5))), jnp.asarray(rng.uniform(-0.2, 0.5, 12)))
    G = np.zeros((2, 5))
    G[0, 0], G[1, 0] = 1.0, -1.0  # z_0 <= -1 and z_0 >= 1
    infeasible = (solved[0], solved[1], jnp.asarray(G), jnp.asarray([-1.0, -1.0]))
    for (H, g, G, h), status in ((solved, Status.SOLVED), (infeasible, Status.PRIMAL_INFEASIBLE)):
        assert int(jax.jit(solve_qp)(H, g, G, h).status) == status
        for wrap, expect in ((lambda z: z, "finite"), (nan_cotangent, "nan")):
            grads = jax.jit(jax.grad(lambda g, h, G: jnp.sum(wrap(solve_qp(H, g, G, h).z)), argnums=(0, 1, 2)))(g, h, G)
            for d in grads:
                d = np.asarray(d)
                if expect == "nan":
                    assert np.all(np.isnan(d)), (status, d)
                else:
                    assert np.all(np.isfinite(d)) and (status == Status.SOLVED or np.all(d == 0.0)), (status, d)


# --------------------------------------------------------------------------------------------
# float32
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def float32_run():
    """jit(vmap(plan)) over 1024 random states (CoM velocities up to 0.8 m/s) in float32."""
    config = CONFIGS[0]
    rng = np.random.default_rng(5)
    states = random_states(rng, P64, config, 1024)
    params = batch_params(P64, 1024)
    p32 = cast_tree(params, jnp.float32)
    plans32, _ = plan_and_qp(config)(cast_tree(states, jnp.float32), p32)
    return config, states, params, plans32


def test_plan_vmap_float32_1024(float32_run):
    config, _, _, plans = float32_run
    assert plans.z.dtype == jnp.float32 and plans.cop.dtype == jnp.float32
    assert plans.z.shape == (1024, config.n_var)
    for leaf in jax.tree_util.tree_leaves(plans):
        assert np.all(np.isfinite(np.asarray(leaf)))
    # legal states: never BAD_INPUT or PRIMAL_INFEASIBLE. Without the cycle guard of the active-set
    # polish (flexjax.qp.active_set) the dense float32 IPM ends MAX_ITERATIONS on 2 of these 1024
    # (0.151 and 0.018 off); with it all 1024 are SOLVED (measured, 2-core CPU). The bound leaves room
    # for other machines' rounding.
    status = np.asarray(plans.status)
    assert set(np.unique(status)) <= {int(Status.SOLVED), int(Status.MAX_ITERATIONS)}
    assert np.mean(status == Status.SOLVED) >= 0.99, np.bincount(status, minlength=len(Status))


def test_plan_float32_against_the_paper_coordinate_reference(float32_run):
    """The first 64 float32 plans (solved in DCM coordinates, returned in paper coordinates) against
    quadprog on the float64 QP in paper coordinates, an independent path (no DCM transform), where
    SOLVED. Measured (2-core CPU): 64 of 64 SOLVED, max 1.1e-4 relative (max |dz| / max |z_ref|), median
    7.6e-6, 3 of 64 above 8e-5: one state (61, lateral CoM velocity 0.58 m/s) misses the 1e-4 float32
    target. Most of the error is in the float32 QP data, not the solve: quadprog on the DCM QP built in
    float32 (converted to float64) is already median 7.5e-6, max 7.9e-5 off (7.4e-5 on state 61; the
    float64 DCM QP merely rounded to float32: max 5.2e-5, mostly from G's rounding), where rounding the
    state alone moves the optimum by 3.5e-7. On the 5 worst states the largest error is in the
    last foothold x_f3 (entry 18 of z). The bound 2e-4 catches a wrong transform (errors of order 1), not that
    miss. The riccati backend (`--backend auto` picks it for float32) meets the target on the same 64 states,
    against the same reference: 64 of 64 SOLVED, max 1.8e-5, median 4.5e-7, state 61 3.9e-6 (measured, 2-core
    CPU); that is asserted at 1e-4."""
    config, states, params, plans = float32_run
    n = 64
    first = lambda tree: index(tree, slice(0, n))
    build = jax.jit(jax.vmap(lambda s, p: build_qp(s, p, config)[:4]))
    qps = [np.asarray(a) for a in build(first(states), first(params))]
    status = np.asarray(plans.status)[:n]
    rels = [rel_to_reference(plans.z[i], [a[i] for a in qps]) for i in range(n) if status[i] == Status.SOLVED]
    # the riccati backend (stage-wise data, which round well) on the same 64 states meets the target
    ric = config.replace(solver=fj.SolverConfig(backend="riccati"))
    plans_r, _ = plan_and_qp(ric)(cast_tree(first(states), jnp.float32), cast_tree(first(params), jnp.float32))
    assert np.all(np.asarray(plans_r.status) == Status.SOLVED)
    rels_r = [rel_to_reference(plans_r.z[i], [a[i] for a in qps]) for i in range(n)]
    print(f"\n[float32 vs paper-coordinate reference] ipm: {len(rels)} SOLVED, max rel {max(rels):.1e}; "
          f"riccati: 64 SOLVED, max rel {max(rels_r):.1e}")
    assert len(rels) >= n - 1 and max(rels) < 2e-4, max(rels)
    assert max(rels_r) < 1e-4, max(rels_r)


HERDT = fj.MPCConfig.herdt()
_build_dcm = jax.jit(jax.vmap(lambda s: build_qp(s, P64, HERDT, coordinates="dcm")[:4]))


def bench_dcm_qps(seed):
    """The dense QPs (H, g, G, h), float64 numpy, batched over the bench's 32 Herdt-size random
    states of `seed`, in DCM coordinates (as `flexjax.plan` solves float32)."""
    with jax.default_matmul_precision("highest"):
        return [np.asarray(a) for a in _build_dcm(random_states(np.random.default_rng(seed), P64, HERDT, 32))]


def rel_to_reference(z, qp):
    """max |z - z_ref| / max |z_ref| against quadprog on the float64 QP (H, g, G, h)."""
    ref = reference_solve(*qp)[0]
    return float(np.max(np.abs(np.asarray(z, np.float64) - ref)) / np.max(np.abs(ref)))


def test_ipm_float32_polish_breaks_its_cycles():
    """The three bench states (Herdt size, full random velocities, float32 in DCM coordinates as
    `flexjax.plan` solves them) on which the dense float32 IPM's polish cycles through 4 sets unless
    the cycle guard (`flexjax.qp.active_set`) breaks the cycle (without it: MAX_ITERATIONS, 7.6e-3,
    5.5e-4 and 1.5e-2 off) are SOLVED within 1e-4 of quadprog on the float64 QP (measured 1.2e-7 to
    4.6e-7)."""
    layout = qp_layout(HERDT)
    solve = jax.jit(lambda qp: (lambda sol: (sol.z, sol.status))(solve_qp(*qp, fj.SolverConfig(), layout=layout)))
    for seed, i in ((0, 17), (2, 31), (11, 7)):
        qp = [a[i] for a in bench_dcm_qps(seed)]
        z, status = solve(tuple(jnp.asarray(a, jnp.float32) for a in qp))
        rel = rel_to_reference(z, qp)
        assert int(status) == Status.SOLVED and rel < 1e-4, (seed, i, Status(int(status)).name, rel)


def test_ipm_float32_batched_solved_means_accurate():
    """A batch of the bench's 32 Herdt-size states (seed 26, full random velocities) in float32, DCM
    coordinates: every SOLVED instance within 1e-4 of quadprog on the float64 QP, and all SOLVED.
    In this batch state 31's polish reaches its fixed point in pass 2, while pass 1's candidate (one
    row wrongly active) has the smaller float32 KKT error (5.5e-8 against 6.3e-8) and is 5.4e-4 off:
    a polish that returns the candidate with the smallest KKT error reports it SOLVED and fails this.
    The float32 polish takes the fixed point (measured 2.0e-5 for the batch)."""
    layout = qp_layout(HERDT)
    qps = bench_dcm_qps(26)
    solve = jax.jit(jax.vmap(lambda *qp: (lambda sol: (sol.z, sol.status))(solve_qp(*qp, fj.SolverConfig(), layout=layout))))
    z, status = solve(*(jnp.asarray(a, jnp.float32) for a in qps))
    rels = [rel_to_reference(z[i], [a[i] for a in qps]) for i in range(32)]
    assert np.all(np.asarray(status) == Status.SOLVED), np.bincount(np.asarray(status), minlength=4)
    assert max(rels) < 1e-4, (int(np.argmax(rels)), max(rels))


@pytest.mark.slow
def test_float32_accuracy_typical_states():
    """float32 plans agree with float64 plans to 1e-4 relative (max |dz| / max |z|) on 64 typical
    states, and every one is SOLVED.

    float32 solves in DCM coordinates (rounding the QP to float32 moves its optimum by 3e-6
    median, 1e-5 max, measured with a float64 solve of the rounded QP). Measured on 2 CPU cores:
    median 4.3e-6, max 2.2e-5, 64 of 64 SOLVED. A polish that does not net the multipliers of
    two-sided rows and refine to rounding level fails this (measured: max 2.5, 11 MAX_ITERATIONS).
    """
    config = CONFIGS[0]
    rng = np.random.default_rng(8)
    states = random_states(rng, P64, config, 64)
    states = states.replace(com_vel=0.3 * states.com_vel)  # typical walking speeds
    params = batch_params(P64, 64)
    plans64, _ = plan_and_qp(config)(states, params)
    plans32, _ = plan_and_qp(config)(cast_tree(states, jnp.float32), cast_tree(params, jnp.float32))
    a = np.asarray(plans32.z, np.float64)
    b = np.asarray(plans64.z)
    rel = np.max(np.abs(a - b), axis=1) / np.max(np.abs(b), axis=1)
    print(f"\n[float32] rel err of z: median {np.median(rel):.1e}, max {rel.max():.1e}; "
          f"statuses {np.bincount(np.asarray(plans32.status), minlength=4).tolist()}")
    assert rel.max() < 1e-4
    assert np.all(np.asarray(plans32.status) == Status.SOLVED)


@pytest.mark.slow
def test_collapsed_step_time_bound_is_an_equality():
    """Fast enough that eq. (25)'s bound Delta_d / |c_dot| falls below t_min, the step-duration row
    reads t_min <= T_step <= t_min: both sides of the two-sided row are active (lo = hi, no strict
    interior). float64 plans agree with the reference, float32 plans (whose polish keeps one LU row
    per pair) with float64 to 1e-4 relative; every plan is SOLVED with T_step = t_min."""
    config = CONFIGS[0]
    rng = np.random.default_rng(21)
    states = random_states(rng, P64, config, 16)
    vel = np.asarray(states.com_vel).copy()
    vel[:, 0] = np.where(rng.random(16) < 0.5, -1.0, 1.0) * rng.uniform(1.5, 3.0, 16)  # 0.3 m / |v| < 0.3 s
    states = states.replace(com_vel=vel)
    params = batch_params(P64, 16)
    plans64, qps = plan_and_qp(config)(states, params)
    plans32, _ = plan_and_qp(config)(cast_tree(states, jnp.float32), cast_tree(params, jnp.float32))
    t_min = float(P64.t_step_min)
    for plans, tol in ((plans64, 1e-8), (plans32, 1e-5)):
        assert np.all(np.asarray(plans.status) == Status.SOLVED), np.asarray(plans.status)
        np.testing.assert_allclose(np.asarray(plans.step_durations)[:, 0], t_min, atol=tol)
    checked = 0
    for i in range(16):
        ref, _ = reference_solve(*(np.asarray(a[i]) for a in qps))
        if ref is not None:
            checked += 1
            assert np.max(np.abs(np.asarray(plans64.z[i]) - ref)) < 1e-6 * (1 + np.max(np.abs(ref)))
    assert checked >= 12
    a, b = np.asarray(plans32.z, np.float64), np.asarray(plans64.z)
    rel = np.max(np.abs(a - b), axis=1) / np.max(np.abs(b), axis=1)
    assert rel.max() < 1e-4, rel


# --------------------------------------------------------------------------------------------
# jaxopt OSQP backend
# --------------------------------------------------------------------------------------------


def test_osqp_backend_matches_reference():
    """ADMM (jaxopt BoxOSQP + polishing) at tol 1e-5 against quadprog on 48 random states.

    ADMM alone gets z to ~1e-1 here (weakly weighted components: last CoP changes, far footholds,
    step durations); polishing lands on the exact solution of the active set ADMM found. Checked
    for every SOLVED instance, one by one: the objective gap, feasibility, and z within 1e-6 of
    quadprog (a SOLVED status at tol 1e-5 alone would allow far more: the tolerance is relative to
    1 + |g|_inf, ~2e5 here). Measured (2-core CPU): 48 of 48 SOLVED, max |dz| 4.4e-11.
    """
    rng = np.random.default_rng(21)
    errs, gaps, viols, statuses = [], [], [], []
    for config in (CONFIGS[0], CONFIGS[1]):
        config = config.replace(solver=fj.SolverConfig(backend="osqp", tol=1e-5))
        n = 24
        states = random_states(rng, P64, config, n)
        params = batch_params(P64, n)
        plans, qp = plan_and_qp(config)(states, params)
        H, g, G, h = (np.asarray(a) for a in qp)
        z = np.asarray(plans.z)
        for i in range(n):
            ref, _ = reference_solve(H[i], g[i], G[i], h[i])
            f = lambda x: 0.5 * x @ H[i] @ x + g[i] @ x
            statuses.append(int(plans.status[i]))
            errs.append(np.max(np.abs(z[i] - ref)))
            gaps.append((f(z[i]) - f(ref)) / max(1.0, abs(f(ref))))
            viols.append(np.max(G[i] @ z[i] - h[i]))
    errs, gaps, viols, statuses = map(np.asarray, (errs, gaps, viols, statuses))
    solved = statuses == Status.SOLVED
    print(f"\n[osqp] statuses {np.bincount(statuses, minlength=4).tolist()}; z err median {np.median(errs):.1e}, "
          f"within 1e-3: {np.mean(errs <= 1e-3):.0%}; solved: max objective gap {gaps[solved].max():.1e}, "
          f"max violation {viols[solved].max():.1e}")
    assert solved.mean() >= 0.9
    assert np.all(statuses[~solved] == Status.MAX_ITERATIONS)
    assert gaps[solved].max() <= 1e-4
    assert viols[solved].max() <= 1e-5
    worst = int(np.argmax(np.where(solved, errs, 0.0)))
    assert np.all(errs[solved] <= 1e-6), (worst, errs[worst])
