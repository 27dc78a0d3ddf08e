"""Compiled kernels kept on disk whole, so a new process runs its first frame without
tracing, lowering or compiling anything: :func:`run`.

JAX's persistent compilation cache (:func:`volren.devices.use_compilation_cache`) keeps
the compiled code, but finds it by the lowered program: every new process still traces
and lowers the kernel first (0.9 of a 1.2 s first frame of head-scaleddown2 on 2 cores).
Here a kernel's executable (``jax.experimental.serialize_executable``) is stored under a
key of everything the program is made from: the kernel's name and static
:class:`~volren.kernels.types.Config`, each argument's shape, dtype and placement, the
devices, the JAX and jaxlib versions, the x64 switch, ``XLA_FLAGS``, the processor, and
a digest of volren's source.  A process that finds its key loads the executable (0.05-0.2
s) and calls it; one that does not compiles the kernel itself (with JAX's cache off for
that compilation: an executable JAX's cache gives back re-serializes without some of its
functions), serializes it before its first run, and stores it once the stored form,
loaded again, has computed the same outputs bit for bit.  A kernel that does not
serialize gets an empty entry, the verdict that later processes jit it as before.
Entries are written atomically and checked when read (magic, their key inside, their
length); a damaged, truncated or foreign entry is compiled again and replaced, never
used, and so is a loaded executable that fails on its first call.  Only where the
compilation cache is on (the same folder's ``volren-executables``), and only in a run
of one process.  In a process each key is loaded once; with no store the kernel is the
plain jitted function.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import platform
import threading
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path
from typing import Any

import jax
import numpy as np

from .placement import by_ids

FOLDER = "volren-executables"
MAGIC = b"volren-executable-1\n"
UNSTORABLE = "unstorable"  # an entry's verdict: this kernel does not serialize; jit it (JAX's own cache)
_loaded: dict[tuple, Callable[..., Any]] = {}  # key -> the executable (or the jitted kernel) to call
_lock = threading.Lock()
counts = {"loaded": 0, "compiled": 0, "stored": 0, "rejected": 0}  # this process's, for tests and benchmarks


@lru_cache(maxsize=1)
def source_digest() -> str:
    """SHA-256 of every module of volren (paths and contents)."""
    pkg = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for p in sorted(pkg.rglob("*.py"), key=lambda q: q.relative_to(pkg).as_posix()):
        h.update(p.relative_to(pkg).as_posix().encode() + b"\0" + p.read_bytes() + b"\0")
    return h.hexdigest()


@lru_cache(maxsize=1)
def _machine() -> str:
    """The processor (model and feature flags: compiled CPU code may use any of them)."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        keep = [ln for ln in lines if ln.startswith(("model name", "flags"))][:2]
    except OSError:
        keep = []
    import jaxlib

    return "|".join([platform.machine(), platform.processor(), jaxlib.__version__, *keep])


def folder() -> Path | None:
    """Where executables are stored: beside JAX's compilation cache, when it is on."""
    # (an option jax.config holds as a property set at run time, unseen by type checkers;
    # config.read() refuses options that have a context manager, as this one has)
    base = jax.config.jax_compilation_cache_dir  # type: ignore[attr-defined]
    return Path(base) / FOLDER if base else None


def _describe(x: Any) -> tuple:
    """An argument's shape, dtype and placement (host arrays: none)."""
    if isinstance(x, jax.Array):
        s = x.sharding
        mesh = getattr(s, "mesh", None)
        if mesh is not None:
            ids = tuple(d.id for d in mesh.devices.flat)
        else:  # (Sharding.device_set is typed with jaxlib's Device, a compiled class without stubs)
            ids = tuple(sorted(d.id for d in s.device_set))  # type: ignore[attr-defined]
        return (tuple(x.shape), str(x.dtype), type(s).__name__, ids, str(getattr(s, "spec", "")))
    a = np.asarray(x)
    return (tuple(a.shape), str(a.dtype), "host")


def _key(name: str, static: Any, args: tuple) -> tuple:
    leaves, tree = jax.tree.flatten(args)
    return (name, static, str(tree), tuple(_describe(x) for x in leaves))


def _disk_name(key: tuple) -> tuple[str, bytes]:
    x64 = jax.config.jax_enable_x64  # type: ignore[attr-defined]  # (as in folder())
    text = repr(
        (
            key,
            jax.__version__,
            bool(x64),
            os.environ.get("XLA_FLAGS", ""),
            tuple((d.id, d.platform, d.device_kind) for d in jax.devices()),
            _machine(),
            source_digest(),
        )
    )
    return hashlib.sha256(text.encode()).hexdigest()[:32], text.encode()


