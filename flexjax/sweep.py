"""The `flexjax sweep` main job: the paper's Fig. 12 comparison of variable (the paper) and fixed
(Herdt et al. 2010) step timing, maximum recoverable push per direction against the capture limit.

`flexjax.sweep_spec.SweepSpec` names a sweep (and the key of its stored results); `run_sweep` splits
its directions into chunks, runs the search (`flexjax.search`) for every chunk and method, stores
each finished chunk, and each finished round and reference run of a chunk, atomically
(`flexjax.chunk_store`), so an interrupted sweep started again with the same arguments resumes
without recomputing or losing anything beyond the round in flight and yields the same table; then
writes sweep.csv, sweep.json and the PNG plots. Chunks are shared between processes by index.
"""

from __future__ import annotations

import csv
import dataclasses
import os
import sys
import time

import jax
import numpy as np

from flexjax.exceptions import ConfigError
from flexjax.files import atomic_json, atomic_write

from flexjax.chunk_store import (cached_chunk, floats, foreign_sweep, jsonable, load_chunk, reference_store,
                                 round_store, skipping, stored_compute_s)
from flexjax.search import BOOL_KEYS, RESULT_KEYS, batch_setup, n_rounds, search_batch, times_at
from flexjax.sweep_spec import SweepSpec

class _Progress:
    """Progress bar with an ETA on stderr: the sum of named parts' progress (`set`).
    Work found stored (`skip`: a resumed sweep's finished rounds) fills the bar but not the rate
    the ETA extrapolates, which only the work computed in this run sets."""

    def __init__(self, total: int, stream=sys.stderr):
        self.total, self.t0, self.stream = max(total, 1), time.time(), stream
        self.parts, self.skipped = {}, 0.0

    @property
    def done(self) -> float:
        return sum(self.parts.values())

    def skip(self, amount: float = 1.0):
        """`amount` of the progress set next was loaded, not computed."""
        self.skipped += amount

    def set(self, part, value):
        self.parts[part] = value
        done = self.done
        el = time.time() - self.t0
        computed = done - self.skipped
        eta = el / computed * (self.total - done) if computed > 0 else float("nan")
        w = 30
        f = int(w * min(done / self.total, 1.0))
        shown = f"{done:.1f}" if done % 1 else f"{int(done)}"
        self.stream.write(f"\r[{'#' * f}{'.' * (w - f)}] {shown}/{self.total}  elapsed {el:6.1f}s  ETA {eta:6.1f}s")
        self.stream.flush()

    def close(self):
        self.stream.write("\n")


def check_run(process_index: int | None, process_count: int | None) -> tuple[int, int]:
    """`run_sweep`'s process place (index, count), validated (`ConfigError`)."""
    index = jax.process_index() if process_index is None else int(process_index)
    count = jax.process_count() if process_count is None else int(process_count)
    if not (count >= 1 and 0 <= index < count):
        raise ConfigError(f"need 0 <= process_index < process_count, got {index} of {count}")
    return index, count


