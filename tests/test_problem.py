"""flexjax.problem: one solve's description, shared by both QP forms.

That the two forms built from it are one QP is tested against quadprog (test_qp.py, test_riccati.py);
here what a caller of `describe` relies on: the shapes and dtype of every part, per double-support
form, under jit and vmap, and the per-axis bounds of eqs. (23)-(25) as the paper writes them.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from flexjax.config import MPCConfig, Params
from flexjax.problem import describe
from flexjax.samples import random_states


@pytest.mark.parametrize("ds_form", ["rotated", "hull", "midpoint", "coincide"])
@pytest.mark.parametrize("dtype", [jnp.float64, jnp.float32])
def test_describe_shapes_and_dtype_per_form(ds_form, dtype):
    config = MPCConfig.herdt(ds_form=ds_form)
    params = Params().astype(dtype)  # a float32 solve has float32 state and params
    states = random_states(np.random.default_rng(0), params, config, 8, dtype=np.dtype(dtype))
    prob = jax.jit(jax.vmap(lambda s: describe(s, params, config, dtype)))(states)
    N, M = config.N, config.M
    assert prob.sched.double.shape == (8, N) and prob.feet_fixed.shape == (8, M + 2, 2)
    for ax in prob.axes:
        assert ax.cop.ref.shape == (8, N, M + 2) and ax.cop.lo.shape == ax.cop.hi.shape == (8, N)
        assert ax.cop.active.dtype == jnp.bool_
        assert ax.terms.pos_feet.shape == (8, M + 2) and ax.terms.feet_rows.shape == (8, M, M + 2)
        assert ax.cop.ref.dtype == ax.terms.pos_target.dtype == prob.feet_fixed.dtype == dtype
        assert np.all(np.asarray(ax.cop.lo) <= np.asarray(ax.cop.hi))
    n_dirs = {"rotated": 2, "hull": 1}.get(ds_form, 0)
    if n_dirs:
        dirs, mid, active = prob.coupled
        assert len(dirs) == n_dirs and mid.shape == (8, N, M + 2) and active.shape == (8, N)
        assert all(u.shape == (8, N, 2) and lo.shape == hi.shape == (8, N) for u, lo, hi in dirs)
    else:
        assert prob.coupled == ()
    # the feet on the ground are the state's, axis by axis
    for a in range(2):
        np.testing.assert_array_equal(np.asarray(prob.feet_fixed[:, :2, a]),
                                      np.stack([states.other[:, a], states.stance[:, a]], -1))


def test_step_bounds_are_eqs_23_to_25():
    """Eq. (25): |c_dot_0| T_step <= Delta_d within [t_step_min, t_step_max]; eqs. (23)-(24): the x steps
    within +-Delta_dx, the y steps alternating between [Delta_min, Delta_dy] and [-Delta_dy, -Delta_min]."""
    config = MPCConfig.herdt()
    params = Params()
    states = random_states(np.random.default_rng(1), params, config, 16)
    prob = jax.vmap(lambda s: describe(s, params, config, jnp.float64))(states)
    p = jax.tree_util.tree_map(np.asarray, params)
    for a, ax in enumerate(prob.axes):
        want = np.clip(p.step_max[a] / np.maximum(np.abs(states.com_vel[:, a]), 1e-9), p.t_step_min, p.t_step_max)
        np.testing.assert_allclose(np.asarray(ax.limits.t_hi), want, rtol=1e-12)
    x, y = prob.axes
    np.testing.assert_allclose(np.asarray(x.limits.hi_step), p.step_max[0])
    np.testing.assert_allclose(np.asarray(x.limits.lo_step), -p.step_max[0])
    lo, hi = np.asarray(y.limits.lo_step), np.asarray(y.limits.hi_step)
    left = lo > 0  # a step to the left of the previous foot
    assert np.all(left[:, 1:] != left[:, :-1])  # the sides alternate
    np.testing.assert_allclose(lo[left], p.lateral_min)
    np.testing.assert_allclose(hi[left], p.step_max[1])
    np.testing.assert_allclose(lo[~left], -p.step_max[1])
    np.testing.assert_allclose(hi[~left], -p.lateral_min)
