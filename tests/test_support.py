"""The physical support region (flexjax.support) and the planner's double-support forms against it.

The reference is independent of flexjax's geometry: scipy's convex hull of the eight corners of the
two feet's eq. (14) boxes, and quadprog for the projection onto it.
"""

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp
import numpy as np
import pytest
import quadprog
from scipy.spatial import ConvexHull

import flexjax as fj
from flexjax import constraints, support
from flexjax.phases import schedule

P = fj.Params()
MARGINS = np.asarray(P.cop_margins)  # x behind, x ahead, y right, y left [m]
LO, HI = np.array([-MARGINS[0], -MARGINS[2]]), np.array([MARGINS[1], MARGINS[3]])


def feet_hull(a, b):
    """scipy hull (facets E x + c <= 0) of the boxes a + [LO, HI] and b + [LO, HI]."""
    corners = np.array([f + np.array([x, y]) for f in (a, b) for x in (LO[0], HI[0]) for y in (LO[1], HI[1])])
    return ConvexHull(corners).equations


def outside(eq, p):
    """Signed distance-like excess of p over the hull's facets (> 0: outside) [m]."""
    return float(np.max(eq[:, :2] @ p + eq[:, 2]))


def random_feet(rng):
    """other foot, stance foot [m]: a step within the default limits (|dx| <= 0.3, 0.2 <= |dy| <= 0.3)."""
    other = rng.uniform(-0.5, 0.5, 2)
    step = np.array([rng.uniform(-0.3, 0.3), rng.choice([-1.0, 1.0]) * rng.uniform(0.2, 0.3)])
    return other, other + step


def test_hull_project_is_the_euclidean_projection():
    """`hull_project` against quadprog's projection onto scipy's hull, on 400 random (foot pair, point)
    cases (1 in 10 with both feet in one place), points inside and outside."""
    rng = np.random.default_rng(0)
    project = jax.jit(support.hull_project)
    worst = 0.0
    for i in range(400):
        other, stance = random_feet(rng)
        if i % 10 == 0:
            stance = other.copy()
        p = 0.5 * (other + stance) + rng.uniform(-0.4, 0.4, 2)
        eq = feet_hull(other, stance)
        ref = quadprog.solve_qp(np.eye(2), p, -eq[:, :2].T, eq[:, 2])[0]
        got = np.asarray(project(jnp.asarray(p), jnp.asarray(other), jnp.asarray(stance), LO, HI))
        worst = max(worst, float(np.max(np.abs(got - ref))))
    assert worst < 1e-10, worst


def _rows_at_first_sample(ds_form, other, stance):
    """Membership test of the planner's double-support region at sample 0 of a horizon that starts
    in double support between `other` (f_-1) and `stance` (f_0): per-axis rows and 2-D rows."""
    M = 3
    sched = schedule(0, 5, 1, 16, M)
    assert bool(sched.double[0]) and int(sched.foot[0]) == 0
    F = jnp.asarray(np.concatenate([other[None], stance[None], np.zeros((M, 2))]))
    axes = []
    for a in range(2):
        ref, lo, hi, active = constraints.cop_reference(
            sched, ss_lo=LO[a], ss_hi=HI[a], ds_half=float(np.asarray(P.ds_midpoint)[a]), ds_form=ds_form, M=M,
            dtype=F.dtype, feet_axis=F[:, a])
        axes.append((float(ref[0] @ F[:, a]), float(lo[0]), float(hi[0]), bool(active[0])))
    dirs = []
    if constraints.coupled_directions(ds_form):
        ds, mid, _ = constraints.coupled_geometry(sched, F, P, ds_form, M)
        centre = np.asarray(mid[0] @ F)
        dirs = [(np.asarray(u[0]), float(lo[0]), float(hi[0])) for u, lo, hi in ds]

    def inside(p, tol=0.0):
        ok = all(lo - tol <= p[a] - c <= hi + tol for a, (c, lo, hi, act) in enumerate(axes) if act)
        return ok and all(lo - tol <= u @ (p - centre) <= hi + tol for u, lo, hi in dirs)

    return inside


