import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
import pytest

import flexjax as fj
from flexjax import capture


def test_forward_reach_is_koolen_d_inf():
    p = fj.Params()
    w = np.sqrt(9.81)
    # standing on one foot, other foot at the stance foot (no double-support extension)
    h = capture.viable_support(np.array([1.0, 0.0]), np.zeros(2), 1.0, p)
    r = max(0.06, np.hypot(0.06, 0.04), 0.06)  # largest CoP reach forward over the forms
    d_inf = r + 0.3 / (np.exp(w * 0.3) - 1.0)
    np.testing.assert_allclose(float(h), d_inf, rtol=1e-12)
    np.testing.assert_allclose(float(capture.standing_limit(p)), w * (0.06 + 0.3 / (np.exp(w * 0.3) - 1.0)), rtol=1e-12)


def test_capture_limit_is_the_hand_derived_support_function():
    """capture_limit against the support function worked out by hand for the default limits, the
    other foot 0.2 m to +y (the next step goes there) and a capture point off the stance foot: along
    +x the steps reach 0.3 m each (sum_i q^i); along -y the first step must go +y (at least 0.2 m, so
    it pulls back) and is put off for ever: the later -y steps (0.3 m q^2) cannot make up for it, so
    the CoP alone reaches; along +y the other foot's 0.2 m, then one step +y (0.3 m q), and no more:
    the second must go -y (>= 0.2 m), and the third gains less (0.3 m q) than it loses. Reach of the CoP:
    the rotated box's corner, hypot(0.06, 0.04), in every direction here. The code's sum over every step
    until session 26 gave r - 0.2 odd + 0.3 even along -y (38 mm less)."""
    p = fj.Params()
    w = np.sqrt(9.81)
    q = np.exp(-w * 0.3)
    r = np.hypot(0.06, 0.04)
    assert 0.3 * q < 0.2 and -0.2 + 0.3 * q < 0  # the cases above
    h = {90.0: r + 0.3 * q / (1 - q),  # e = +x
         0.0: r,  # e = -y
         180.0: 0.2 + r + 0.3 * q}  # e = +y
    e = {90.0: np.array([1.0, 0.0]), 0.0: np.array([0.0, -1.0]), 180.0: np.array([0.0, 1.0])}
    dirs = np.array(list(h))
    other = np.array([0.0, 0.2])
    got = np.asarray(capture.viable_support(np.stack([e[d] for d in dirs]), other, 1.0, p))
    np.testing.assert_allclose(got, [h[d] for d in dirs], rtol=1e-12)


def test_capture_limit_is_where_the_push_leaves_the_region():
    """The limit is the push that takes the capture point to the edge of the viable region along its
    direction: 0.3 mm short of it (1 mm/s of push) the point is inside the region (its support in 7919 directions, not
    those of the limit's polygon), 0.3 mm beyond it outside; and never above the distance to the
    supporting line along the push (the limit until session 26, up to 1.3x this one)."""
    p = fj.Params()
    w = float(p.omega)
    dense = np.linspace(0.0, 2.0 * np.pi, 7920)[:-1] + 1e-3
    dense = np.stack([np.cos(dense), np.sin(dense)], axis=1)
    dirs = np.arange(0.0, 360.0, 15.0)
    for xi, other, side in ((np.array([0.0085, 0.0785]), np.array([-0.198, 0.2]), 1.0),
                            (np.array([0.03, -0.02]), np.array([0.0, -0.2]), -1.0), (np.zeros(2), np.zeros(2), 1.0)):
        h = np.asarray(capture.viable_support(dense, other, side, p))
        assert np.all(h - dense @ xi > 0)  # inside to start with
        lim = np.asarray(capture.capture_limit(dirs, xi, other, side, p))
        e = np.asarray(capture.push_direction(dirs))
        h_e = np.asarray(capture.viable_support(e, other, side, p))
        assert np.all(lim <= w * (h_e - np.sum(e * xi, 1)) + 1e-12)
        for j in range(dirs.size):
            edge = xi + lim[j] / w * e[j]
            assert np.min(h - dense @ (edge - 3e-4 * e[j])) > 0, (dirs[j], xi)
            assert np.min(h - dense @ (edge + 3e-4 * e[j])) < 0, (dirs[j], xi)


