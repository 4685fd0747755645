import math

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
import pytest

import flexjax as fj
from flexjax import capture


def test_forward_reach_is_koolen_d_inf():
    """Along +x at the start of a step, the other foot level with the stance foot or behind it (so its
    double support adds nothing ahead), every step helps: Koolen's d_inf with the foot box's reach
    ahead, Delta_2 = 0.06 m."""
    p = fj.Params()
    w = np.sqrt(9.81)
    for other in (np.zeros(2), np.array([-0.1, 0.2])):
        h = capture.viable_support(np.array([1.0, 0.0]), other, 1.0, p)
        d_inf = 0.06 + 0.3 / (np.exp(w * 0.3) - 1.0)
        np.testing.assert_allclose(float(h), d_inf, rtol=1e-12)
    np.testing.assert_allclose(float(capture.standing_limit(p)), w * d_inf, rtol=1e-12)


def test_viable_support_is_the_hand_derived_support_function():
    """viable_support against the support function worked out by hand for the default limits at the
    start of a step, the other foot 0.2 m to +y (the next step goes there) and a capture point off
    the stance foot; q = exp(-omega t_step_min), q_ds = exp(-omega t_double). Along +x the steps reach
    0.3 m each (sum_i q^i). Along -y the first step must go +y (at least 0.2 m, so it pulls back),
    which costs 0.2 q_ds (in its double support the CoP may stay on the stance foot), and the second
    gains only 0.3 q: the first is put off for ever and the CoP alone reaches (0.04 m). Along +y the
    double support under way lets the CoP onto the other foot for its 0.1 s, (1 - q_ds) 0.2 m, then
    one step +y (0.3 m q), and no more: the second must go -y (0.2 q_ds lost) and the third gains
    less (0.3 q). With t_double = 0.2 s, 0.2 q_ds < 0.3 q, so both ways the alternation pays: the
    fixed point of every step taken. A region that leaves the double supports out, counts the one
    under way with weight 1 (0.2 m along +y) or takes the rotated box's reach (0.072 m) fails this.
    The lengths above are the default Params' (checked first), and q, q_ds are computed from the
    Params under test, so the case checks (which step pays) follow their omega and step times."""
    p0 = fj.Params()
    np.testing.assert_allclose([*p0.step_max, p0.lateral_min, *p0.cop_margins], [0.3, 0.3, 0.2, 0.06, 0.06, 0.04, 0.04])
    w = float(p0.omega)
    q = np.exp(-w * float(p0.t_step_min))
    e = {90.0: np.array([1.0, 0.0]), 0.0: np.array([0.0, -1.0]), 180.0: np.array([0.0, 1.0])}
    other = np.array([0.0, 0.2])
    for t_ds in (0.1, 0.2):
        p = fj.Params(t_double=np.array(t_ds))
        q_ds = np.exp(-w * float(p.t_double))
        a, b = -0.2 * q_ds, 0.3  # the odd (+y) and even (-y) steps' gains along -y (along +y: b, then a)
        if t_ds == 0.1:
            assert 0.3 * q < 0.2 * q_ds < 0.2  # the cases above
            along_minus_y, along_plus_y = 0.0, 0.3 * q
        else:  # both steps pay: the alternation's fixed point, started by the odd step
            assert 0.2 * q_ds < 0.3 * q
            along_minus_y, along_plus_y = q * (a + q * b) / (1 - q**2), q * (b + q * a) / (1 - q**2)
            assert along_minus_y > 0 and along_plus_y > 0.3 * q
        h = {90.0: 0.06 + 0.3 * q / (1 - q), 0.0: 0.04 + along_minus_y, 180.0: (1 - q_ds) * 0.2 + 0.04 + along_plus_y}
        dirs = np.array(list(h))
        got = np.asarray(capture.viable_support(np.stack([e[d] for d in dirs]), other, 1.0, p))
        np.testing.assert_allclose(got, [h[d] for d in dirs], rtol=1e-12, err_msg=str(t_ds))


