"""How many XLA CPU devices a frame's tiles are split over: :func:`use_cpu_devices`.

Importing volren changes nothing in the process.  A frame runs on every device of JAX's
default backend (``RenderOptions.devices`` limits that); on CPUs JAX gives one device
unless asked, and one program per core traces the ray pool's many small per-step
operations far better than XLA's intra-op threads do.  The command line and the
benchmarks call :func:`use_cpu_devices` first; a library user may too, before anything
initialises JAX's backends (XLA reads the flag once, when the CPU backend starts).
"""

from __future__ import annotations

import os
import re
import warnings

ENV = "VOLREN_CPU_DEVICES"
MAX_DEFAULT = 8
_FLAG = "--xla_force_host_platform_device_count"


def _backends_started() -> bool:
    try:
        from jax._src import xla_bridge
        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):  # a JAX without the query: assume not started
        return False


def default_count() -> int:
    """``$VOLREN_CPU_DEVICES`` if set (a positive integer), else one per core up to 8."""
    env = os.environ.get(ENV, "").strip()
    if env:
        if not re.fullmatch(r"[0-9]+", env) or int(env) < 1:
            raise ValueError(f"{ENV}={env!r}: expected a positive integer number of CPU devices")
        return int(env)
    return max(1, min(os.cpu_count() or 1, MAX_DEFAULT))


def use_cpu_devices(n: int | None = None) -> int:
    """Ask XLA for ``n`` CPU devices (default :func:`default_count`); returns the count asked.

    Sets ``--xla_force_host_platform_device_count`` in ``XLA_FLAGS`` (replacing a count
    already there).  It must run before JAX starts its backends; afterwards it cannot take
    effect, and it warns (``RuntimeWarning``) unless JAX already has ``n`` CPU devices.
    """
    if n is None:
        n = default_count()
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"use_cpu_devices: n must be a positive integer, got {n!r}")
    if _backends_started():
        import jax
        have = len(jax.devices("cpu"))
        if have != n:
            warnings.warn(f"use_cpu_devices({n}) came after JAX started its backends with {have} CPU "
                          f"device(s): it has no effect; call it before any JAX computation",
                          RuntimeWarning, stacklevel=2)
        return have
    flags = re.sub(rf"{_FLAG}=\S*", "", os.environ.get("XLA_FLAGS", "")).strip()
    os.environ["XLA_FLAGS"] = f"{flags} {_FLAG}={n}".strip()
    return n
