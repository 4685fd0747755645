"""`flexjax bench trials`: the time of one closed-loop sample of a batch of sweep trials (JSON).

A sweep's wall time is its rounds of closed-loop samples (`flexjax.trials`), each a batched solve of
every slot's QP. How long one such sample takes, per recursion setting of the riccati backend
(`SolverConfig.unroll`, `block`) and per slot count, decides which settings and how many
slots a sweep should use on a machine: on a GPU a sample is latency-bound up to some batch size
and throughput-bound beyond it. This measures exactly that step (`trials.run_segment`), with every
slot walking unpushed from the initial state, and writes one JSON row per (recursion, slots).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from flexjax import recovery, scenarios, trials
from flexjax.config import SolverConfig, broadcast_params
from flexjax.exceptions import ConfigError
from flexjax.files import atomic_json
from flexjax.machine import device_info, utc_now
from flexjax.closed_loop import loop_init
from flexjax.sweep_spec import SweepSpec

RECURSIONS = {
    "sequential": {},
    "unroll10": {"unroll": 10},
    "block5": {"block": 5},  # blocks must divide the size's N (paper 150, fine 32, herdt 16)
    "block10": {"block": 10},
    "block10_unroll5": {"block": 10, "unroll": 5},
}


def bench_trials(out_path: str, *, size: str = "paper", recursions=("sequential", "block10", "block10_unroll5"),
                 slots=(64, 256, 1024), segment: int = 20, repeats: int = 2, timing: str = "variable",
                 dtype: str = "float64", log=print) -> dict:
    """Time `segment` closed-loop samples of B trial slots, per recursion setting and B.

    Args:
        out_path: JSON file (parent folders are created), rewritten after every row (an interrupted
            run keeps what it measured).
        size: problem size (`scenarios.SIZES`). recursions: names in `RECURSIONS` (riccati backend).
        slots: slot counts B. segment: samples per timed call. repeats: timed calls (the minimum
            is reported) after the first, which includes compilation.
        timing: "variable" or "fixed". dtype: "float64" or "float32".

    Returns:
        The JSON dict: per row recursion, slots, first_call_s (compilation and one call),
        segment_s, step_ms (one closed-loop sample of all B slots), slot_steps_per_s, and
        n_failed (slots whose walk had a failed solve, a saturated CoP or a fall: 0 expected).
    """
    if size not in scenarios.SIZES:
        raise ConfigError(f"size {size!r} unknown; choose one of {sorted(scenarios.SIZES)}")
    bad = [r for r in recursions if r not in RECURSIONS]
    if bad or not recursions:
        raise ConfigError(f"recursions must be some of {sorted(RECURSIONS)}, got {list(recursions)}")
    if not slots or any(int(b) != b or b < 1 for b in slots):
        raise ConfigError(f"slots must be positive integers, got {list(slots)}")
    if int(segment) != segment or segment < 1 or int(repeats) != repeats or repeats < 1:
        raise ConfigError(f"segment and repeats must be positive integers, got {segment}, {repeats}")
    if dtype == "float64" and not jax.config.jax_enable_x64:
        raise ConfigError("float64 needs jax_enable_x64 (the CLI enables it)")
    os.makedirs(os.path.dirname(os.path.abspath(out_path)), exist_ok=True)
    spec0 = SweepSpec(size=size, backend="riccati", dtype=dtype)
    params = spec0.params()  # in spec0's dtype
    result = {"benchmark": "trials", "started": utc_now(), "device": device_info(),
              "settings": dict(size=size, recursions=list(recursions), slots=[int(b) for b in slots],
                               segment=int(segment), repeats=int(repeats), timing=timing, dtype=dtype),
              "results": []}
    t0 = time.perf_counter()
    configs = {name: scenarios.SIZES[size](timing=timing, ds_form=spec0.ds_form, objective="walk",  # validated here
                                           solver=SolverConfig(backend="riccati", **RECURSIONS[name]))
               for name in recursions}
    for name, cfg in configs.items():
        init = spec0.init(cfg)
        crit = spec0.criteria()
        K = recovery.n_samples(float(params.t_step), cfg, crit)
        st = trials.TrialSpec(cfg, crit, K, segment=int(segment))
        for B in (int(b) for b in slots):
            s0 = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (B,) + jnp.shape(a)), loop_init(init, cfg))
            pool = trials.Pool(start=s0, params=broadcast_params(params, (B,)),
                               ref_vel=jnp.zeros((B, K, 2), init.com.dtype), i0=jnp.zeros((B,), jnp.int32))
            sl = trials.fresh_slots(pool, jnp.arange(B, dtype=jnp.int32), jnp.zeros((B, 2), init.com.dtype), st)
            t = time.perf_counter()
            sl, done, _, _ = trials.run_segment(sl, pool, st)
            jax.block_until_ready(done)
            first = time.perf_counter() - t
            times = []
            for _ in range(int(repeats)):
                t = time.perf_counter()
                sl, done, _, _ = trials.run_segment(sl, pool, st)
                jax.block_until_ready(done)
                times.append(time.perf_counter() - t)
            best = min(times)
            row = dict(recursion=name, slots=B, first_call_s=first, segment_s=best, step_ms=1e3 * best / segment,
                       slot_steps_per_s=B * segment / best, n_failed=int(np.sum(np.asarray(sl.failed))))
            result["results"].append(row)
            result["wall_time_s"] = time.perf_counter() - t0
            atomic_json(out_path, result, indent=1)
            log(f"{name:>10} B={B:<6} step {row['step_ms']:8.2f} ms  {row['slot_steps_per_s']:9.0f} slot-steps/s  "
                f"first call {first:6.1f} s  failed {row['n_failed']}")
    result["finished"] = utc_now()
    result["wall_time_s"] = time.perf_counter() - t0
    atomic_json(out_path, result, indent=1)
    return result


def add_arguments(ap: argparse.ArgumentParser) -> argparse.ArgumentParser:
    ap.add_argument("--out", default="runs/bench_trials.json")
    ap.add_argument("--size", default="paper", choices=sorted(scenarios.SIZES))
    ap.add_argument("--recursions", nargs="+", default=["sequential", "block10", "block10_unroll5"],
                    choices=sorted(RECURSIONS))
    ap.add_argument("--slots", nargs="+", type=int, default=[64, 256, 1024])
    ap.add_argument("--segment", type=int, default=20, help="closed-loop samples per timed call")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--timing", default="variable", choices=["variable", "fixed"])
    ap.add_argument("--dtype", default="float64", choices=["float64", "float32"])
    return ap


def run_from_args(a) -> int:
    bench_trials(a.out, size=a.size, recursions=tuple(a.recursions), slots=tuple(a.slots), segment=a.segment,
                 repeats=a.repeats, timing=a.timing, dtype=a.dtype)
    print(f"wrote {a.out}")
    return 0


def main(argv=None) -> int:
    """`flexjax bench trials --out FILE.json [--size paper] [--recursions ...] [--slots ...]`."""
    ap = add_arguments(argparse.ArgumentParser(prog="flexjax bench trials", description=__doc__.split("\n")[0]))
    a = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", a.dtype == "float64")
    return run_from_args(a)


if __name__ == "__main__":
    sys.exit(main())