def run_sweep(spec: SweepSpec, out_dir: str, *, progress: bool = True, process_index: int | None = None,
              process_count: int | None = None, wait_s: float = 24 * 3600.0, poll_s: float = 2.0):
    """Run (or resume) the sweep and write sweep.csv, sweep.json and the plots into out_dir.

    The directions are split into chunks of `spec.chunk_size`; each chunk is computed for every
    method (maximum push), then at the chunk's common push (the smallest maximum over the methods,
    for Fig. 12c's recovery times), and stored as JSON files in `out_dir/chunks/` as soon as it is
    done; each round of a chunk's search is stored in `out_dir/chunks/rounds/` as soon as it is
    done (`round_store`), and so are its reference runs (`reference_store`), so a resumed chunk
    starts at its first unfinished round without simulating its references again. Several
    processes (e.g. one per host after `jax.distributed.initialize`, all writing to one shared
    `out_dir`) split the chunks: process i computes the chunks c with c % count == i,
    each on its own local devices. Process 0 then waits for the others' chunk files (polling every
    `poll_s` seconds, for at most `wait_s` seconds, after which it computes whatever is still
    missing itself) and writes the table; the result equals a single-process run.

    Args:
        process_index, process_count: this process's place among the processes sharing the sweep
            (default `jax.process_index()`, `jax.process_count()`: 0 and 1 unless JAX's distributed
            runtime is initialised).

    Returns:
        The table rows (list of dicts), one per method and direction, on process 0; None elsewhere.
    """
    t0 = time.time()
    index, count = check_run(process_index, process_count)
    if spec.dtype == "float64" and not jax.config.jax_enable_x64:
        raise ConfigError("a float64 sweep needs 64-bit JAX: call jax.config.update('jax_enable_x64', True) "
                          "first (the flexjax CLI does), or use dtype='float32'")
    key = spec.key()
    foreign = foreign_sweep(out_dir, key)
    if foreign is not None:
        raise ConfigError(f"{out_dir} holds another sweep's results (key {foreign[0]}, in {foreign[1]}), which this "
                          f"sweep (key {key}) would overwrite: give it another output folder, or delete that one")
    os.makedirs(os.path.join(out_dir, "chunks", "rounds"), exist_ok=True)
    dirs, row_w = spec.row_directions(), spec.row_weights()  # one row per setting and direction
    chunks = [slice(i, i + spec.chunk_size) for i in range(0, len(dirs), spec.chunk_size)]
    n_iter = n_rounds(spec.resolution_mps, spec.v_max_mps, spec.refine_width)
    path = lambda name, c: os.path.join(out_dir, "chunks", f"{name}_{c:04d}.json")
    names = [*spec.methods, *(f"common_{m}" for m in spec.methods)]
    stored = lambda c: all(load_chunk(path(nm, c), key) is not None for nm in names)
    mine = [c for c in range(len(chunks)) if c % count == index]
    todo = sum(1 for m in spec.methods for c in mine if load_chunk(path(m, c), key) is None)
    bar = _Progress(todo * n_iter + len(spec.methods) * len(mine)) if progress else None
    params = spec.params()
    methods = {m: (spec.config(m), spec.init(spec.config(m))) for m in spec.methods}

    def chunk(c):
        """(max-push parts per method, common-push parts per method) of chunk c, computed or loaded."""
        d = dirs[chunks[c]]
        params_c = params.replace(weights=row_w[chunks[c]].astype(spec.dtype))  # each row's setting
        batches = {}  # each method's directions set up once (reference runs), only if something is computed

        def batch(m):
            if m not in batches:
                cfg, init = methods[m]
                batches[m] = batch_setup(d, params_c, cfg, init, spec.criteria(),
                                          references=reference_store(out_dir, key, m, c),
                                          plant=spec.plant_model())
            return batches[m]

        def first_of(m):  # the method's maximum pushes (Fig. 12b)
            def compute():
                cb = (lambda i, tot: bar.set((c, m), i)) if bar else None
                r = search_batch(batch(m), spec.resolution_mps, spec.v_max_mps, spec.refine_width, spec.slots, cb,
                              rounds=skipping(round_store(out_dir, key, m, c), bar))
                if bar:
                    bar.set((c, m), n_iter)
                return {"method": m, "chunk": c, "directions_deg": d.tolist(), "process": index,
                        **{k: jsonable(getattr(r, k)) for k in RESULT_KEYS}}

            return cached_chunk(path(m, c), key, compute)

        first = {m: first_of(m) for m in methods}
        # recovery time of every method at the common recoverable push (Fig. 12c)
        common = np.min(np.stack([floats(first[m]["max_push_mps"]) for m in spec.methods]), axis=0)

        def second_of(m):
            def compute():
                # where this method's maximum is the common push, its recovery time there is known
                # from the search (the same trial); only the other directions are simulated
                own = ((floats(first[m]["max_push_mps"]) == common) & (common > 0)
                       & np.asarray(first[m]["reference_ok"], bool))
                rec, rt = np.ones(len(d), bool), floats(first[m]["recovery_time_s"])
                if not own.all():
                    r, t = times_at(batch(m), common, ~own, spec.slots)
                    rec[~own], rt[~own] = r[~own], t[~own]
                return {"recovered": jsonable(rec), "recovery_time_s": jsonable(rt)}

            ran = []
            got = cached_chunk(path(f"common_{m}", c), key, lambda: ran.append(True) or compute())
            if bar and c in mine:
                if not ran:
                    bar.skip()
                bar.set((c, "common", m), 1)
            return got

        second = {m: second_of(m) for m in methods}
        return first, second, common

    parts = {c: chunk(c) for c in mine}
    if bar:
        bar.close()
        bar = None  # chunks process 0 must compute for a process that never delivered: no bar
    if index != 0:
        return None
    others = [c for c in range(len(chunks)) if c not in parts]
    deadline = time.time() + wait_s
    while others and not all(stored(c) for c in others) and time.time() < deadline:
        time.sleep(poll_s)
    parts.update({c: chunk(c) for c in others})  # loads the others' chunks; computes any still missing
    parts = [parts[c] for c in range(len(chunks))]
    results = {m: {k: np.concatenate([floats(p[0][m][k]) if k not in BOOL_KEYS else np.asarray(p[0][m][k])
                                      for p in parts]) for k in RESULT_KEYS} for m in spec.methods}
    for m in spec.methods:
        results[m]["recovery_time_common_s"] = np.concatenate([floats(p[1][m]["recovery_time_s"]) for p in parts])
        results[m]["recovered_common"] = np.concatenate([np.asarray(p[1][m]["recovered"], bool) for p in parts])
    common = np.concatenate([p[2] for p in parts])
    rows = []
    names = np.repeat(spec.setting_names(), len(spec.directions_deg))
    for m in spec.methods:
        r = results[m]
        for i, d in enumerate(dirs):
            lim, own = float(r["capture_limit_mps"][i]), float(r["timing_limit_mps"][i])
            rows.append({
                "method": m, **({"setting": str(names[i])} if spec.settings else {}), "direction_deg": float(d), "max_push_mps": float(r["max_push_mps"][i]),
                "recovery_time_s": float(r["recovery_time_s"][i]),
                "recovery_time_common_s": float(r["recovery_time_common_s"][i]),
                "common_push_mps": float(common[i]), "recovered_at_common": bool(r["recovered_common"][i]),
                "capture_limit_mps": lim,
                "fraction_of_limit": float(r["max_push_mps"][i]) / lim if lim > 0 else float("nan"),
                "timing_limit_mps": own,
                "fraction_of_timing_limit": float(r["max_push_mps"][i]) / own if own > 0 else float("nan"),
                "saturated": bool(r["saturated"][i]), "reference_ok": bool(r["reference_ok"][i]),
                "recovers_above_max": bool(r["recovers_above_max"][i]),
                "size": spec.size, "T_s": spec.config(m).T, "N": spec.config(m).N, "M": spec.config(m).M,
                "ds_form": spec.ds_form, "weights": " ".join(f"{w:g}" for w in row_w[i]),
                "v_ref_x_mps": spec.v_ref[0], "v_ref_y_mps": spec.v_ref[1],
                "resolution_mps": spec.resolution_mps, "v_max_mps": spec.v_max_mps, "window_s": spec.window_s,
                "tol_mps": spec.tol_mps, "push_step": spec.push_step, "dtype": spec.dtype, "backend": spec.backend,
                **({"plant": spec.plant} if spec.plant != "lip" else {}),
                **({"push_at_s": spec.push_at_s} if spec.push_at_s else {}),
            })
    write_table(rows, out_dir)
    from flexjax import plots
    from flexjax.machine import device_info

    env = device_info()
    curves = [dict(r, method=f"{r['method']} {r['setting']}") for r in rows] if spec.settings else rows
    png = plots.plot_sweep(curves, out_dir)
    area = {m: _polar_area([r for r in curves if r["method"] == m]) for m in sorted({r["method"] for r in curves})}
    meta = {
        "spec": dataclasses.asdict(spec), "key": key, "wall_time_s": time.time() - t0,
        "stored_compute_s": stored_compute_s(out_dir, key), "processes": count,
        "versions": {k: v for k, v in env.items() if k.endswith("_version") or k == "python"},
        "host": {k: env[k] for k in ("host_platform", "host_cpu_count", "host_node")},
        "devices": [str(d) for d in jax.devices()], "platform": jax.default_backend(),
        "recoverable_area_m2ps2": area, "plots": [os.path.basename(p) for p in png],  # in out_dir (it may move)
    }
    if "variable" in area and "fixed" in area and area["fixed"] > 0:
        meta["area_ratio_variable_over_fixed"] = area["variable"] / area["fixed"]
    atomic_json(os.path.join(out_dir, "sweep.json"), meta, indent=2, default=str)
    return rows


def _polar_area(rows) -> float:
    """Area of the recoverable region in the push-velocity plane over the swept directions [m^2/s^2]."""
    rs = sorted(rows, key=lambda r: r["direction_deg"])
    th = np.deg2rad([r["direction_deg"] for r in rs])
    v = np.array([r["max_push_mps"] for r in rs])
    if len(th) < 2:
        return 0.0
    return float(np.sum(0.5 * 0.5 * (v[1:] ** 2 + v[:-1] ** 2) * np.diff(th)))


def write_table(rows: list, out_dir: str) -> str:
    """Write the rows (dicts of one sweep direction and method each) to out_dir/sweep.csv
    atomically, floats to 6 significant digits; returns the path."""
    path = os.path.join(out_dir, "sweep.csv")

    def write(f):
        w = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})

    atomic_write(path, write, newline="")
    return path
