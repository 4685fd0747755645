"""The `flexjax sweep` main job: the paper's Fig. 12 comparison of variable (the paper) and fixed
(Herdt et al. 2010) step timing, maximum recoverable push per direction against the capture limit.

`SweepSpec` names a sweep (and hashes it into the key of its stored results); `run_sweep` splits
its directions into chunks, runs the search (`flexjax.search`) for every chunk and method, stores
each finished chunk, and each finished round and reference run of a chunk, atomically
(`flexjax.chunk_store`), so an interrupted sweep started again with the same arguments resumes
without recomputing or losing anything beyond the round in flight and yields the same table; then
writes sweep.csv, sweep.json and the PNG plots. Chunks are shared between processes by index.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import json
import math
import numbers
import os
import sys
import threading
import time

import jax
import jax.numpy as jnp
import numpy as np

from flexjax import recovery, scenarios, trials
from flexjax.config import WEIGHT_SETS, MPCConfig, Params, SolverConfig, validate_params
from flexjax.exceptions import ConfigError
from flexjax.files import atomic_json, atomic_write
from flexjax.gait import GaitState, initial_state
from flexjax.plants import LIPPlant

from flexjax.chunk_store import (cached_chunk, floats, foreign_sweep, jsonable, load_chunk, reference_store,
                                 round_store, skipping, stored_compute_s)
from flexjax.search import (BOOL_KEYS, RESULT_KEYS, batch_setup, checked_refine_width, full_width, n_rounds,
                            search_batch, times_at)

#: The sweep's methods: the `MPCConfig` fields each sets (its step decisions).
METHODS = {"variable": {"timing": "variable"}, "fixed": {"timing": "fixed"}, "search": {"timing": "search"},
           "search_swing": {"timing": "search", "swing_choice": True}, "exact": {"timing": "exact"}}


def _biped():
    from sims.plant import BipedPlant  # mujoco is imported only for sweeps on the biped

    return BipedPlant()


PLANTS = {"lip": LIPPlant, "mjx": _biped}
ALGORITHM_VERSION = 10  # part of the chunk key: a new version whenever the search, the QP, the plant, the fall
# test or the limits compute something else, so chunks computed by another version are never reused (the key also
# holds the resolved Params, MPCConfigs and initial states, `SweepSpec._resolved`)


# ----------------------------------------------------------------------------------------------
# the main job


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """Everything that determines a sweep's table (its hash names the resumable chunk files).

    Attributes:
        directions_deg: push directions [deg] (90 = +x, 0 = -y).
        methods: timing modes to compare ("variable": the paper; "fixed": Herdt et al. 2010; "search":
            `flexjax.step_search`; "search_swing": the same with the choice of the swing foot;
            "exact": `flexjax.dcm_timing`).
        size: "herdt" (T = 0.1 s, N = 16), "fine" (T = 0.05 s, N = 32) or "paper" (T = 0.01 s, N = 150).
        weights: 6 weights a1..a6.
        settings: optional K named weight settings ((name, (a1, .., a6)), ...) swept together in one
            batched run instead of `weights`: the table gets a `setting` column and one row per
            method, setting and direction (the same numbers as K separate sweeps). Part of the key
            only when given.
        v_ref: (2,) walking velocity reference [m/s] (the paper's Fig. 12 uses 0.4 m/s forward).
        ds_form: the planner's double-support form (default "hull", the feet's convex hull; see
            `MPCConfig.ds_form`).
        resolution_mps, v_max_mps: search resolution and upper end [m/s].
        window_s, tol_mps, push_step, push_at_s: `RecoveryCriteria` (push_at_s: the push this long
            after its step starts [s], a whole number of samples; part of the key unless 0).
        chunk_size: directions per chunk file.
        dtype: "float64" or "float32".
        warm_start: `SolverConfig.warm_start` in every closed loop (same table, fewer iterations;
            part of the key all the same, so chunks are never mixed across the two).
        backend: `SolverConfig.backend`, "auto" (default: "riccati" at the paper's size, else "ipm";
            stored as what it chooses, `SolverConfig.resolved`), "ipm" (condensed) or "riccati"
            (stage-wise, float64 or float32; the same QPs, much faster at the paper's size). Part of
            the key unless "ipm".
        refine_width: halvings per refinement round of `max_recoverable_push` (1: bisection, the
            cheapest on a CPU; `full_width`: one round, for a GPU). Widths beyond `full_width` are
            stored as it (the same search). Part of the key unless 1.
        unroll: the riccati backend's `SolverConfig.unroll` (stages per scan iteration: the same
            solutions up to rounding). Part of the key unless 1.
        block: the riccati backend's `SolverConfig.block` (stages merged into one before each
            solve; must divide the size's horizon N; None: 1, or what "auto" chooses). The same table
            up to rounding; part of the key unless 1.
        slots: closed loops in flight at once per round (`max_recoverable_push`; None: a third of
            the round's trials). The same table up to rounding; part of the key unless None.
        plant: "lip" (the exact LIP) or "mjx" (the 12-DoF biped of `sims`, MuJoCo MJX). Part of the
            key unless "lip".
    """

    directions_deg: tuple = tuple(float(d) for d in range(0, 181, 10))
    methods: tuple = ("variable", "fixed")
    size: str = "herdt"
    weights: tuple = WEIGHT_SETS["tracking"]
    settings: tuple = ()
    v_ref: tuple = (0.4, 0.0)
    ds_form: str = "hull"
    resolution_mps: float = 0.01
    v_max_mps: float = 1.5
    window_s: float = 6.0
    tol_mps: float = 0.05
    push_step: int = 4
    push_at_s: float = 0.0
    chunk_size: int = 64
    dtype: str = "float64"
    warm_start: bool = False
    backend: str = "auto"
    refine_width: int = 1
    unroll: int = 1
    block: int | None = None
    slots: int | None = None
    plant: str = "lip"

    def __post_init__(self):
        self._normalise()
        if not self.methods:
            raise ConfigError("no methods")
        if len(set(self.methods)) != len(self.methods):
            raise ConfigError(f"methods repeat: {self.methods} (each would be swept, and tabled, twice)")
        for m in self.methods:
            if m not in METHODS:
                raise ConfigError(f"method {m!r} unknown; choose from {sorted(METHODS)}")
        if self.plant not in PLANTS:
            raise ConfigError(f"plant {self.plant!r} unknown; choose from {sorted(PLANTS)}")
        if self.plant != "lip" and any(METHODS[m].get("swing_choice") for m in self.methods):
            raise ConfigError("the swing choice (method search_swing) runs on the LIP only: the biped's walker "
                              "swings the foot that alternation gives it")
        if self.size not in scenarios.SIZES:
            raise ConfigError(f"size {self.size!r} unknown; choose one of {sorted(scenarios.SIZES)}")
        for w in (self.weights, *(w for _, w in self.settings)):
            if len(w) != 6 or not all(math.isfinite(x) and x >= 0 for x in w):
                raise ConfigError(f"weights must be 6 finite non-negative numbers, got {w}")
        names = [n for n, _ in self.settings]
        if len(set(names)) != len(names) or not all(isinstance(n, str) and n for n in names):
            raise ConfigError(f"weight settings need distinct non-empty names, got {names}")
        if len(self.v_ref) != 2 or not all(math.isfinite(v) for v in self.v_ref):
            raise ConfigError(f"v_ref must be 2 finite numbers [m/s], got {self.v_ref}")
        if not self.directions_deg:
            raise ConfigError("no push directions")
        if not all(math.isfinite(d) for d in self.directions_deg):
            raise ConfigError(f"push directions must be finite, got {self.directions_deg}")
        if self.chunk_size < 1:
            raise ConfigError("chunk_size must be >= 1")
        self.criteria()  # validates window_s, tol_mps, push_step and push_at_s
        if self.dtype not in ("float64", "float32"):
            raise ConfigError(f"dtype must be float64 or float32, got {self.dtype!r}")
        if not isinstance(self.warm_start, bool):
            raise ConfigError(f"warm_start must be True or False, got {self.warm_start!r}")
        if self.backend not in ("auto", "ipm", "riccati"):
            raise ConfigError(f"backend must be 'auto', 'ipm' or 'riccati', got {self.backend!r}")
        chosen = SolverConfig(backend=self.backend, unroll=self.unroll, block=self.block).resolved(
            scenarios.SIZES[self.size]().N)  # validates unroll and block (riccati only)
        object.__setattr__(self, "backend", chosen.backend)
        object.__setattr__(self, "block", chosen.block)
        solver = self.solver()
        scenarios.SIZES[self.size](solver=solver)  # and block against the size's horizon N
        trials.slot_count(1, self.slots)  # validates it
        object.__setattr__(self, "refine_width", min(checked_refine_width(self.refine_width),
                                                     full_width(self.resolution_mps, self.v_max_mps)))  # validates both
        for m in self.methods:  # the values of the weights, the limits (before anything is written or compiled)
            validate_params(self.params().replace(weights=self.row_weights()), self.config(m))
            recovery.window_samples(self.config(m), self.criteria())  # and the window against T
            recovery.push_sample(self.config(m), self.criteria(), float(self.params().t_step))  # and the push time

    def _normalise(self):
        """Numbers as the plain Python types the key hashes: 0 and 0.0, or np.float64(1) and 1.0,
        give the same key (and JSON can store them); an integer field that is not integral, or a
        number field that is not a number, is a ConfigError."""
        def real(name, v):
            if isinstance(v, bool) or not isinstance(v, numbers.Real):
                raise ConfigError(f"{name} must be a number, got {v!r}")
            return float(v)

        def integer(name, v):
            if isinstance(v, bool) or not isinstance(v, numbers.Integral):
                raise ConfigError(f"{name} must be an integer, got {v!r}")
            return int(v)

        def reals(name, v):
            if isinstance(v, (str, bytes)) or not hasattr(v, "__iter__"):
                raise ConfigError(f"{name} must be a sequence of numbers, got {v!r}")
            return tuple(real(name, x) for x in v)

        if isinstance(self.methods, str) or not hasattr(self.methods, "__iter__"):
            raise ConfigError(f"methods must be a sequence of names, got {self.methods!r}")
        if isinstance(self.settings, (str, bytes)) or not hasattr(self.settings, "__iter__") or not all(
                isinstance(s, (tuple, list)) and len(s) == 2 for s in self.settings):
            raise ConfigError(f"settings must be a sequence of (name, 6 weights) pairs, got {self.settings!r}")
        norm = {"methods": tuple(self.methods), "directions_deg": reals("directions_deg", self.directions_deg),
                "weights": reals("weights", self.weights), "v_ref": reals("v_ref", self.v_ref),
                "settings": tuple((n, reals(f"setting {n!r}", w)) for n, w in self.settings),
                **{n: real(n, getattr(self, n)) for n in ("resolution_mps", "v_max_mps", "window_s", "tol_mps",
                                                          "push_at_s")},
                **{n: integer(n, getattr(self, n)) for n in ("push_step", "chunk_size")},
                "slots": None if self.slots is None else integer("slots", self.slots)}
        for name, value in norm.items():
            object.__setattr__(self, name, value)

    def key(self) -> str:
        spec = dataclasses.asdict(self)
        if spec["backend"] == "ipm":
            del spec["backend"]
        if spec["settings"]:
            del spec["weights"]  # unused
        for name, default in (("refine_width", 1), ("unroll", 1), ("block", 1),
                              ("slots", None), ("settings", []), ("plant", "lip"), ("push_at_s", 0.0)):
            if spec[name] == default:
                del spec[name]
        blob = json.dumps({"spec": spec, "resolved": self._resolved(), "algorithm": ALGORITHM_VERSION}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def _resolved(self) -> dict:
        """What the spec's names stand for: the `Params`, each method's `MPCConfig` and initial state
        (so results computed under other defaults are never reused) and,
        for float32, whether the process runs 64-bit JAX (float32 arrays, but some host-side and
        promoted arithmetic differs: chunks of the two are not mixed)."""
        out = {"params": self.params().to_dict()}
        for m in self.methods:
            config = self.config(m)
            init = self.init(config)
            out[m] = {"config": dataclasses.asdict(config),
                      "init": {f.name: np.asarray(getattr(init, f.name)).tolist() for f in dataclasses.fields(init)}}
        if self.dtype == "float32":
            out["x64"] = bool(jax.config.jax_enable_x64)
        return out

    def setting_names(self) -> tuple:
        """The names of the weight settings swept ("" for the single setting `weights`)."""
        return tuple(n for n, _ in self.settings) or ("",)

    def row_weights(self) -> np.ndarray:
        """(K D, 6) the weights of every table row of a method: setting-major, then direction."""
        ws = [w for _, w in self.settings] or [self.weights]
        return np.repeat(np.asarray(ws, float), len(self.directions_deg), axis=0)

    def row_directions(self) -> np.ndarray:
        """(K D,) the push direction [deg] of every row (`row_weights`' order)."""
        return np.tile(np.asarray(self.directions_deg, float), len(self.setting_names()))

    def solver(self) -> SolverConfig:
        return SolverConfig(backend=self.backend, warm_start=self.warm_start, unroll=self.unroll,
                            block=self.block)

    def config(self, method: str) -> MPCConfig:
        return scenarios.SIZES[self.size](**METHODS[method], ds_form=self.ds_form, objective="walk",
                                          solver=self.solver())

    def params(self) -> Params:
        """The sweep's `Params` (unbatched), in its dtype."""
        p = Params(weights=np.asarray(self.weights, float), v_ref=np.asarray(self.v_ref, float))
        return p.astype(jnp.float32) if self.dtype == "float32" else p

    def plant_model(self):
        """The closed loop's plant object (static): `LIPPlant()` or `sims.plant.BipedPlant()`."""
        return PLANTS[self.plant]()

    def criteria(self) -> recovery.RecoveryCriteria:
        return recovery.RecoveryCriteria(window_s=self.window_s, tol_mps=self.tol_mps, push_step=self.push_step,
                                         push_at_s=self.push_at_s)

    def init(self, config: MPCConfig) -> GaitState:
        p = self.params()
        return initial_state(p, config, com_vel=(0.0, 0.0), dtype=jnp.dtype(self.dtype))


class _Progress:
    """Progress bar with an ETA on stderr: the sum of named parts' progress (`set`), thread-safe.
    Work found stored (`skip`: a resumed sweep's finished rounds) fills the bar but not the rate
    the ETA extrapolates, which only the work computed in this run sets."""

    def __init__(self, total: int, stream=sys.stderr):
        self.total, self.t0, self.stream = max(total, 1), time.time(), stream
        self.parts, self.skipped, self.lock = {}, 0.0, threading.Lock()

    @property
    def done(self) -> float:
        return sum(self.parts.values())

    def skip(self, amount: float = 1.0):
        """`amount` of the progress set next was loaded, not computed."""
        with self.lock:
            self.skipped += amount

    def set(self, part, value):
        with self.lock:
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


def check_run(process_index: int | None, process_count: int | None, concurrent: bool) -> tuple[int, int]:
    """`run_sweep`'s process place (index, count) and concurrency, validated (`ConfigError`)."""
    index = jax.process_index() if process_index is None else int(process_index)
    count = jax.process_count() if process_count is None else int(process_count)
    if not (count >= 1 and 0 <= index < count):
        raise ConfigError(f"need 0 <= process_index < process_count, got {index} of {count}")
    if concurrent and jax.default_backend() == "cpu":
        raise ConfigError("concurrent methods need a GPU (or TPU): on the CPU two executions at once can "
                          "wedge XLA's thread pool")
    return index, count


def run_sweep(spec: SweepSpec, out_dir: str, *, progress: bool = True, process_index: int | None = None,
              process_count: int | None = None, wait_s: float = 24 * 3600.0, poll_s: float = 2.0,
              concurrent: bool = False):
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
        concurrent: run the methods of a chunk at once, one thread each, on the same devices. The
            same table (each method computes what it would alone); for a GPU, where a paper-size closed
            loop is bound by the latency of its sequential stage recursions and leaves the device
            mostly idle, so two methods' kernels can share it. Not part of the key. Refused on the
            CPU: there two executions at once can wedge XLA's CPU thread pool (measured: twice in
            three tries, both threads waiting on their results forever), and they would share its
            cores anyway.

    Returns:
        The table rows (list of dicts), one per method and direction, on process 0; None elsewhere.
    """
    t0 = time.time()
    index, count = check_run(process_index, process_count, concurrent)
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
    each = _in_threads if concurrent else (lambda f, ms: [f(m) for m in ms])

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

        first = dict(zip(methods, each(first_of, methods)))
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

        second = dict(zip(methods, each(second_of, methods)))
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


def _in_threads(f, items) -> list:
    """[f(x) for x in items], each call in a thread of its own; the first exception is raised
    once all have ended. Daemon threads, joined in short waits: Ctrl-C stops the process at once
    (every file is written atomically, so nothing finished is lost)."""
    out, errors = [None] * len(items), [None] * len(items)

    def run(i, x):
        try:
            out[i] = f(x)
        except BaseException as e:  # noqa: BLE001  (re-raised in the calling thread)
            errors[i] = e

    threads = [threading.Thread(target=run, args=(i, x), daemon=True, name=f"sweep-{x}") for i, x in enumerate(items)]
    for t in threads:
        t.start()
    for t in threads:
        while t.is_alive():
            t.join(0.5)
    for e in errors:
        if e is not None:
            raise e
    return out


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
