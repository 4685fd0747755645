"""Shared test set-up: float64 on, quick XLA compiles, one compilation cache per test run, random
gait states, and a CPU reference QP solver.

float64 is enabled at import (before any test module builds arrays); tests that need float32 cast
explicitly (`cast_tree`).
"""

from __future__ import annotations

import os
import shutil
import struct
import subprocess
import sys
import tempfile

# XLA:CPU compiles with little optimisation in the test run. Most tests run each compiled closed
# loop or solver a few times, so compiling dominates them: measured on the 2-core machine, the
# Herdt-size closed loop compiles in 3.8 s instead of 14.6 s and runs 80 samples in 0.27 s
# instead of 0.13 s. The programs compute the same operations (no fast math), so results agree to
# rounding. XLA reads XLA_FLAGS when JAX creates its CPU client, so they are set before JAX is
# imported, here; the xdist workers and CLI subprocesses inherit them; flags the user set come after
# these and win. XLA aborts on a flag it does not know, so a subprocess first checks that this
# jaxlib accepts them, and without them the tests run as before, only slower.
_QUICK_COMPILE_FLAGS = ("--xla_backend_optimization_level=0", "--xla_llvm_disable_expensive_passes=true",
                        "--xla_cpu_use_fusion_emitters=false")


def _quick_compile_flags_accepted() -> bool:
    env = {**os.environ, "XLA_FLAGS": " ".join(_QUICK_COMPILE_FLAGS), "JAX_PLATFORMS": "cpu"}
    probe = "import jax.numpy as jnp; jnp.zeros(1).block_until_ready()"
    return subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, timeout=300).returncode == 0


if "FLEXJAX_TEST_XLA_FLAGS_CHECKED" not in os.environ:  # once per run: the workers inherit the answer
    os.environ["FLEXJAX_TEST_XLA_FLAGS_CHECKED"] = "1"
    if _quick_compile_flags_accepted():
        os.environ["XLA_FLAGS"] = " ".join((*_QUICK_COMPILE_FLAGS, os.environ.get("XLA_FLAGS", ""))).strip()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402


from flexjax.samples import random_states  # noqa: E402,F401  (random legal gait states)


# JAX's persistent compilation cache, one fresh directory per test run, shared by the xdist workers
# and every subprocess they start (the CLI tests), and removed at the end of the run. Many tests
# compile the same closed-loop and solver programs through their own jit wrappers (and
# `_free_compiled_programs` drops compiled programs), which the in-memory caches do not share; the
# persistent cache keys on the program itself. Measured on the 2-core machine (the default run, back
# to back): 1052 s of tests without it, 781 s with it. A cache the user set up
# (JAX_COMPILATION_CACHE_DIR) is not used: a test run starts from nothing.
_CACHE_SETTINGS = {"jax_persistent_cache_min_compile_time_secs": 0.0, "jax_persistent_cache_min_entry_size_bytes": 0}
_OWNED_CACHE = pytest.StashKey[str]()  # the directory the controller made, removed at the end


def pytest_configure(config):
    if not hasattr(config, "workerinput"):  # the xdist controller, or a run without xdist
        config.stash[_OWNED_CACHE] = tempfile.mkdtemp(prefix="flexjax-test-jax-cache-")
        # JAX reads these names (the settings' names in capitals) at import: the workers, which start
        # after this hook, and the CLI subprocesses inherit them
        os.environ["JAX_COMPILATION_CACHE_DIR"] = config.stash[_OWNED_CACHE]
        os.environ.update({k.upper(): str(v) for k, v in _CACHE_SETTINGS.items()})
    jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
    for k, v in _CACHE_SETTINGS.items():  # this process imported JAX before the variables were set
        jax.config.update(k, v)


def pytest_unconfigure(config):
    if _OWNED_CACHE in config.stash:
        shutil.rmtree(config.stash[_OWNED_CACHE], ignore_errors=True)


def _memory_mappings() -> int:
    """Memory mappings of this process (Linux; a large number elsewhere, so caches get cleared)."""
    try:
        with open("/proc/self/maps") as f:
            return sum(1 for _ in f)
    except OSError:
        return 1 << 30


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_programs():
    """Drop JAX's compiled programs after a test module once the process holds many memory
    mappings. Every XLA:CPU executable keeps mappings, and one pytest process compiles hundreds of
    programs: measured, ~41,500 mappings after 39 of 65 tests, and a segmentation fault inside an
    XLA compile at ~61,000, near the kernel's limit (vm.max_map_count = 65530). Clearing only
    above 20,000 keeps the recompiles few."""
    yield
    if _memory_mappings() > 20_000:
        jax.clear_caches()


def index(tree, i):
    """Instance i of a batched pytree."""
    return jax.tree_util.tree_map(lambda a: a[i], tree)