def _best_schedule_support(e, other, side, p, t_elapsed, waits=np.linspace(0.0, 8.0, 4001)):
    """Independent numpy reference of viable_support: the support of the capturable set as the best
    step schedule in direction e, by value iteration over each step's duration on a grid (every
    duration >= t_step_min, or never stepping again), with each step's support the largest e . d
    over the corners of its displacement box (|dx| <= step_max_x, side * dy in [lateral_min,
    step_max_y]), and the code's own CoP region (cop_reach, plus the other foot's hull)."""
    w, t_min = float(p.omega), float(p.t_step_min)
    L, lmin = np.asarray(p.step_max), float(p.lateral_min)

    def h_step(s):
        return max(e[0] * dx + e[1] * dy for dx in (-L[0], L[0]) for dy in (s * lmin, s * L[1]))

    later = np.exp(-w * (t_min + waits))  # a step's duration: t_min and any wait on the grid
    v_odd = v_even = 0.0  # the steps' value, beyond the CoP's own reach (0: never step again)
    for _ in range(60):  # a contraction by exp(-w t_min) < 0.4 per step
        v_odd = max(0.0, float(np.max(later * (h_step(side) + v_even))))
        v_even = max(0.0, float(np.max(later * (h_step(-side) + v_odd))))
    first = np.exp(-w * (max(t_min - t_elapsed, 0.0) + waits))  # the first step: what is left of t_min
    v1 = max(0.0, float(np.max(first * (h_step(side) + v_even))))
    h_r = max(0.0, float(e @ other)) + float(capture.cop_reach(e, p))
    return h_r + v1


def test_viable_support_is_the_best_step_schedule():
    """viable_support against the best step schedule found by brute force (`_best_schedule_support`)
    over 48 directions, both sides, feet apart or together, and times into the step from 0 to past
    t_step_min, for the default limits and for shorter minimum steps with a wider lateral minimum
    (where more steps pull back)."""
    th = np.linspace(0.0, 2.0 * np.pi, 48, endpoint=False)
    for p in (fj.Params(), fj.Params(t_step_min=np.array(0.2), lateral_min=np.array(0.25))):
        t_min = float(p.t_step_min)
        for side, other in ((1.0, np.array([0.0, 0.2])), (-1.0, np.array([0.1, -0.25])), (1.0, np.zeros(2))):
            for t_el in (0.0, 0.1, t_min, 0.5):
                got = np.asarray(capture.viable_support(np.stack([np.cos(th), np.sin(th)], 1), other, side, p, t_el))
                want = [_best_schedule_support(np.array([np.cos(t), np.sin(t)]), other, side, p, t_el) for t in th]
                np.testing.assert_allclose(got, want, rtol=0, atol=1e-12, err_msg=f"{side} {other} {t_el}")


def test_a_capture_point_over_the_foot_is_never_a_fall():
    """Holding the CoP on the capture point keeps it there for ever, so a capture point over the
    stance foot's CoP box is viable at every time into the step, whatever the steps could do; the
    region summed every step until session 26, also those that pull back, and it lost the stance
    foot itself 0.3 s into a step towards +y (a false fall that cut the default sweep at 0 and 10 deg)."""
    p = fj.Params()
    lo, hi = (np.asarray(a) for a in fj.support.foot_box(p))
    rng = np.random.default_rng(0)
    points = np.concatenate([rng.uniform(lo, hi, (64, 2)), np.stack(np.meshgrid(*zip(lo, hi)), -1).reshape(-1, 2)])
    for side, other in ((1.0, np.array([0.0, 0.2])), (-1.0, np.array([0.0, -0.2])), (1.0, np.array([0.3, 0.3]))):
        for t_el in np.linspace(0.0, 1.0, 11):
            for x in points:
                assert not bool(capture.outside_viable(0.999 * x, other, side, p, t_el)), (side, other, t_el, x)


def test_lateral_limit_is_asymmetric_and_directional():
    p = fj.Params()
    other = np.array([0.0, 0.2])  # next step goes to +y
    lim = np.asarray(capture.capture_limit(np.array([0.0, 90.0, 180.0]), np.zeros(2), other, 1.0, p))
    # 0 deg pushes towards -y (the stance side): the first step must go +y, so the reach is smallest
    assert lim[0] < lim[1] and lim[0] < lim[2]
    assert np.all(lim > 0)


def test_capture_limit_decreases_with_minimum_step_time():
    p = fj.Params()
    a = capture.capture_limit(np.array([90.0]), np.zeros(2), np.array([0.0, 0.2]), 1.0, p)
    b = capture.capture_limit(np.array([90.0]), np.zeros(2), np.array([0.0, 0.2]), 1.0,
                              p.replace(t_step_min=np.array(0.45)))
    assert float(b[0]) < float(a[0])


