"""Atomic file writes: every result a sweep or a benchmark leaves behind is written whole or not at
all, so an interrupted run (Ctrl-C, a killed job, a full disk) never leaves a truncated file, and a
reader never sees a partial one."""

from __future__ import annotations

import json
import math
import os
import uuid


def atomic_write(path, write, mode="w", **open_kw):
    """Write `path` atomically: `write(f)` into a fresh temporary file beside it (`open(tmp, mode,
    **open_kw)`), synced, then renamed over `path`, and the directory synced. A failed or
    interrupted write removes its temporary file and leaves `path` as it was. The
    temporary name is random (a UUID) and created exclusively, so concurrent writers of one path
    (threads, processes, hosts sharing a directory) never mix their bytes: the last rename wins
    whole. The file gets the usual permissions (the umask's), as with a plain `open`. `mode`:
    "w" or "wb"."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_write: mode must be 'w' or 'wb', got {mode!r}")
    path = os.fspath(path)
    tmp = f"{path}.{uuid.uuid4().hex}.tmp"
    try:
        with open(tmp, mode.replace("w", "x"), **open_kw) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    _sync_directory(os.path.dirname(path) or ".")


def _sync_directory(directory):
    """fsync a directory, so that a rename in it survives a power loss too (POSIX; a platform
    that cannot open a directory skips it)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def json_safe(obj):
    """`obj` with every non-finite float (inf, -inf, NaN; numpy float64 included) replaced by the
    string "inf", "-inf" or "nan", inside dicts, lists and tuples (tuples become lists): JSON has no
    such numbers, and Python's `json` would write the non-standard `Infinity` / `NaN`. `float(s)`
    reads each string back as the number it was."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else str(obj)
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


def atomic_json(path, obj, indent=None, default=None):
    """Write `obj` as standard JSON to `path` atomically (`atomic_write`), non-finite floats as
    strings (`json_safe`); `default` as for `json.dump`."""
    atomic_write(path, lambda f: json.dump(json_safe(obj), f, indent=indent, default=default, allow_nan=False))
