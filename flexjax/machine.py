"""What machine a run ran on: devices, host and package versions, and the time."""

from __future__ import annotations

import datetime as _dt
import os
import platform
import sys

import jax
import numpy as np


def utc_now() -> str:
    """The current UTC time, ISO 8601 to the second."""
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def device_info() -> dict:
    """The JAX devices, the host and the versions of flexjax and the packages it measures against,
    for the records that runs write (sweep.json, the benchmarks' JSON)."""
    devs = jax.devices()
    info = {
        "default_backend": jax.default_backend(),
        "devices": [str(d) for d in devs],
        "device_kind": devs[0].device_kind,
        "platform": devs[0].platform,
        "device_count": len(devs),
        "x64_enabled": bool(jax.config.jax_enable_x64),
        "jax_version": jax.__version__,
        "jaxlib_version": getattr(jax.lib, "__version__", None) or _version("jaxlib"),
        "numpy_version": np.__version__,
        "python": sys.version.split()[0],
        "host_platform": platform.platform(),
        "host_cpu_count": os.cpu_count(),
        "host_node": platform.node(),
        "flexjax_version": _version_flexjax(),
    }
    try:
        stats = devs[0].memory_stats()
        if stats:
            info["device_memory_bytes"] = int(stats.get("bytes_limit", 0))
    except Exception:
        pass
    for pkg in ("jaxopt", "qpsolvers", "proxsuite", "osqp", "daqp", "quadprog"):
        info[f"{pkg}_version"] = _version(pkg)
    return info


def _version(pkg: str):
    try:
        from importlib.metadata import version

        return version(pkg)
    except Exception:
        return None


def _version_flexjax():
    import flexjax

    return getattr(flexjax, "__version__", None)
