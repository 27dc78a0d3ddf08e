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
import sys
import warnings
from pathlib import Path

from .errors import OptionsError

ENV = "VOLREN_CPU_DEVICES"
MAX_DEFAULT = 8
_FLAG = "--xla_force_host_platform_device_count"


def _backends_started() -> bool:
    if "jax" not in sys.modules:  # nothing can have started them; and asking would import jax (seconds)
        return False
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
            raise OptionsError(f"{ENV}={env!r}: expected a positive integer number of CPU devices")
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
        raise OptionsError(f"use_cpu_devices: n must be a positive integer, got {n!r}")
    if _backends_started():
        import jax

        have = len(jax.devices("cpu"))
        if have != n:
            warnings.warn(
                f"use_cpu_devices({n}) came after JAX started its backends with {have} CPU "
                f"device(s): it has no effect; call it before any JAX computation",
                RuntimeWarning,
                stacklevel=2,
            )
        return have
    flags = re.sub(rf"{_FLAG}=\S*", "", os.environ.get("XLA_FLAGS", "")).strip()
    os.environ["XLA_FLAGS"] = f"{flags} {_FLAG}={n}".strip()
    return n


CACHE_ENV = "VOLREN_CACHE_DIR"
_OFF = ("", "0", "off", "no", "none", "false")


def compilation_cache_dir() -> Path | None:
    """Where :func:`use_compilation_cache` keeps compiled kernels: ``$VOLREN_CACHE_DIR`` if
    set (``off``, ``0``, ``no`` or empty: no cache), else ``$XDG_CACHE_HOME/volren/jax``
    (``~/.cache/volren/jax``)."""
    env = os.environ.get(CACHE_ENV)
    if env is not None:
        return None if env.strip().lower() in _OFF else Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or "~/.cache"
    return Path(base).expanduser() / "volren" / "jax"


def use_compilation_cache(path: str | os.PathLike | None = None) -> Path | None:
    """Turn on JAX's persistent compilation cache in ``path`` (default
    :func:`compilation_cache_dir`; None there means off); returns the folder used or None.

    A process that renders a shape it has compiled before (any earlier process of this
    user) then loads the kernel instead of compiling it, and volren's own kernels whole,
    without tracing them (:mod:`volren.kernels.executables`, in the folder's
    ``volren-executables``): the command line's first frame takes 0.3 s instead of several
    (bench/log/2026-12-23-start-up.md).  Entries are keyed on the program, its shapes, the JAX version and
    the devices, so a stale entry is never used.  The command line calls this; a library
    user may.
    """
    folder = compilation_cache_dir() if path is None else Path(path).expanduser()
    if folder is None:
        return None
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        warnings.warn(f"compilation cache {folder}: {exc}; compiling without it", RuntimeWarning, stacklevel=2)
        return None
    import jax

    jax.config.update("jax_compilation_cache_dir", str(folder))
    # the renderer's kernels compile in seconds, its small helpers in well under one:
    # keep every entry, so no kernel call in a new process waits on the compiler
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return folder