def test_push_direction_convention():
    np.testing.assert_allclose(np.asarray(capture.push_direction(np.array([90.0, 0.0, 180.0]))),
                               [[1, 0], [0, -1], [0, 1]], atol=1e-12)


def test_the_loop_never_steps_faster_than_the_limit_assumes():
    """The capture limit assumes no step shorter than t_step_min; the sampled loop's step-time
    limits round inwards, so it keeps that (t_step_min = 0.25 s at T = 0.1 s: 3 samples, not the
    nearest 2), and never exceeds t_step_max; a nominal step the rounded limits exclude is refused."""
    from flexjax.config import step_samples
    from flexjax.gait import sample_counts

    for T in (0.1, 0.05, 0.03, 0.01):
        for t_min in (0.21, 0.25, 0.3, 0.33):
            p = fj.Params(t_step_min=np.array(t_min), t_step_max=np.array(0.97))
            _, _, n_min, n_max = (int(n) for n in sample_counts(p, T))
            assert t_min - 1e-12 <= n_min * T < t_min + T and 0.97 - T < n_max * T <= 0.97 + 1e-12
            assert (n_min, n_max) == tuple(int(n) for n in step_samples(p, T, np)[2:])
    assert int(sample_counts(fj.Params(), 0.1)[2]) == 3  # whole numbers of samples stay as they are
    for T, n in ((0.01, 30), (0.02, 15), (0.05, 6), (0.1, 3)):  # in float32 too (the DCM path, JAX without x64)
        p32 = fj.Params().astype(jnp.float32)
        assert [int(c) for c in sample_counts(p32, T)][2] == n
        assert [int(c) for c in sample_counts(p32, jnp.float32(T))][2] == n
    with pytest.raises(fj.ParamsError, match="outside t_step_min"):
        fj.config.validate_params(fj.Params(t_step_min=np.array(0.42), t_step=np.array(0.44)), fj.MPCConfig.herdt())


def test_a_capture_point_outside_the_viable_region_is_a_fall():
    """outside_viable, the closed loop's fall test: outside the region in each of its 16 directions by
    1 um, a fall; inside the largest disc around the stance foot that the region holds, none; and a point that the region's axis-aligned box holds
    but its support in the diagonal direction does not (other foot diagonal at (0.2, 0.2)), a fall,
    as no controller can capture it."""
    p = fj.Params()
    n = capture.VIABLE_DIRECTIONS
    th = np.arange(n) * 2 * np.pi / n
    e = np.stack([np.cos(th), np.sin(th)], axis=1)
    for other in (np.zeros(2), np.array([0.0, 0.2])):
        h = np.asarray(capture.viable_support(e, other, 1.0, p))
        for j in range(n):
            assert bool(capture.outside_viable((h[j] + 1e-6) * e[j], other, 1.0, p)), (other, j)
    # inside: the disc around the stance foot of radius min_e h_C(e) lies in the (convex) region
    dense = np.stack([np.cos(np.linspace(0, 2 * np.pi, 3601)), np.sin(np.linspace(0, 2 * np.pi, 3601))], axis=1)
    for other in (np.zeros(2), np.array([0.0, 0.2]), np.array([0.2, 0.2])):
        r_in = 0.98 * float(np.min(np.asarray(capture.viable_support(dense, other, 1.0, p))))
        assert r_in > 0.02, r_in  # (the lateral support towards the stance side is small)
        for u in dense[::37]:
            assert not bool(capture.outside_viable(r_in * u, other, 1.0, p)), (other, u)
    other = np.array([0.2, 0.2])
    axes = np.asarray(capture.viable_support(np.array([[1.0, 0.0], [0.0, 1.0]]), other, 1.0, p))
    diag = float(capture.viable_support(np.array([1.0, 1.0]) / np.sqrt(2.0), other, 1.0, p))
    x = 0.99 * axes  # inside the box (the old test) ...
    assert x @ np.array([1.0, 1.0]) / np.sqrt(2.0) > diag  # ... but beyond the region's diagonal support
    assert bool(capture.outside_viable(x, other, 1.0, p))
    # in float32 too, and the capture point's own gradient is not needed (a boolean)
    assert bool(capture.outside_viable(jnp.asarray(x, jnp.float32), other, 1.0, p.astype(jnp.float32)))
