"""On-disk cache of derived data sets (the resampled heads, the 1UBI density map).

Building ``head`` (a trilinear resampling of head-scaleddown2 to 256 x 256 x 226) or the
1UBI map (a density sum over every atom) takes seconds; the notebooks, the report and the
benchmarks each start a new process and would repeat it.  :func:`cached_array` keeps the
built array as ``.npy`` under :func:`dataset_cache_dir`, keyed by a name, the build's
version and the source files' sizes and modification times, so an edited source or a
changed recipe is a new entry, never a stale one.  Entries are written atomically.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .atomic import atomic_target

CACHE_ENV = "VOLREN_DATASET_CACHE"
_OFF = ("", "0", "off", "no", "none", "false")


def dataset_cache_dir() -> Path | None:
    """``$VOLREN_DATASET_CACHE`` if set (``off``/``0``/empty: no disk cache), else
    ``$XDG_CACHE_HOME/volren/datasets`` (``~/.cache/volren/datasets``)."""
    env = os.environ.get(CACHE_ENV)
    if env is not None:
        return None if env.strip().lower() in _OFF else Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or "~/.cache"
    return Path(base).expanduser() / "volren" / "datasets"


def _key(name: str, version: str, sources) -> str:
    h = hashlib.sha256(f"{name}|{version}".encode())
    for s in sources:
        st = Path(s).stat()
        h.update(f"|{Path(s).resolve()}|{st.st_size}|{st.st_mtime_ns}".encode())
    return f"{name}-{h.hexdigest()[:16]}.npy"


def cached_array(name: str, version: str, sources, build: Callable[[], np.ndarray],
                 folder: str | os.PathLike | None = None) -> np.ndarray:
    """``build()``'s array, read from the disk cache when an entry for (name, version,
    sources) exists, else built and stored there (best effort: an unwritable cache folder
    only costs the rebuild next time).  A damaged entry is rebuilt.  ``folder``: cache in
    that folder instead of :func:`dataset_cache_dir`."""
    folder = dataset_cache_dir() if folder is None else Path(folder)
    if folder is None:
        return build()
    path = folder / _key(name, version, sources)
    if path.is_file():
        try:
            return np.load(path, allow_pickle=False)
        except (OSError, ValueError):
            pass  # truncated or foreign file: rebuild below
    arr = np.ascontiguousarray(build())
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with atomic_target(path) as tmp:
            np.save(tmp, arr, allow_pickle=False)
    except OSError:
        pass
    return arr