def test_hull_form_rows_are_the_feet_hull():
    """The "hull" form's rows (per-axis box around both feet and the slab across the foot line)
    hold the points of scipy's hull: 200 random foot pairs x 50 points, every point farther than
    HULL_SLAB_INSET + 1e-9 m from the boundary classified alike (the slab lies HULL_SLAB_INSET
    inside the hull's two edges along the foot line; its bounds are checked exactly below)."""
    rng = np.random.default_rng(1)
    band = constraints.HULL_SLAB_INSET + 1e-9
    checked = 0
    for _ in range(200):
        other, stance = random_feet(rng)
        eq = feet_hull(other, stance)
        inside = _rows_at_first_sample("hull", other, stance)
        for _ in range(50):
            p = 0.5 * (other + stance) + rng.uniform(-0.35, 0.35, 2)
            e = outside(eq, p)
            if abs(e) > band:
                assert inside(p) == (e < 0), (other, stance, p, e)
                checked += 1
    assert checked > 9000


def test_hull_slab_is_the_foot_box_support_less_the_inset():
    """The slab's bounds across the foot line: the foot box's extent along n_hat (its corners'
    smallest and largest n_hat . q), each HULL_SLAB_INSET inside; n_hat is perpendicular to the feet."""
    rng = np.random.default_rng(3)
    corners = np.array([[x, y] for x in (LO[0], HI[0]) for y in (LO[1], HI[1])])
    for _ in range(50):
        other, stance = random_feet(rng)
        F = jnp.asarray(np.concatenate([other[None], stance[None], np.zeros((3, 2))]))
        (n, lo, hi), = constraints.coupled_geometry(schedule(0, 5, 1, 16, 3), F, P, "hull", 3)[0]
        n, lo, hi = np.asarray(n[0]), float(lo[0]), float(hi[0])
        # (unit to 1e-10: the line length is regularised, sqrt(|d|^2 + 1e-12))
        assert abs(n @ (stance - other)) < 1e-12 and abs(np.linalg.norm(n) - 1) < 1e-10
        proj = corners @ n
        assert lo == pytest.approx(proj.min() + constraints.HULL_SLAB_INSET, abs=1e-12)
        assert hi == pytest.approx(proj.max() - constraints.HULL_SLAB_INSET, abs=1e-12)


def test_rotated_box_reaches_outside_the_feet_where_they_are_diagonal():
    """The paper's rotated box (eqs. 17-20) with the default margins (0.06, 0.04) m equals the hull
    for feet side by side, but its corners lie up to 3.2 cm outside the feet's hull for a
    (0.3, 0.2) m foot offset; the midpoint box (eq. 22) always lies inside."""

    def corners_excess(ds_form, other, stance):
        sched = schedule(0, 5, 1, 16, 3)
        F = jnp.asarray(np.concatenate([other[None], stance[None], np.zeros((3, 2))]))
        eq = feet_hull(other, stance)
        if ds_form == "midpoint":
            half = np.asarray(P.ds_midpoint)
            mid = 0.5 * (other + stance)
            pts = [mid + np.array([sx * half[0], sy * half[1]]) for sx in (-1, 1) for sy in (-1, 1)]
        else:
            (n, n_lo, n_hi), (t, t_lo, t_hi) = [(np.asarray(u[0]), float(lo[0]), float(hi[0]))
                                                for u, lo, hi in constraints.coupled_geometry(sched, F, P, ds_form, 3)[0]]
            mid = 0.5 * (other + stance)
            pts = [mid + a * t + b * n for a in (t_lo, t_hi) for b in (n_lo, n_hi)]
        return max(outside(eq, p) for p in pts)

    side_by_side = (np.array([0.0, 0.1]), np.array([0.0, -0.1]))
    diagonal = (np.array([0.0, 0.1]), np.array([0.3, -0.1]))
    assert corners_excess("rotated", *side_by_side) < 1e-12
    assert corners_excess("rotated", *diagonal) == pytest.approx(0.0321, abs=5e-4)
    rng = np.random.default_rng(2)
    for _ in range(100):
        assert corners_excess("midpoint", *random_feet(rng)) < 1e-12
