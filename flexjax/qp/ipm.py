"""The dense backend of the interior point method (`flexjax.qp.interior_point`) for

    minimise 1/2 z^T H z + g^T z   subject to   G z <= h,

with H symmetric positive definite, held densely (the condensed MPC QP): every iteration factors
H + G^T diag(lambda / s) G once by Cholesky and solves twice (predictor, corrector); the products
with G exploit its `Layout`.

Polishing: the IPM ends at a point of the central path (every s_i lam_i ~ mu > 0), and the flexjax
QPs are badly conditioned (Hessian eigenvalues from 1e-4 to 1e7, KKT condition number ~1e13): near
convergence the Cholesky of H + G^T diag(lam / s) G breaks down, and the weakly weighted variables
(step durations, last footholds) can still be off by 1e-4 when the scaled residuals pass. So the
solve ends with a fixed-cost polish (`polish`): it takes the active set that the IPM identified
(lam_i > s_i), solves the equality-constrained QP on it exactly (regularised KKT system plus
iterative refinement), corrects the active set a few times (primal-dual active-set updates) and
keeps whichever point has the smallest KKT residual. Its cost is one Cholesky per pass, as one IPM
iteration.

Robustness: non-finite input is replaced by a trivial problem and reported as BAD_INPUT; slacks and
multipliers are floored; H is regularised by a tiny multiple of the identity. Every matrix product
uses precision HIGHEST (no TF32 on GPU).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from flexjax.qp import active_set, interior_point
from flexjax.qp.interior_point import converged, scaled_error
from flexjax.qp.rows import Layout, Rows

HIGHEST = jax.lax.Precision.HIGHEST


def _mv(A, x):
    return jnp.matmul(A, x, precision=HIGHEST)


def sanitise(H, g, G, h, valid=True):
    """(finite, H, g, G, h): non-finite QP data (or `valid` false) replaced by the trivial problem
    H = I, g = 0, G = 0, h = 1."""
    n = H.shape[0]
    finite = (
        jnp.all(jnp.isfinite(H)) & jnp.all(jnp.isfinite(g)) & jnp.all(jnp.isfinite(G)) & jnp.all(jnp.isfinite(h))
    ) & valid
    H = jnp.where(finite, H, jnp.eye(n, dtype=H.dtype))
    return finite, H, jnp.where(finite, g, 0.0), jnp.where(finite, G, 0.0), jnp.where(finite, h, 1.0)


def _parts(H, g, rows: Rows, h, z, s, lam, terms: bool = False):
    """(rd (n,), rp (m,), mu, tz, tp): dual and primal residuals, mean complementarity and, with
    `terms`, the sizes of the terms each residual sums, tz = max(|H z|, |G|^T |lam|) (n,) and
    tp = |G| |z| (m,) (else None)."""
    Hz = _mv(H, z)
    rd = Hz + g + rows.rmv(lam)
    rp = rows.mv(z) + s - h
    mu = jnp.dot(s, lam) / s.shape[0]
    if not terms:
        return rd, rp, mu, None, None
    return rd, rp, mu, jnp.maximum(jnp.abs(Hz), rows.abs_rmv(jnp.abs(lam))), rows.abs_mv(jnp.abs(z))


def _scales(g, h, tz=None, tp=None):
    """(dscale, pscale) the residuals are judged against (see `kkt_error`)."""
    dscale, pscale = 1.0 + jnp.max(jnp.abs(g)), 1.0 + jnp.max(jnp.abs(h))
    if tz is not None:
        dscale = jnp.maximum(dscale, 1.0 + jnp.max(tz))
        pscale = jnp.maximum(pscale, 1.0 + jnp.max(tp))
    return dscale, pscale


def _residuals(H, g, rows: Rows, h, z, s, lam, terms: bool = False):
    """(rd, rp, mu, dscale, pscale): `_parts` with the scales of `_scales`."""
    rd, rp, mu, tz, tp = _parts(H, g, rows, h, z, s, lam, terms)
    return (rd, rp, mu) + _scales(g, h, tz, tp)


def solve(H, g, G, h, *, iterations: int = 40, tol: float = 1e-9, init=None, layout: Layout = Layout()):
    """Solve one QP (vmap for a batch).

    Args:
        H: (n, n) symmetric positive definite. g: (n,). G: (m, n). h: (m,).
        iterations: static cap on the number of interior-point iterations.
        tol: tolerance on residuals relative to 1 + |g|_inf (dual) and 1 + |h|_inf (primal); the
            average complementarity must fall below tol * 1e-3.
        init: optional (n,) warm start of the primal variable (ignored unless finite; the slacks
            then start at max(h - G z, 1e-2): `flexjax.qp.interior_point.start`).
        layout: static `flexjax.qp.rows.Layout` of G (two-sided rows, column blocks) that the
            products with G exploit; an instance whose G does not have it is reported BAD_INPUT.

    Returns:
        (z (n,), lam (m,), s (m,), status ()) with status a `Status` code. Outputs are finite for any
        input. Not differentiable by itself: `flexjax.qp.solve_qp` wraps it with implicit gradients.
        The point returned is the polished one when polishing improved the KKT error (then s_i = 0
        exactly on active rows and lam_i = 0 off them), else the best IPM iterate.
    """
    dtype = jnp.result_type(H, g, G, h, float)
    n, m = H.shape[0], G.shape[0]
    finite, H, g, G, h = sanitise(H, g, G, h, Rows(G, layout).conforms())
    single = dtype == jnp.float32
    # float32: iterate on the equilibrated problem (unit diagonal of H, unit inf-norm rows of G);
    # unscaled, the float32 IPM stalls on MAX_ITERATIONS (measured on the DCM-coordinate QPs: 29 of
    # 64, median rel err 8e-3; scaled: 2.9e-6). The loop stops only when both the original and the
    # scaled problem pass, and the status is judged on the original. float64 iterates unscaled
    # (it does not stall without the scaling).
    H0, g0, G0, h0 = H, g, G, h
    if single:
        (H, g, G, h), (dvar, drow) = equilibrated(H, g, G, h)
    else:
        dvar, drow = jnp.ones((n,), dtype), jnp.ones((m,), dtype)
    eps = jnp.finfo(dtype).eps
    reg = 1e3 * eps * (1.0 + jnp.max(jnp.abs(jnp.diag(H))))
    Hr = H + reg * jnp.eye(n, dtype=dtype)
    rows = Rows(G, layout)
    rows0 = Rows(G0, layout) if single else rows
    tol = jnp.maximum(tol, 100.0 * eps)  # float32 cannot reach float64 tolerances

    def residuals(z, s, lam):
        rd, rp, mu, tz, tp = _parts(H, g, rows, h, z, s, lam, terms=single)
        return rd, rp, mu, (tz, tp)

    def judge(rd, rp, mu, terms):
        dscale, pscale = _scales(g, h, *terms)
        conv = converged(rd, rp, mu, dscale, pscale, tol)
        err = scaled_error(rd, rp, mu, dscale, pscale)
        if single:
            # and the original problem (z0 = dvar z, lam0 = drow lam, s0 = s / drow): its dual
            # residual and term sizes are the scaled ones / dvar, its primal ones / drow, mu is
            # the same; derived, not recomputed with G0 and H0
            tz, tp = terms
            rd0, rp0 = rd / dvar, rp / drow
            dscale0, pscale0 = _scales(g0, h0, tz / dvar, tp / drow)
            conv = conv & converged(rd0, rp0, mu, dscale0, pscale0, tol)
            err = jnp.maximum(err, scaled_error(rd0, rp0, mu, dscale0, pscale0))
        return conv, err

    def factor(W):
        K = Hr + rows.gram(W)
        if single:
            # float32: near convergence W spans ~1e-8..1e13 and the Cholesky of K breaks down
            # before the active set is clear; a relative diagonal shift keeps it factorable (an
            # inexact Newton step; the polish makes the final point exact).
            K = K + 1e-7 * jnp.diag(jnp.diag(K))
        return jnp.linalg.cholesky(K)

    def newton(L, rd, rp, _, rc, s, lam):
        # (H + G^T W G) dz = -rd + G^T ((rc - lam * rp) / s)
        rhs = -rd + rows.rmv((rc - lam * rp) / s)
        dz = jax.scipy.linalg.cho_solve((L, True), rhs)
        ds = -rp - rows.mv(dz)
        dlam = (-rc - lam * ds) / s
        return dz, ds, dlam

    # Initial point: unconstrained minimiser (or warm start), slack pushed into the interior.
    L0 = jnp.linalg.cholesky(Hr)
    z0 = jax.scipy.linalg.cho_solve((L0, True), -g)
    warm = jnp.array(False)
    if init is not None:
        warm = jnp.all(jnp.isfinite(init))
        z0 = jnp.where(warm, jnp.asarray(init, dtype) / dvar, z0)
    G_max = jnp.max(jnp.abs(G))
    s0, lam0 = interior_point.start(h - rows.mv(z0), warm, jnp.max(jnp.abs(g)), G_max, dtype)
    # float32 (0.95 of the step to the boundary, and centrality) keeps every s_i lam_i >= 1e-2 mu:
    # else a few products collapse long before mu does and W = lam / s overflows the factorisation
    best, lam_last = interior_point.iterate(interior_point.KKT(residuals, judge, factor, newton), z0, s0, lam0,
                                            iterations=iterations, fraction=0.95 if single else 0.99,
                                            centrality=single)
    certificate = interior_point.infeasible(lam_last, rows.rmv, h, G_max)
    z, s, lam = polish(H, g, G, h, *best[:3], accept=tol, layout=layout)
    if single:  # back to the original problem: z = D x, lam = E lam_s, s = s_s / E
        z, s, lam = dvar * z, s / drow, drow * lam
        H, g, G, h = H0, g0, G0, h0
    rd, rp, mu, dscale, pscale = _residuals(H, g, rows0, h, z, s, lam, terms=single)
    status = interior_point.status(finite, converged(rd, rp, mu, dscale, pscale, tol), certificate)
    zero = ~finite
    return (
        jnp.where(zero, 0.0, z),
        jnp.where(zero, 0.0, lam),
        jnp.where(zero, 0.0, s),
        status,
    )


def equilibrate(H, G):
    """(d (n,), e (m,)): Jacobi scaling of the variables (d = diag(H)^-1/2) and inf-norm scaling of
    the rows of G D, so that D H D has unit diagonal and E G D unit rows (zero rows keep 1)."""
    dH = jnp.diag(H)
    d = 1.0 / jnp.sqrt(jnp.where(jnp.isfinite(dH) & (dH > 0), dH, 1.0))
    row = jnp.max(jnp.abs(G * d[None, :]), axis=1)
    return d, 1.0 / jnp.where(row > 0, row, 1.0)


def equilibrated(H, g, G, h):
    """((D H D, D g, E G D, E h), (d, e)): the QP in the variables x = z / d with rows scaled by e
    (`equilibrate`); its solution maps back as z = d x, lam = e lam_s, s = s_s / e."""
    d, e = equilibrate(H, G)
    return (d[:, None] * H * d[None, :], d * g, e[:, None] * G * d[None, :], e * h), (d, e)


def kkt_error(H, g, G, h, z, s, lam, *, layout: Layout = Layout()):
    """Scaled KKT error of (z, s, lam): the solve's convergence test is `kkt_error <= tol`.

    max(|H z + g + G^T lam|_inf / dscale, |G z + s - h|_inf / pscale, 1e3 mu) with
    mu = mean(s * lam); inf where anything is non-finite. float64: dscale = 1 + |g|_inf and
    pscale = 1 + |h|_inf. float32: each scale is the larger of that and the size of the terms its
    residual sums, dscale >= 1 + max(|H z|_inf, ||G|^T |lam||_inf) and pscale >= 1 + ||G| |z||_inf,
    so rounding is judged relative to them (a backward-error test): on nearly dependent active
    rows the multipliers reach ~1e5 and cancel to |G^T lam| ~ 60, and rows of norm ~1e2 multiply
    the rounding of z, so float32 cannot resolve either residual below ~1e-7 of its terms although
    z is accurate to ~1e-5 (measured against float64 solutions in tests/test_qp.py).
    `layout`: see `flexjax.qp.rows` (G may also be a `Rows`).
    """
    terms = jnp.result_type(H) == jnp.float32
    rd, rp, mu, dscale, pscale = _residuals(H, g, G if isinstance(G, Rows) else Rows(G, layout), h, z, s, lam, terms)
    ok = jnp.all(jnp.isfinite(z)) & jnp.all(jnp.isfinite(s)) & jnp.all(jnp.isfinite(lam))
    return jnp.where(ok, scaled_error(rd, rp, mu, dscale, pscale), jnp.inf)


#: The dense EQP's regularisation (`equality_qp`'s delta): the first try, and the largest that a set whose
#: refinement does not converge is retried with, ten times larger per retry (`polish`, and the backward pass
#: of `flexjax.qp.solve`).
EQP_DELTA = 1e-9
EQP_DELTA_MAX = 1e-7


def equality_qp(Hs, gs, Gs, hs, active, delta=EQP_DELTA, *, refine: int = 30, layout: Layout = Layout()):
    """The equality-constrained QP (EQP)  min 1/2 x^T Hs x + gs^T x  s.t.  Gs_A x = hs_A  on the rows
    `active` (m,) bool of an equilibrated problem (`equilibrated`: unit diagonal of Hs, unit rows of Gs):
    its KKT system  Hs x + Gs_A^T y = -gs,  Gs_A x = hs_A.

    float64: the regularised system (Hs + Gs_A^T Gs_A / delta) x = ... (one Cholesky) and up to
    `refine` + 1 steps of iterative refinement on the unregularised KKT residual, stopping once a
    correction is at rounding level or has stalled at a floor of at most 1e-10 relative. float32:
    an LU of the exact KKT system with up to `refine` steps of refinement (delta unused).

    Returns (x (n,), y (m,) the multipliers, zero off A, converged ()): converged is False where the
    float64 refinement did not converge (the regularised matrix too badly conditioned for its
    Cholesky: a larger delta may do). Rows of A that contradict each other are met in the
    least-squares sense of the regularisation.
    """
    if Hs.dtype == jnp.float32:
        return _eqp_lu(Hs, gs, Gs, hs, active, refine, layout)
    return _eqp_cholesky(Hs, gs, Gs, hs, active, delta, refine, layout)


def _eqp_cholesky(Hs, gs, Gs, hs, active, delta, refine, layout):
    """`equality_qp` in float64."""
    dtype = Hs.dtype
    srows = Rows(Gs, layout)
    tiny = 10.0 * float(jnp.finfo(dtype).eps)
    a = active.astype(dtype)
    L = jnp.linalg.cholesky(Hs + srows.gram(a) / delta)  # G_A^T G_A = G_s^T diag(a) G_s

    def refinement(carry):
        i, x, y, _, _, prev = carry
        r1 = -gs - _mv(Hs, x) - srows.rmv(a * y)
        r2 = a * (hs - srows.mv(x))
        dx = jax.scipy.linalg.cho_solve((L, True), r1 + srows.rmv(a * r2) / delta)
        dy = a * (a * srows.mv(dx) - r2) / delta
        x_n, y_n = x + dx, y + dy
        # the correction's size relative to the iterate; converged once it is at rounding level,
        # or once it has stalled at a floor above that (at most 1e-10 and not half the last
        # one); stop then, or when it stops being finite. Measured (64 random Herdt-size QPs,
        # 97 EQPs), with rounding level alone: 78 of them contracted to a floor of 1e-13..1e-12
        # within 4-12 steps and wandered there until the cap (31 steps, 26.8 on average); and
        # 10 of the 64 polishes, whose first set lacked one row (a candidate worse than the
        # IPM point), took such an unconverged pass for a failed Cholesky and retried the set
        # with delta 1e-8 and 1e-7 (31 slowly contracting steps) before adding the row. With
        # the stall test: 9.1 steps per EQP on average (max 15), 1.17 passes (max 2, against 4).
        size = jnp.maximum(jnp.max(jnp.abs(dx)) / (1.0 + jnp.max(jnp.abs(x_n))),
                           jnp.max(jnp.abs(dy)) / (1.0 + jnp.max(jnp.abs(y_n))))
        small = size <= tiny
        stalled = (size <= 1e-10) & (size >= 0.5 * prev)
        ok = jnp.all(jnp.isfinite(x_n)) & jnp.all(jnp.isfinite(y_n))
        done = small | stalled
        return i + 1, jnp.where(ok, x_n, x), jnp.where(ok, y_n, y), done | ~ok, done & ok, size

    def more(carry):
        i, _, _, stop, _, _ = carry
        return (i <= refine) & ~stop

    zero = jnp.zeros((), jnp.int32)
    init = (zero, jnp.zeros_like(gs), jnp.zeros_like(hs), False, False, jnp.asarray(jnp.inf, dtype))
    _, x, y, _, converged, _ = jax.lax.while_loop(more, refinement, init)
    return x, y, converged


def _eqp_lu(Hs, gs, Gs, hs, active, refine, layout):
    """`equality_qp` in float32."""
    dtype = Hs.dtype
    srows = Rows(Gs, layout)
    tiny = 10.0 * float(jnp.finfo(dtype).eps)
    # float32: the regularised Cholesky + refinement of `eqp` contracts at delta / (delta +
    # sigma) with sigma down to ~1e-8, i.e. not at all for delta = 1e-5; an LU of the exact
    # KKT system (inactive rows pinned to y_i = 0) plus iterative refinement is accurate. On
    # nearly dependent active rows (multipliers ~1e5) the refinement contracts slowly: with 2
    # steps a float32 plan's step duration was off by 1.3e-4 s, with 5 by < 1e-5 s (measured),
    # so it runs to rounding level (at most `refine` steps; no stall test, unlike `eqp`).
    # Two-sided rows (mirrored layout, G_s = [A_s; -A_s]): one KKT row per pair, signed by its
    # active side (the upper one if both are; that happens only for lo = hi, where the two rows
    # are dependent), so the system has n + m/2 rows instead of n + m: a quarter of the LU's
    # work (measured at the Herdt size under vmap: with n + m rows the polish took 10.5 of 11.9 ms
    # per instance).
    if layout.mirrored:
        k = srows.k
        up, low = active[:k], active[k:] & ~active[:k]
        a = (up | low).astype(dtype)
        Ga = jnp.where(up, 1.0, -1.0)[:, None] * srows.B * a[:, None]
        ha = jnp.where(up, hs[:k], hs[k:])
    else:
        a = active.astype(dtype)
        Ga, ha = Gs * a[:, None], hs
    K = jnp.block([[Hs, Ga.T], [Ga, -jnp.diag(1.0 - a)]])
    rhs = jnp.concatenate([-gs, a * ha])
    lu = jax.scipy.linalg.lu_factor(K)

    def refinement(carry):
        i, w, _ = carry
        dw = jax.scipy.linalg.lu_solve(lu, rhs - _mv(K, w))
        w_n = w + dw
        ok = jnp.all(jnp.isfinite(w_n))
        small = jnp.max(jnp.abs(dw)) <= tiny * (1.0 + jnp.max(jnp.abs(w_n)))
        return i + 1, jnp.where(ok, w_n, w), small | ~ok

    def more(carry):
        i, _, stop = carry
        return (i < refine) & ~stop

    w0 = jax.scipy.linalg.lu_solve(lu, rhs)
    _, w, _ = jax.lax.while_loop(more, refinement, (jnp.zeros((), jnp.int32), w0, False))
    n_ = Hs.shape[0]
    y = w[n_:]
    if layout.mirrored:  # back to one multiplier per row of G
        y = jnp.concatenate([jnp.where(up, y, 0.0), jnp.where(low, y, 0.0)])
    return w[:n_], y, jnp.array(True)  # no delta to retry with


def polish(H, g, G, h, z, s, lam, *, passes: int | None = None, refine: int = 30, delta: float = EQP_DELTA,
           delta_max: float = EQP_DELTA_MAX, accept=0.0, layout: Layout = Layout()):
    """Active-set polishing of an approximate solution (z (n,), s (m,), lam (m,)) of the QP: the
    driver `flexjax.qp.active_set.polish` over this module's EQP solve.

    Starting from the active set A = {i : lam_i - lam_i' > s_i} (i' the other side of a two-sided
    row, lam_i' = 0 without one), each of the `passes` (static) solves the EQP on A
    (`equality_qp`, in the Jacobi-scaled space of `equilibrated`), then updates
    A <- {i : y_i + (G x - h)_i > 0} (a primal-dual active-set step: add violated rows, drop
    negative multipliers); a pass that leaves A unchanged is the last. In float32 the update is
    guarded against cycles (`flexjax.qp.active_set`). A pass whose refinement does not converge
    and whose candidate is no better than the best so far is repeated on the same A with delta
    ten times larger, up to `delta_max`. Candidates get s_i = 0 on the rows of A with y_i > 0
    (exact complementarity) and lam_i = max(y_i, 0).

    Returns (z, s, lam): whichever of the input and the candidates has the smallest `kkt_error`, so
    polishing never makes a solution worse (a wrong active set, a failed factorisation or an
    infeasible problem just keep the input), except that a fixed point of the update is returned
    whenever its error is at most max(the input's, `accept`) (the float32 error cannot tell a set
    with one wrong row from the optimum's). `delta`, `delta_max`: static floats.
    """
    dtype = H.dtype
    single = dtype == jnp.float32
    eps = float(jnp.finfo(dtype).eps)
    if passes is None:
        # float32 starts from a cruder IPM point (it stalls at mu ~ 1e-5..1e-3 with 1-5 rows of
        # the active set wrong). Measured on the 64 states of the float32 accuracy test: 3 passes
        # leave 1 state at 1.6e-4 relative error, 4 or more none above 1.4e-5; one of them needs
        # 7-12 passes: 6 leave it MAX_ITERATIONS at 1.7e-3, 12 give SOLVED at 3.0e-5. The loop ends at the first fixed
        # point, so the cap costs only where it is needed.
        # float64: the loop ends at the first fixed point (2-3 passes on most QPs); a start from
        # a wrong active set whose refinement fails can spend 2 retries with a larger delta
        # first (measured: a herdt QP then needed 8 passes to its fixed point).
        # float32 breaks the step's cycles (below); of the 3 bench states (Herdt size) whose step
        # cycles without that, one reaches its fixed point only in the 12th pass: 16 leave room.
        passes = 8 if dtype == jnp.float64 else 16
    # delta (float64): small enough that refinement contracts (rate ~ delta / (delta + sigma) with
    # sigma the smallest eigenvalue of the scaled G_A H^-1 G_A^T, down to ~1e-8 on the flexjax
    # QPs), large enough for a stable Cholesky (1e-10 breaks down now and then under vmap).
    # On one paper-size QP (240 active rows, sigma 2.9e-7) 1e-9 leaves the Cholesky too
    # inexact for refinement to converge and 1e-8 or 1e-7 solve it: the retries above.
    floor = eps * (1.0 + jnp.max(jnp.abs(h)))
    (Hs, gs, Gs, hs), (d, e) = equilibrated(H, g, G, h)
    rows = Rows(G, layout)
    srows = Rows(Gs, layout)  # G_s = diag(e) G diag(d); G_A = diag(a) G_s for the active set a

    def solve_set(code, attempt):
        active = code.astype(bool)
        # a retried set (its refinement did not converge) takes delta ten times larger per retry
        xs, ys, converged = equality_qp(Hs, gs, Gs, hs, active, delta * 10.0 ** attempt.astype(dtype),
                                        refine=refine, layout=layout)
        zp = d * xs
        lp = jnp.maximum(e * ys, 0.0)
        sp = jnp.where(active & (ys > 0), 0.0, jnp.maximum(h - rows.mv(zp), floor))
        excess = srows.mv(xs) - hs  # the scaled rows' violation
        return active_set.Candidate((zp, sp, lp), kkt_error(H, g, rows, h, zp, sp, lp),
                                    ((ys + excess) > 0).astype(jnp.int8), jnp.where(active, jnp.abs(ys), excess),
                                    converged)

    # Initial active set. Two-sided rows (mirrored layout) net their multipliers first: an IPM
    # stalled at a large mu (float32) can hold both sides of a pair at lam_i > s_i with lam_i
    # nearly equal, and both sides active make the KKT matrix singular (measured: up to 21
    # such pairs on a float32 state, whose polish then failed every pass).
    net = lam - rows.opposite(lam)
    # float32 solves the exact KKT system (no delta to retry with) and guards against cycles
    retries = 0 if single else max(0, math.floor(math.log10(delta_max / delta) + 1e-6))
    (z, s, lam), _ = active_set.polish(solve_set, (z, s, lam), kkt_error(H, g, rows, h, z, s, lam), net > s,
                                       passes=passes, accept=accept, break_cycles=single, retries=retries)
    return z, s, lam
