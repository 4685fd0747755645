"""Linear inequality constraints G z <= h of the flexible MPC (eqs. 14-25).

Per axis (1-D, shared by x and y):
  * CoP in the support region at every sample (eq. 16 in single support; in double support the
    midpoint box of eq. 22, the box around both feet for the "hull" form, or the single-support
    box of the new stance foot for the "coincide" form of Fig. 6c). Rows of samples that are
    constrained by the rotated 2-D form instead are inactive (zero row, h = 1).
  * step length (eq. 23) and lateral no-crossing (eq. 24) as bounds on f_i - f_{i-1};
  * step duration (eq. 25) with the robot's minimum step time: t_min <= T_step <= clip(Delta_d /
    |c_dot_0|, t_min, t_max). When eq. 25 alone would demand a step faster than t_min, it is
    relaxed to t_min (the robot cannot step faster); the plan then reaches the step limit anyway.

Coupled (2-D): the rotated double-support box of eqs. (17)-(20), or the slab across the foot line
that with the per-axis box makes the feet's convex hull ("hull"). Eq. (20) is bilinear (CoP times
future foot positions). We keep it convex by fixing the foot-line direction and length to the
previous plan's footholds (exact for the current double support, whose feet are both known),
while the box's position follows the decision footholds linearly.
"""

from __future__ import annotations

import jax.numpy as jnp

from flexjax import support
from flexjax.condensed import AxisMaps, step_time_row
from flexjax.phases import Schedule


def _rows(A, b, lo, hi, active):
    """lo <= A z + b <= hi as [A; -A] z <= [hi - b; b - lo]; inactive rows become 0 <= 1."""
    act = active.astype(A.dtype)
    G = jnp.concatenate([A * act[:, None], -A * act[:, None]], axis=0)
    h = jnp.concatenate(
        [jnp.where(active, hi - b, 1.0), jnp.where(active, b - lo, 1.0)]
    )
    return G, h


