"""A sweep's stored results: chunk files, each search round and reference run of a chunk, under the
sweep's key, written atomically, so an interrupted sweep resumes where it stopped (`flexjax.sweep`)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
import zipfile

import jax
import numpy as np

from flexjax.files import atomic_json, atomic_write, json_safe
from flexjax.search import AtPush

AT_FIELDS = tuple(f.name for f in dataclasses.fields(AtPush))  # stored as at_<field>


def read_json(path):
    """The JSON dict stored at `path`, or None (missing, partial, not UTF-8, or not a dict)."""
    try:
        with open(path, encoding="utf-8") as f:
            d = json.load(f)
    except (OSError, ValueError):  # json.JSONDecodeError and UnicodeDecodeError are ValueErrors
        return None
    return d if isinstance(d, dict) else None


def load_chunk(path, key):
    """The JSON dict stored at `path` if its key is `key`, else None (missing, partial, stale or not
    a chunk at all: computed again)."""
    d = read_json(path)
    return d if d is not None and d.get("key") == key else None


def cached_chunk(path, key, compute):
    """The chunk stored at `path` under `key`, or `compute()` written there atomically first (with
    the seconds it took, "elapsed_s")."""
    got = load_chunk(path, key)
    if got is None:
        t0 = time.time()
        got = {"key": key, **compute()}
        got["elapsed_s"] = time.time() - t0
        atomic_json(path, got)
    return got


def round_store(out_dir, key, name, c):
    """The `search_batch` rounds memo of chunk c of method `name`: each round's (recovered, recovery
    time) in out_dir/chunks/rounds/{name}_{c:04d}_round{i}.json, written atomically as soon as the
    round is done, under the sweep's key and a hash of the round's pushes, and reused when both
    match. So a chunk interrupted between rounds resumes at its next round: on a GPU a paper-size
    chunk takes several rounds of ~600 closed-loop samples each (~0.16 s a sample on an H100), longer
    than one job may run. Its reference runs are stored too (`reference_store`)."""
    def cached(i, mags, want, compute):
        path = os.path.join(out_dir, "chunks", "rounds", f"{name}_{c:04d}_round{i}.json")
        w = np.ones(mags.shape[0], bool) if want is None else np.asarray(want, bool)
        tag = hashlib.sha256(np.ascontiguousarray(mags, np.float64).tobytes() + w.tobytes()).hexdigest()
        got = load_chunk(path, key)
        if got is not None and got.get("pushes") == tag:
            return (np.asarray(got["recovered"], bool).reshape(mags.shape),
                    floats(got["recovery_time_s"]).reshape(mags.shape))
        t0 = time.time()
        rec, rt = compute()
        atomic_json(path, {"key": key, "pushes": tag, "recovered": jsonable(rec.reshape(-1)),
                           "recovery_time_s": jsonable(rt.reshape(-1)), "elapsed_s": time.time() - t0})
        return rec, rt

    return cached


def skipping(rounds, bar):
    """The rounds memo `rounds` (`round_store`), telling the progress bar (if any) of each round it
    loads instead of computing (one unit of progress, `_Progress.skip`)."""
    def cached(i, mags, want, compute):
        ran = []
        out = rounds(i, mags, want, lambda: ran.append(True) or compute())
        if bar is not None and not ran:
            bar.skip()
        return out

    return cached


def reference_store(out_dir, key, name, c):
    """The `batch_setup` references memo of chunk c of method `name`: the `trials.Pool` and
    `AtPush` of its unpushed reference runs in out_dir/chunks/rounds/{name}_{c:04d}_reference.npz,
    written atomically once computed, under the sweep's key, and reused when the key and every
    array's shape and dtype match. So a resumed chunk does not simulate them again (on an H100 the
    paper-size reference run, 851 samples in a row, takes ~140 s of each resumed job)."""
    path = os.path.join(out_dir, "chunks", "rounds", f"{name}_{c:04d}_reference.npz")

    def cached(compute, shapes, sharding):
        try:
            with np.load(path) as f:
                if str(f["key"]) == key:
                    like, treedef = jax.tree_util.tree_flatten(shapes())
                    got = [f[f"pool_{i}"] for i in range(len(like))]
                    if all(g.shape == l.shape and g.dtype == l.dtype for g, l in zip(got, like)):
                        return (treedef.unflatten([jax.device_put(g, sharding) for g in got]),
                                AtPush(**{k: f[f"at_{k}"] for k in AT_FIELDS}))
        except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
            pass  # missing, partial or stale: computed again
        t0 = time.time()
        pool, at_push = compute()
        arrays = {f"pool_{i}": np.asarray(a) for i, a in enumerate(jax.tree_util.tree_leaves(pool))}
        elapsed = np.array(time.time() - t0)
        atomic_write(path, lambda f: np.savez(f, key=np.array(key), elapsed_s=elapsed, **arrays,
                                              **{f"at_{k}": getattr(at_push, k) for k in AT_FIELDS}), "wb")
        return pool, at_push

    return cached


def jsonable(a):
    """A 1-D array as a JSON list: bools, or floats with inf, -inf and NaN as the strings "inf",
    "-inf" and "nan" (JSON has no such numbers), which `floats` reads back as they were."""
    a = np.asarray(a)
    return a.tolist() if a.dtype == bool else json_safe(a.astype(float).tolist())


def floats(lst):
    """A stored JSON list (numbers, or "inf", "-inf", "nan" strings) back as a float array."""
    return np.array([float(x) for x in lst], dtype=float)


def stored_compute_s(out_dir: str, key: str) -> float:
    """Seconds spent computing the stored parts of the sweep `key` in out_dir: every search round,
    reference run and common-push run, summed over the processes and invocations that computed them
    (work lost to an interruption is not in it). For a sweep spread over several jobs this is what
    an uninterrupted single-process run would have spent in them; `sweep.json`'s wall_time_s is the
    last invocation's alone."""
    total = 0.0
    rounds = os.path.join(out_dir, "chunks", "rounds")
    for name in sorted(os.listdir(rounds)):
        path = os.path.join(rounds, name)
        if name.endswith(".json"):
            got = load_chunk(path, key)
            total += float(got.get("elapsed_s", 0.0)) if got else 0.0
        elif name.endswith("_reference.npz"):
            try:
                with np.load(path) as f:
                    total += float(f["elapsed_s"]) if str(f["key"]) == key else 0.0
            except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
                pass
    chunks = os.path.join(out_dir, "chunks")
    for name in sorted(os.listdir(chunks)):
        if name.startswith("common_") and name.endswith(".json"):
            got = load_chunk(os.path.join(chunks, name), key)
            total += float(got.get("elapsed_s", 0.0)) if got else 0.0
    return total