def cast_tree(tree, dtype):
    """Floating-point leaves of `tree` cast to `dtype` (integer leaves untouched)."""
    def cast(a):
        a = jnp.asarray(a)
        return a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a
    return jax.tree_util.tree_map(cast, tree)


@jax.custom_vjp
def nan_cotangent(x):
    """The identity, whose cotangent is NaN: what a caller's bug (e.g. the gradient of a norm at zero)
    sends back into a solve while its value stays finite."""
    return x


nan_cotangent.defvjp(lambda x: (x, None), lambda _, ct: (jnp.full_like(ct, jnp.nan),))


def reference_solve(H, g, G, h):
    """CPU reference solution of  min 1/2 z'Hz + g'z  s.t.  Gz <= h  (float64 numpy).

    quadprog (dual active set, exact up to rounding) through qpsolvers; ProxQP with eps_abs = 1e-12
    when quadprog fails. Returns (z, lam) or (None, None) if both fail (e.g. infeasible).
    """
    import qpsolvers

    # copy=True: qpsolvers' back-ends reject read-only buffers, as np.asarray of a jax.Array is.
    H, g, G, h = (np.array(a, dtype=np.float64, copy=True) for a in (H, g, G, h))
    problem = qpsolvers.Problem(0.5 * (H + H.T), g, G, h)
    for solver, kw in (("quadprog", {}), ("proxqp", {"eps_abs": 1e-12, "eps_rel": 0.0})):
        try:
            sol = qpsolvers.solve_problem(problem, solver=solver, **kw)
        except Exception:  # quadprog raises ValueError on infeasible / degenerate problems
            continue
        if sol.found and sol.x is not None and np.all(np.isfinite(sol.x)):
            return sol.x, sol.z
    return None, None


@pytest.fixture
def rng():
    return np.random.default_rng(20240601)


def assert_plan_obeys_lip(plans, states, params, config, tol=1e-9):
    """Batched plans against the LIP equations (eqs. 1, 3): com, com_vel at t = T..NT follow from
    the measured state by `lip.step` with each sample's CoP, and com_acc is the left limit
    omega^2 (c_{j+1} - p_j) at t_{j+1}. Returns the max deviation."""
    from flexjax import lip

    omega = float(np.asarray(params.omega).reshape(-1)[0])
    cop, com, vel, acc = (np.asarray(a) for a in (plans.cop, plans.com, plans.com_vel, plans.com_acc))
    x = np.stack([np.asarray(states.com), np.asarray(states.com_vel)], axis=-1)  # (B, 2 axes, 2)
    A, B = (np.asarray(v) for v in lip.discretise(omega, config.T, config.discretisation))
    worst = 0.0
    for j in range(config.N):
        x = x @ A.T + cop[:, j, :, None] * B[None, None, :]
        worst = max(worst, float(np.max(np.abs(x[..., 0] - com[:, j]))), float(np.max(np.abs(x[..., 1] - vel[:, j]))))
    worst = max(worst, float(np.max(np.abs(acc - omega**2 * (com - cop)))))
    assert worst < tol, worst
    return worst


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def assert_png(path, size, colours=None, min_pixels=200, min_ink=0.01):
    """`path` is a whole PNG image of size = (width, height) pixels (its IHDR, and the decoded
    image), not blank (at least `min_ink` of its pixels differ from the most common colour, the
    background), that shows each of `colours` ({name: (r, g, b)} in 0..255, e.g. a plotted line's
    colour) in at least `min_pixels` pixels: the colour itself or, at a line's antialiased edge, a
    blend of it with the white background at least half of it. Returns the image (H, W, 4)."""
    import matplotlib.image

    data = open(path, "rb").read()
    assert data[:8] == PNG_SIGNATURE, (path, data[:8])
    assert data[12:16] == b"IHDR" and struct.unpack(">II", data[16:24]) == tuple(size), (path, data[12:24])
    assert data[-12:-4] == b"\x00\x00\x00\x00IEND", (path, "no IEND chunk at the end: a truncated file")
    img = matplotlib.image.imread(path)
    assert img.shape[:2] == (size[1], size[0]), (path, img.shape)
    rgb = np.round(np.asarray(img)[..., :3] * 255).reshape(-1, 3)
    values, counts = np.unique(rgb, axis=0, return_counts=True)
    ink = 1.0 - counts.max() / len(rgb)
    assert ink >= min_ink, (path, f"{ink:.4f} of the pixels differ from the background")
    for name, c in (colours or {}).items():
        d = np.asarray(c, float) - 255.0  # white + a d: the colour c blended with white, a in [0, 1]
        a = (rgb - 255.0) @ d / (d @ d)
        off = np.max(np.abs(rgb - 255.0 - a[:, None] * d), axis=1)
        n = int(np.sum((a >= 0.5) & (a <= 1.03) & (off <= 8.0)))
        assert n >= min_pixels, (path, name, c, n)
    return img
