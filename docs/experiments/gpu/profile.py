"""Where a batched `flexjax.plan` spends its device time, per source line of flexjax.

Traces `jit(vmap(plan))` over B distinct random gait states (`flexjax.samples.random_states`) per size with
`jax.profiler`, reads the trace back (`jax.profiler.ProfileData`), and attributes every device kernel (a GPU
kernel, or an XLA CPU thunk) to the flexjax source line its HLO instruction came from (the stack frames of
the compiled program; XLA's command buffers are turned off for that). Writes, per size: the
wall time per call, the device busy time per call, the kernels per call, and the busy time per flexjax module
and per source line (top 40).

    python docs/experiments/gpu/profile.py --out profile.json [--sizes herdt paper] [--batch 4096]
"""

from __future__ import annotations

import argparse
import collections
import glob
import os
import re
import tempfile
import time

# XLA's command buffers (CUDA graphs) run many kernels under one name; off, every kernel keeps its own HLO
# instruction (and so its source line), for a few percent more launch overhead
os.environ["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "") + " --xla_gpu_enable_command_buffer="

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from flexjax import mpc, scenarios  # noqa: E402
from flexjax.config import Params, SolverConfig  # noqa: E402
from flexjax.files import atomic_json  # noqa: E402
from flexjax.machine import device_info, utc_now  # noqa: E402
from flexjax.samples import random_states  # noqa: E402

_INSTR = re.compile(r"^\s*(?:ROOT )?%?([\w.\-]+) = .*?metadata=\{([^}]*)\}")
_TABLE = re.compile(r'^(\d+) (?:"(.*)"|\{(.*)\})$')
_TABLES = ("FileNames", "FunctionNames", "FileLocations", "StackFrames")


def _tables(hlo_text: str) -> dict:
    """The compiled module's FileNames, FunctionNames, FileLocations and StackFrames tables."""
    tables, current = {}, None
    for line in hlo_text.splitlines():
        if line in _TABLES:
            current = tables.setdefault(line, {})
            continue
        m = _TABLE.match(line) if current is not None else None
        if m is None:
            current = None
            continue
        key = int(m.group(1))
        current[key] = m.group(2) if m.group(2) is not None else dict(kv.split("=") for kv in m.group(3).split())
    return tables


def source_map(hlo_text: str) -> dict:
    """HLO instruction name -> (module, "flexjax/module.py:function:line") of the innermost flexjax frame
    of its stack (else ("(other)", the op name's last part)), from a compiled module's text."""
    files, funcs, locs, frames = (_tables(hlo_text).get(k, {}) for k in _TABLES)

    def where(frame):
        seen = set()
        while frame in frames and frame not in seen:
            seen.add(frame)
            loc = locs.get(int(frames[frame]["file_location_id"]), {})
            file = files.get(int(loc.get("file_name_id", 0)), "")
            if "flexjax" in file:
                file = file[file.rindex("flexjax"):]
                return file, f"{file}:{funcs.get(int(loc['function_name_id']), '?')}:{loc.get('line')}"
            frame = int(frames[frame]["parent_frame_id"])
        return None

    out = {}
    for line in hlo_text.splitlines():
        m = _INSTR.match(line)
        if not m:
            continue
        fm = re.search(r"stack_frame_id=(\d+)", m.group(2))
        w = where(int(fm.group(1))) if fm else None
        if w is None:
            op = re.search(r'op_name="([^"]*)"', m.group(2))
            w = ("(other)", op.group(1).split("/")[-1] if op else "(unknown)")
        out[m.group(1)] = w
    return out


def device_events(path):
    """(duration [ns], HLO instruction) of every kernel event on the device planes of a trace (the XLA CPU
    thunks where there is no accelerator)."""
    pd = jax.profiler.ProfileData.from_file(path)
    planes = [p for p in pd.planes if p.name.startswith("/device:")]
    events = []
    if planes:
        for p in planes:
            for line in p.lines:
                if "Kernel" in line.name or "Stream" in line.name or line.name.startswith("XLA Ops"):
                    events += [(e.duration_ns, dict(e.stats).get("hlo_op", e.name)) for e in line.events]
    else:
        for p in pd.planes:
            for line in p.lines:
                if "XLA" in line.name or "CpuClient" in line.name:
                    events += [(e.duration_ns, dict(e.stats)["hlo_op"]) for e in line.events
                               if "hlo_op" in dict(e.stats)]
    return events


def profile_size(size: str, batch: int, calls: int) -> dict:
    params = Params().astype(jnp.float64)
    config = scenarios.SIZES[size](solver=SolverConfig())
    states = jax.tree_util.tree_map(jnp.asarray, random_states(np.random.default_rng(0), params, config, batch))
    f = jax.jit(jax.vmap(lambda s: mpc.plan_unchecked(s, params, config).z))
    t = time.perf_counter()
    jax.block_until_ready(f(states))
    compile_s = time.perf_counter() - t
    smap = source_map(f.lower(states).compile().as_text())
    d = tempfile.mkdtemp()
    with jax.profiler.trace(d):
        t = time.perf_counter()
        for _ in range(calls):
            jax.block_until_ready(f(states))
        wall = (time.perf_counter() - t) / calls
    path = glob.glob(d + "/**/*.xplane.pb", recursive=True)[0]
    events = device_events(path)
    by_file, by_line = collections.Counter(), collections.Counter()
    n_line = collections.Counter()
    for dur, op in events:
        file, where = smap.get(op, ("(other)", op))
        by_file[file] += dur
        by_line[where] += dur
        n_line[where] += 1
    busy = sum(d for d, _ in events) / calls
    return {"size": size, "backend": config.solver.backend, "block": config.solver.block, "batch": batch,
            "first_call_s": compile_s, "wall_per_call_s": wall, "device_busy_per_call_s": busy * 1e-9,
            "kernels_per_call": len(events) / calls,
            "by_module_s": {k: v * 1e-9 / calls for k, v in by_file.most_common()},
            "by_line": [{"where": k, "s": v * 1e-9 / calls, "kernels": n_line[k] / calls}
                        for k, v in by_line.most_common(40)]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="profile.json")
    ap.add_argument("--sizes", nargs="+", default=["herdt", "paper"], choices=sorted(scenarios.SIZES))
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--calls", type=int, default=3)
    a = ap.parse_args(argv)
    res = {"experiment": "profile", "started": utc_now(), "device": device_info(), "rows": []}
    for size in a.sizes:
        row = profile_size(size, a.batch, a.calls)
        res["rows"].append(row)
        atomic_json(a.out, res, indent=1)
        print(f"[{size} B={a.batch}] wall {1e3 * row['wall_per_call_s']:.1f} ms, device busy "
              f"{1e3 * row['device_busy_per_call_s']:.1f} ms, {row['kernels_per_call']:.0f} kernels per call")
        for k, v in list(row["by_module_s"].items())[:8]:
            print(f"    {k:40s} {1e3 * v:9.2f} ms")
        for r in row["by_line"][:15]:
            print(f"    {r['where']:40s} {1e3 * r['s']:9.2f} ms  {r['kernels']:7.0f} kernels")
    res["finished"] = utc_now()
    atomic_json(a.out, res, indent=1)


if __name__ == "__main__":
    main()
