"""Exploratory timing, not part of the library: the cost of one interior-point iteration's linear algebra at the
paper size (T = 0.01 s, N = 150) in a stage-wise (Riccati) form, against the dense form of `flexjax.qp.ipm`.

Riccati: a backward recursion over N stages with state nx = 14 (per axis CoM position, velocity and last CoP,
plus the footholds and step durations carried as constant states) and nu = 2 inputs, 4 inequality rows per stage
entering through their barrier weights, then a forward rollout; `lax.scan`. Dense: K = H + A^T diag(w) A with
A 608 x 308 (30 % non-zero), its Cholesky and one solve, as in `flexjax.qp.ipm`. Random data of the right
shapes: this times the operations, it solves nothing. Run: python docs/experiments/riccati_cost.py
"""
import time, numpy as np, jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
N, nx, nu, nc = 150, 14, 2, 4   # 2 axes x (c, cdot, p) + feet/T params carried as states (2 x 4); 4 rows per stage
rng = np.random.default_rng(0)
A = jnp.asarray(np.eye(nx) + 0.01 * rng.standard_normal((N, nx, nx)))
B = jnp.asarray(0.01 * rng.standard_normal((N, nx, nu)))
Q = jnp.asarray(np.eye(nx)[None].repeat(N, 0)); R = jnp.asarray(np.eye(nu)[None].repeat(N, 0))
C = jnp.asarray(rng.standard_normal((N, nc, nx))); D = jnp.asarray(rng.standard_normal((N, nc, nu)))
q = jnp.asarray(rng.standard_normal((N, nx))); r = jnp.asarray(rng.standard_normal((N, nu)))
def riccati(w):   # w: (N, nc) barrier weights lam/s
    def back(carry, d):
        P, p = carry
        A_, B_, Q_, R_, C_, D_, q_, r_, w_ = d
        Qb = Q_ + C_.T @ (w_[:, None] * C_); Rb = R_ + D_.T @ (w_[:, None] * D_); Sb = D_.T @ (w_[:, None] * C_)
        Quu = Rb + B_.T @ P @ B_; Qux = Sb + B_.T @ P @ A_; Qxx = Qb + A_.T @ P @ A_
        L = jnp.linalg.cholesky(Quu)
        K = -jax.scipy.linalg.cho_solve((L, True), Qux); k = -jax.scipy.linalg.cho_solve((L, True), r_ + B_.T @ p)
        P = Qxx + Qux.T @ K; P = 0.5 * (P + P.T); p = q_ + A_.T @ p + Qux.T @ k
        return (P, p), (K, k)
    (P0, p0), (K, k) = jax.lax.scan(back, (Q[0], q[0]), (A, B, Q, R, C, D, q, r, w), reverse=True)
    x0 = -jnp.linalg.solve(P0, p0)    # free initial parameters (the footholds / T)
    def fwd(x, d):
        A_, B_, K_, k_ = d
        u = K_ @ x + k_
        return A_ @ x + B_ @ u, u
    _, u = jax.lax.scan(fwd, x0, (A, B, K, k))
    return u
n, m = 308, 1216
Gd = jnp.asarray(rng.standard_normal((m // 2, n)) * (rng.random((m // 2, n)) < 0.3)); H = jnp.eye(n)
def dense(w):
    K = H + (Gd.T * w[None, :]) @ Gd
    L = jnp.linalg.cholesky(K)
    return jax.scipy.linalg.cho_solve((L, True), jnp.ones(n))
def t(f, *a, r=20):
    jax.block_until_ready(f(*a)); ts = []
    for _ in range(r):
        t0 = time.perf_counter(); jax.block_until_ready(f(*a)); ts.append(time.perf_counter() - t0)
    return np.median(ts)
w1 = jnp.asarray(rng.random((N, nc)) + 0.1); wd = jnp.asarray(rng.random(m // 2) + 0.1)
print(f"single: riccati {t(jax.jit(riccati), w1)*1e3:.2f} ms, dense gram+chol+solve {t(jax.jit(dense), wd)*1e3:.2f} ms")
for b in (64, 256):
    wb = jnp.asarray(rng.random((b, N, nc)) + 0.1); wdb = jnp.asarray(rng.random((b, m // 2)) + 0.1)
    tr = t(jax.jit(jax.vmap(riccati)), wb, r=5); td = t(jax.jit(jax.vmap(dense)), wdb, r=5)
    print(f"batch {b}: riccati {tr/b*1e3:.3f} ms/instance, dense {td/b*1e3:.3f} ms/instance")