def test_capture_limit_is_where_the_push_leaves_the_region():
    """The limit is the push that takes the capture point to the edge of the viable region along its
    direction: 0.3 mm short of it (1 mm/s of push) the point is inside the region (its support in 7919 directions, not
    those of the limit's polygon), 0.3 mm beyond it outside; and never above the distance to the
    supporting line along the push (which overestimates the limit by up to 1.3x)."""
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
    """Independent numpy reference of viable_support: the largest e . xi_0 = integral omega exp(-omega t)
    e . p(t) dt (xi_0 relative to the stance foot) over CoP paths p(t) and step schedules. Each step's
    duration (landing to landing) is searched on a grid (every duration >= t_step_min, or never
    stepping again) by value iteration; a step's displacement over the corners of its box (|dx| <=
    step_max_x, side * dy in [lateral_min, step_max_y]); in each double support the CoP's foot (the one
    left or the one landed on, the hull's extreme points) by enumeration; the CoP's offset from its
    foot over the corners of the foot's box (the margins of eq. 14). The phases' weights are integrals
    of omega exp(-omega t) taken numerically (Simpson's rule), and a later step's value scales with
    exp(-omega t_landing) by the LIP's time invariance."""
    w, t_min, t_ds = float(p.omega), float(p.t_step_min), float(p.t_double)
    L, lmin, m = np.asarray(p.step_max), float(p.lateral_min), np.asarray(p.cop_margins)

    def weight(t0, t1):  # integral over [t0, t1] of omega exp(-omega t) dt, Simpson's rule
        t, dt = np.linspace(t0, t1, 20001, retstep=True)
        f = w * np.exp(-w * t)
        return float(dt / 3.0 * (f[0] + f[-1] + 4.0 * np.sum(f[1:-1:2]) + 2.0 * np.sum(f[2:-1:2])))

    reach = max(e[0] * cx + e[1] * cy for cx in (-m[0], m[1]) for cy in (-m[2], m[3]))
    w_ds, w_after = weight(0.0, t_ds), weight(t_ds, t_ds + 60.0 / w)  # a step's own phases, from its landing

    def gain(s):  # the best displacement's e . d, counted from the step's landing: the CoP on the new foot
        # after the double support, and during it on whichever foot is better
        return max((e[0] * dx + e[1] * dy) * (w_after + on_new * w_ds)
                   for dx in (-L[0], L[0]) for dy in (s * lmin, s * L[1]) for on_new in (0.0, 1.0))

    later = np.exp(-w * (t_min + waits))  # a step's landing weight: t_min and any wait on the grid
    g_odd, g_even = gain(side), gain(-side)
    v_odd = v_even = 0.0  # the steps' value, beyond the CoP's own reach (0: never step again)
    for _ in range(60):  # a contraction by exp(-w t_min) < 0.4 per step
        v_odd = max(0.0, float(np.max(later * (g_odd + v_even))))
        v_even = max(0.0, float(np.max(later * (g_even + v_odd))))
    first = np.exp(-w * (max(t_min - t_elapsed, 0.0) + waits))  # the first step: what is left of t_min
    v1 = max(0.0, float(np.max(first * (g_odd + v_even))))
    ds_left = max(t_ds - t_elapsed, 0.0)  # the double support under way: the CoP on either foot
    feet = max(0.0, float(e @ other)) * weight(0.0, ds_left)
    return reach + feet + v1


def test_viable_support_is_the_best_step_schedule():
    """viable_support against the best CoP path and step schedule found by brute force
    (`_best_schedule_support`) over 48 directions, both sides, feet apart or together, and times into
    the step from 0 through the double support to past t_step_min, for the default limits, for
    shorter minimum steps with a wider lateral minimum (where more steps pull back), and for a longer
    double support (where a step that pulls back can pay)."""
    th = np.linspace(0.0, 2.0 * np.pi, 48, endpoint=False)
    for p in (fj.Params(), fj.Params(t_step_min=np.array(0.2), lateral_min=np.array(0.25)),
              fj.Params(t_double=np.array(0.2))):
        t_min = float(p.t_step_min)
        for side, other in ((1.0, np.array([0.0, 0.2])), (-1.0, np.array([0.1, -0.25])), (1.0, np.zeros(2))):
            for t_el in (0.0, 0.05, 0.1, t_min, 0.5):
                got = np.asarray(capture.viable_support(np.stack([np.cos(th), np.sin(th)], 1), other, side, p, t_el))
                want = [_best_schedule_support(np.array([np.cos(t), np.sin(t)]), other, side, p, t_el) for t in th]
                np.testing.assert_allclose(got, want, rtol=0, atol=1e-9, err_msg=f"{side} {other} {t_el}")


