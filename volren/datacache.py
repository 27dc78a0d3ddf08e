"""On-disk cache of derived data sets (the resampled heads, the 1UBI density map).

Building ``head`` (a trilinear resampling of head-scaleddown2 to 256 x 256 x 226) or the
1UBI map (a density sum over every atom) takes seconds; the notebooks, the report and the
benchmarks each start a new process and would repeat it.  :func:`cached_array` keeps the
built array as an ``.npz`` under :func:`dataset_cache_dir`, keyed by a name, the build's
version and the source files' sizes and modification times, so an edited source or a
changed recipe is a new entry, never a stale one.  Entries are written atomically and
carry their key, shape, dtype and checksum, so a damaged or replaced one is rebuilt.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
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
    return f"{name}-{h.hexdigest()[:16]}"


def _digest(arr: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(arr).data).hexdigest()


def _meta(key: str, arr: np.ndarray) -> dict:
    """What an entry must equal: the key it was made for, its shape, dtype and checksum."""
    return {"key": key, "shape": list(arr.shape), "dtype": arr.dtype.str, "sha256": _digest(arr)}


def _read(path: Path, key: str, shape: tuple[int, ...] | None) -> np.ndarray | None:
    """The entry at ``path`` if it is whole and is the one for ``key`` (and of ``shape``
    when given), else None (missing, empty, truncated, foreign, or another entry's)."""
    try:
        z = np.load(path, allow_pickle=False)
        if not isinstance(z, np.lib.npyio.NpzFile):  # a bare .npy: not an entry
            return None
        with z:
            meta = json.loads(bytes(z["meta"]).decode("utf-8"))
            arr = z["data"]
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, UnicodeDecodeError):
        return None
    if not isinstance(meta, dict) or meta != _meta(key, arr) or (shape is not None and arr.shape != tuple(shape)):
        return None
    return arr


def cached_array(
    name: str,
    version: str,
    sources,
    build: Callable[[], np.ndarray],
    folder: str | os.PathLike | None = None,
    shape: tuple[int, ...] | None = None,
) -> np.ndarray:
    """``build()``'s array, read from the disk cache when an entry for (name, version,
    sources) exists, else built and stored there (best effort: an unwritable cache folder
    only costs the rebuild next time).  Each entry (an ``.npz``) carries what it must
    equal: the key it was made for and its array's shape, dtype and SHA-256; an entry that
    does not (empty, truncated, replaced, of another shape than ``shape`` when given) is
    rebuilt and replaced.  ``folder``: cache in that folder instead of :func:`dataset_cache_dir`."""
    folder = dataset_cache_dir() if folder is None else Path(folder)
    if folder is None:
        return _checked(build(), name, shape)
    key = _key(name, version, sources)
    path = folder / f"{key}.npz"
    if path.is_file():
        arr = _read(path, key, shape)
        if arr is not None:
            return arr
    arr = _checked(np.ascontiguousarray(build()), name, shape)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        meta = np.frombuffer(json.dumps(_meta(key, arr)).encode("utf-8"), np.uint8)
        with atomic_target(path) as tmp, open(tmp, "xb") as fh:
            np.savez(fh, data=arr, meta=meta)
    except OSError:
        pass
    return arr


def _checked(arr: np.ndarray, name: str, shape: tuple[int, ...] | None) -> np.ndarray:
    if shape is not None and arr.shape != tuple(shape):  # a build that disagrees with its caller: a bug
        raise AssertionError(f"dataset cache: {name} built with shape {arr.shape}, expected {tuple(shape)}")
    return arr