def mirrored_order(sizes):
    """Row permutation (numpy, static) of blocks stacked in order, each two-sided [A_b; -A_b] with
    the given (even) row counts, that puts every block's upper half first and all lower halves
    after, in the same order: the stacked G becomes [A; -A]."""
    import numpy as np

    upper, lower, offset = [], [], 0
    for size in sizes:
        if size % 2:
            raise ValueError(f"two-sided blocks have an even number of rows, got {size}")
        upper.append(offset + np.arange(size // 2))
        lower.append(offset + size // 2 + np.arange(size // 2))
        offset += size
    return np.concatenate(upper + lower)


def fixed_feet(state, dtype=None):
    """(M + 2, 2) footholds [f_{-1}, f_0, f_1..f_M] [m] that fix the double-support geometry of the
    2-D rows (eq. 20) and of the hull's extent: the other and stance foot (exact) and the previous
    plan's footholds `state.feet_plan`. Differentiable like any input (the geometry is a smooth
    function of them away from coincident feet and, for the hull's span, equal coordinates)."""
    F = jnp.concatenate([state.other[None], state.stance[None], state.feet_plan], axis=0)
    return F if dtype is None else F.astype(dtype)


def coupled_directions(ds_form: str) -> int:
    """Number of 2-D directions constrained at each double-support sample (static): the rotated
    box bounds two (across and along the foot line), the hull one (across the foot line; the
    per-axis rows bound the rest), the other forms none."""
    return {"rotated": 2, "hull": 1}.get(ds_form, 0)


def cop_reference(sched: Schedule, *, ss_lo, ss_hi, ds_half, ds_form: str, M: int, dtype, feet_axis=None):
    """What the CoP rows of one axis bound, independent of the trajectory's parametrisation:
    lo_j <= p_j - ref_j . F <= hi_j where active_j, with F = [f_{-1}, f_0, f_1..f_M].

    In double support: the midpoint box of eq. (22) ("midpoint"); the box of the two feet's
    boxes around their midpoint, its half-span |f_i - f_{i-1}| / 2 wider than one foot's on each
    side ("hull"; the span from `feet_axis` (M + 2,), this axis' column of `fixed_feet`); no row
    ("rotated": the 2-D rows bound it); the new stance foot's box ("coincide").

    Returns ref (N, M + 2), lo (N,), hi (N,), active (N,) bool; `cop_axis` maps them to rows of z."""
    idx = jnp.arange(M + 2)
    newest = (idx[None, :] == sched.foot[:, None] + 1).astype(dtype)  # f_i
    previous = (idx[None, :] == sched.foot[:, None]).astype(dtype)  # f_{i-1}
    ds = sched.double
    if ds_form in ("midpoint", "hull"):
        ref = jnp.where(ds[:, None], 0.5 * (newest + previous), newest)
        if ds_form == "midpoint":
            ds_lo, ds_hi = -ds_half, ds_half
        else:
            F = jnp.asarray(feet_axis, dtype)
            half_span = 0.5 * jnp.abs(F[sched.foot + 1] - F[sched.foot])
            ds_lo, ds_hi = ss_lo - half_span, ss_hi + half_span
        lo = jnp.where(ds, ds_lo, ss_lo)
        hi = jnp.where(ds, ds_hi, ss_hi)
        active = jnp.ones_like(ds)
    else:
        ref = newest
        lo = jnp.full(sched.foot.shape, ss_lo, dtype)
        hi = jnp.full(sched.foot.shape, ss_hi, dtype)
        active = ~ds if ds_form == "rotated" else jnp.ones_like(ds)
    return ref, lo.astype(dtype), hi.astype(dtype), active


def cop_axis(maps: AxisMaps, ref, lo, hi, active):
    """CoP rows of one axis (2N rows) in the axis' decision variables: the rows `cop_reference`
    describes (ref (N, M + 2), lo, hi (N,), active (N,) bool) through `maps`."""
    A = maps.cop_A - ref @ maps.feet_A
    b = maps.cop_b - ref @ maps.feet_b
    return _rows(A, b, lo, hi, active)


def steps_axis(maps: AxisMaps, *, lo, hi):
    """Step rows of one axis (2M rows): lo_i <= f_i - f_{i-1} <= hi_i (eqs. 23, 24).

    lo, hi: (M,) bounds [m]; on y they alternate with the side of each step, e.g.
    [Delta_min, Delta_dy] for a step to the left and [-Delta_dy, -Delta_min] to the right.
    """
    A = maps.feet_A[2:] - maps.feet_A[1:-1]
    b = maps.feet_b[2:] - maps.feet_b[1:-1]
    return _rows(A, b, lo, hi, jnp.ones(lo.shape, bool))


def step_time_axis(maps: AxisMaps, *, lo, hi, active, N: int, M: int):
    """Step-duration rows of one axis (2 rows): lo <= T_step <= hi (eq. 25 and t_min)."""
    dtype = maps.cop_A.dtype
    A = step_time_row(N, M, dtype)[None, :]
    return _rows(A, jnp.zeros((1,), dtype), jnp.reshape(lo, (1,)), jnp.reshape(hi, (1,)),
                 jnp.reshape(active, (1,)))


HULL_SLAB_INSET = 1e-4  # [m] the "hull" form's slab lies this far inside the exact hull (see coupled_geometry)


def coupled_geometry(sched: Schedule, feet_fixed, params, ds_form: str, M: int):
    """The 2-D double-support rows at every sample, independent of the trajectory's
    parametrisation: for each direction (u_hat (N, 2), lo (N,), hi (N,)),
    lo_j <= u_hat_j . (p_j - mid_j . F) <= hi_j where `active` (the 2-D CoP p_j, F the extended
    footholds of each axis, mid_j . F the midpoint of the feet f_{i-1}, f_i).

    "rotated" (eqs. 17-20): the box in the foot line's frame, `params.ds_rotated` = (half-width
    across the line, margin beyond each foot along it) [m]. "hull": the convex hull of the two
    feet's boxes (eq. 14's box around each foot) is the axis-aligned box of `cop_reference`
    intersected with one slab across the foot line, whose bounds are the foot box's support in
    that direction (the hull is the segment f_{i-1} f_i swept by the foot box, so its edges are the
    box's and two parallel to the line). The slab is `HULL_SLAB_INSET` (0.1 mm) inside the hull's
    edges, so that it never coincides with a box face (feet aligned with an axis: two identical
    active rows, whose gradient is undefined). Unlike the rotated box it never holds a CoP outside the
    feet; the rotated box's corners do where the feet are diagonal (3.2 cm outside at a (0.3, 0.2) m
    foot offset with the default margins).

    The foot line's direction and length come from `feet_fixed` (`fixed_feet`), so the rows stay
    linear in the decision footholds (eq. 20 is bilinear otherwise).

    Returns (dirs, mid (N, M + 2), active (N,) bool), `coupled_directions(ds_form)` entries in dirs.
    """
    dtype = feet_fixed.dtype
    a = feet_fixed[sched.foot]  # f_{i-1} in extended indexing is index i
    b = feet_fixed[sched.foot + 1]
    d = b - a
    length = jnp.sqrt(jnp.sum(d * d, axis=-1) + 1e-12)
    t_hat = jnp.where((length > 1e-6)[:, None], d / length[:, None], jnp.array([0.0, 1.0], dtype))
    n_hat = jnp.stack([-t_hat[:, 1], t_hat[:, 0]], axis=-1)
    idx = jnp.arange(M + 2)
    mid_w = 0.5 * ((idx[None, :] == sched.foot[:, None]) + (idx[None, :] == sched.foot[:, None] + 1)).astype(dtype)
    if ds_form == "rotated":
        m = jnp.asarray(params.ds_rotated, dtype)
        half_t = 0.5 * length + m[1]
        dirs = ((n_hat, jnp.full(length.shape, -m[0], dtype), jnp.full(length.shape, m[0], dtype)),
                (t_hat, -half_t, half_t))
    elif ds_form == "hull":
        box = [jnp.asarray(b, dtype) for b in support.foot_box(params)]
        # the foot box's extent along n_hat, less HULL_SLAB_INSET: with the feet aligned with an axis
        # the exact slab is a face of the box, two identical rows active together, and the KKT
        # system of the gradient singular
        lo = -support.box_support(-n_hat, *box) + HULL_SLAB_INSET
        hi = support.box_support(n_hat, *box) - HULL_SLAB_INSET
        dirs = ((n_hat, lo, hi),)
    else:
        raise ValueError(f"ds_form {ds_form!r} has no 2-D double-support rows")
    return dirs, mid_w, sched.double


def coupled_ds(maps_x: AxisMaps, maps_y: AxisMaps, dirs, mid_w, active):
    """The 2-D double-support rows that `coupled_geometry` describes (dirs, mid_w (N, M + 2),
    active (N,)), 2N rows per direction over the stacked [z_x, z_y]: eqs. (17)-(20) ("rotated") or
    the hull's slab across the foot line ("hull"). Rows are active only at double-support samples.
    """
    # CoP minus box centre, per axis: A_a z_a + b_a
    Ax = maps_x.cop_A - mid_w @ maps_x.feet_A
    bx = maps_x.cop_b - mid_w @ maps_x.feet_b
    Ay = maps_y.cop_A - mid_w @ maps_y.feet_A
    by = maps_y.cop_b - mid_w @ maps_y.feet_b
    Gs, hs = [], []
    for u_hat, lo, hi in dirs:
        A = jnp.concatenate([u_hat[:, :1] * Ax, u_hat[:, 1:] * Ay], axis=1)
        bb = u_hat[:, 0] * bx + u_hat[:, 1] * by
        G, h = _rows(A, bb, lo, hi, active)
        Gs.append(G)
        hs.append(h)
    return jnp.concatenate(Gs, axis=0), jnp.concatenate(hs)