def foreign_sweep(out_dir: str, key: str):
    """(key, path) of a file in out_dir that belongs to a sweep other than `key` (sweep.json, a chunk
    or a round), or None. Chunk names carry no key, so another sweep would overwrite them."""
    paths = [os.path.join(out_dir, "sweep.json")]
    for sub in ("chunks", os.path.join("chunks", "rounds")):
        d = os.path.join(out_dir, sub)
        paths += [os.path.join(d, n) for n in sorted(os.listdir(d)) if n.endswith(".json")] if os.path.isdir(d) else []
    for path in paths:
        other = (read_json(path) or {}).get("key")  # missing, partial or not ours: nothing to protect
        if isinstance(other, str) and other != key:
            return other, path
    rounds = os.path.join(out_dir, "chunks", "rounds")
    for name in sorted(os.listdir(rounds)) if os.path.isdir(rounds) else ():
        if name.endswith("_reference.npz"):  # a chunk's reference runs (`reference_store`)
            other = npz_key(os.path.join(rounds, name))
            if other is not None and other != key:
                return other, os.path.join(rounds, name)
    return None


def npz_key(path):
    """The `key` stored in the .npz file at `path`, or None (missing, partial or not ours)."""
    try:
        with np.load(path) as f:
            return str(f["key"])
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
        return None