def test_a_capture_point_over_the_foot_is_never_a_fall():
    """Holding the CoP on the capture point keeps it there for ever, so a capture point over the
    stance foot's CoP box is viable at every time into the step, whatever the steps could do. A
    region that sums every step, also those that pull back, loses the stance foot itself 0.3 s into
    a step towards +y: a false fall, which would cut the default sweep at 0 and 10 deg."""
    p = fj.Params()
    lo, hi = (np.asarray(a) for a in fj.support.foot_box(p))
    rng = np.random.default_rng(0)
    points = np.concatenate([rng.uniform(lo, hi, (64, 2)), np.stack(np.meshgrid(*zip(lo, hi)), -1).reshape(-1, 2)])
    # every point at once (one compiled test for all the cases)
    outside = jax.jit(jax.vmap(capture.outside_viable, in_axes=(0, None, None, None, None)))
    for side, other in ((1.0, np.array([0.0, 0.2])), (-1.0, np.array([0.0, -0.2])), (1.0, np.array([0.3, 0.3]))):
        for t_el in np.linspace(0.0, 1.0, 11):
            out = np.asarray(outside(0.999 * points, other, side, p, t_el))
            assert out.shape == (len(points),) and not out.any(), (side, other, t_el, points[out])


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


def test_fixed_timing_limit_takes_its_step_time_as_the_minimum():
    """A loop that steps exactly every t_step (fixed timing) can never step sooner: its own limit is
    the bound with T_min = t_step (as the loop rounds it to samples). Standing, along x, that is
    Koolen's d_inf with T_min = 0.5 s, derived by hand; it is below the variable timing's limit
    forward and equal where no step helps sooner; a timing the loop does not know is refused."""
    p = fj.Params()
    for T in (0.1, 0.05, 0.01):
        fixed, variable = capture.sampled(p, T, "fixed"), capture.sampled(p, T, "variable")
        np.testing.assert_allclose(float(fixed.t_step_min), 0.5, rtol=1e-12)
        np.testing.assert_allclose(float(variable.t_step_min), float(p.t_step_min), rtol=0)
        np.testing.assert_allclose(float(fixed.t_double), float(variable.t_double), rtol=0)
    # t_step = 0.46 s at T = 0.1 s: the loop's steps last 5 samples (it rounds to the nearest)
    np.testing.assert_allclose(float(capture.sampled(p.replace(t_step=np.array(0.46)), 0.1, "fixed").t_step_min), 0.5)
    omega = math.sqrt(float(p.omega2))
    d_inf = float(p.cop_margins[1]) + float(p.step_max[0]) / (math.exp(omega * 0.5) - 1.0)
    np.testing.assert_allclose(float(capture.standing_limit(capture.sampled(p, 0.1, "fixed"))), omega * d_inf, rtol=1e-12)
    dirs = np.arange(0.0, 181.0, 15.0)
    other = np.array([0.0, 0.2])
    lim_v = np.asarray(capture.capture_limit(dirs, np.zeros(2), other, 1.0, capture.sampled(p, 0.1)))
    lim_f = np.asarray(capture.capture_limit(dirs, np.zeros(2), other, 1.0, capture.sampled(p, 0.1, "fixed")))
    assert np.all(lim_f <= lim_v + 1e-12) and np.all(lim_f > 0)
    assert lim_f[dirs == 90.0][0] < 0.7 * lim_v[dirs == 90.0][0]
    with pytest.raises(fj.ConfigError, match="timing"):
        capture.sampled(p, 0.1, "slow")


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


def test_the_bound_takes_the_double_support_the_loop_keeps():
    """A sampled loop's double support lasts a whole number of samples, t_double rounded to the nearest
    (0.12 s at T = 0.06 s), and the bound must allow for all of it: `capture.sampled` gives those
    params (the project's sizes keep 0.1 s), and a longer double support enlarges the region towards
    the other foot, where the double support under way adds."""
    p = fj.Params()
    for T in (0.1, 0.05, 0.01):
        np.testing.assert_allclose(float(capture.sampled(p, T).t_double), 0.1, rtol=1e-12)
    long = capture.sampled(p, 0.06)
    np.testing.assert_allclose(float(long.t_double), 0.12, rtol=1e-12)
    e, other = np.array([0.0, 1.0]), np.array([0.0, 0.2])
    assert float(capture.viable_support(e, other, 1.0, long)) > float(capture.viable_support(e, other, 1.0, p)) + 1e-3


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
    x = 0.99 * axes  # inside the region's axis-aligned box ...
    assert x @ np.array([1.0, 1.0]) / np.sqrt(2.0) > diag  # ... but beyond the region's diagonal support
    assert bool(capture.outside_viable(x, other, 1.0, p))
    for bad in (np.array([np.nan, 0.0]), np.array([0.0, np.inf])):  # a state that is not finite is never capturable
        assert bool(capture.outside_viable(bad, other, 1.0, p))
    # in float32 too, and the capture point's own gradient is not needed (a boolean)
    assert bool(capture.outside_viable(jnp.asarray(x, jnp.float32), other, 1.0, p.astype(jnp.float32)))