def _read(path: Path, text: bytes) -> Callable[..., Any] | str | None:
    """The executable stored at ``path`` for ``text``, or None (absent, damaged, other key)."""

    try:
        data = path.read_bytes()
    except OSError:
        return None
    try:
        if not data.startswith(MAGIC):
            raise ValueError("not an executable of volren")
        head = len(MAGIC)
        n_text = int.from_bytes(data[head : head + 8], "little")
        if data[head + 8 : head + 8 + n_text] != text:
            raise ValueError("another key")
        n_body = int.from_bytes(data[head + 8 + n_text : head + 16 + n_text], "little")
        body = data[head + 16 + n_text :]
        if len(body) != n_body:
            raise ValueError("truncated")
        return UNSTORABLE if n_body == 0 else _load(body)
    except Exception:
        counts["rejected"] += 1
        return None


def _fresh(lowered: jax.stages.Lowered) -> jax.stages.Compiled:
    """``lowered.compile()`` by XLA itself: an executable that JAX's persistent cache gave
    back does not serialize whole on CPU (a function of it goes missing), so the cache is
    off for this one compilation."""
    from jax.experimental.compilation_cache import compilation_cache

    jax.config.update("jax_enable_compilation_cache", False)
    compilation_cache.reset_cache()
    try:
        return lowered.compile()
    finally:
        jax.config.update("jax_enable_compilation_cache", True)
        compilation_cache.reset_cache()


def _same(a: Any, b: Any) -> bool:
    la, lb = jax.tree.leaves(jax.device_get(a)), jax.tree.leaves(jax.device_get(b))
    return len(la) == len(lb) and all(np.array_equal(x, y) for x, y in zip(la, lb))


def _serialize(compiled: jax.stages.Compiled) -> bytes | None:
    """The entry's body: the executable's devices and its serialized form (None where it
    does not serialize).  Taken before its first run.  (XLA:CPU in jaxlib 0.10: once a
    sort has run in the process, sorts compiled later get a comparator that does not
    serialize, "`LessThan` is not serializable"; such a kernel is jitted as before.)"""
    from jax.experimental import serialize_executable

    try:
        # the devices it runs on, in its order (a loaded executable is given them again)
        # (a private attribute of the concrete executable, pxla.MeshExecutable; Compiled
        # types its executable as the abstract stages.Executable)
        ids = [d.id for d in compiled._executable._unloaded_executable.device_list]  # type: ignore[attr-defined]
        return pickle.dumps((ids, *serialize_executable.serialize(compiled)), protocol=pickle.HIGHEST_PROTOCOL)
    except Exception:
        return None


def _load(body: bytes) -> jax.stages.Compiled:
    from jax.experimental import serialize_executable

    ids, payload, in_tree, out_tree = pickle.loads(body)
    return serialize_executable.deserialize_and_load(payload, in_tree, out_tree, execution_devices=by_ids(ids))


def _store(path: Path, text: bytes, body: bytes | None, args: tuple, out: Any) -> None:
    """Write ``body`` to ``path`` if the executable it holds, loaded again, gives ``out``
    (the compiled kernel's result on ``args``) bit for bit; otherwise an empty entry, the
    verdict that later processes take the jitted kernel and JAX's cache instead."""
    from ..atomic import write_bytes

    try:
        if body is not None and not _same(_load(body)(*args), out):
            body = None  # (it loads, but computes something else: never used)
    except Exception:
        body = None
    counts["stored" if body is not None else "rejected"] += 1
    body = body or b""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_bytes(path, [MAGIC, len(text).to_bytes(8, "little"), text, len(body).to_bytes(8, "little"), body])
    except Exception:
        pass


def run(name: str, jitted: jax.stages.Wrapped, args: tuple, static: Any = None) -> Any:
    """``jitted(*args, static)`` (``static``: its static last argument, or None for none),
    through the store when one is on (see the module docstring)."""
    where = folder()
    if where is None or jax.process_count() > 1:
        return jitted(*args) if static is None else jitted(*args, static)
    key = _key(name, static, args)
    with _lock:
        known = _loaded.get(key)
        if known is not None:
            return known(*args)
        stem, text = _disk_name(key)
        path = where / f"{stem}.bin"
        compiled = _read(path, text)
        if isinstance(compiled, str):  # (UNSTORABLE: the one str _read gives)
            _loaded[key] = jitted if static is None else (lambda *a: jitted(*a, static))
            return _loaded[key](*args)
        if compiled is not None:
            try:  # a loaded executable that fails on its arguments is replaced, not trusted
                out = jax.block_until_ready(compiled(*args))
                counts["loaded"] += 1
                _loaded[key] = compiled
                return out
            except Exception:
                counts["rejected"] += 1
        compiled = _fresh(jitted.lower(*args) if static is None else jitted.lower(*args, static))
        counts["compiled"] += 1
        body = _serialize(compiled)
        out = compiled(*args)
        _store(path, text, body, args, out)
        _loaded[key] = compiled
        return out
