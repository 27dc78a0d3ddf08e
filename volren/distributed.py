"""Frames over the devices of several processes or hosts, on JAX's own multi-process
runtime (``jax.distributed``): :func:`initialize`, then :func:`volren.render`,
:func:`volren.render_adaptive` and :func:`volren.render_sequence` as in one process.

After :func:`initialize` every process of the run holds the same scene and calls the
same renders in the same order (SPMD: JAX's rule for several processes).  A frame then
splits its tiles over the devices of every process (``jax.devices()``: the global mesh)
and every process gets the whole frame back (image, :class:`~volren.tilework.TileWork`,
adaptive trace), bit-identical to one process: a ray's value does not depend on which
device traces it.  ``render_sequence(..., split="frames")`` instead gives each process
whole frames (every N-th, on its own devices) and shares the finished frames, for
throughput on long sequences.

A process that stops, fails or never starts would leave the others waiting for ever in
a collective.  :func:`initialize` fails with one line after ``timeout`` seconds when a
process does not join, and every wait on the other processes (:func:`watched`) ends the
process with one line on stderr and exit status :data:`EXIT_TIMEOUT` after ``timeout``
seconds without an answer: a blocked collective cannot be interrupted, so exiting is the
only way out that does not hang.  In one process nothing here runs and nothing waits.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import re
import sys
import threading
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from itertools import islice

from .errors import OptionsError, VolrenError

COORDINATOR_ENV = "VOLREN_COORDINATOR"
NUM_PROCESSES_ENV = "VOLREN_NUM_PROCESSES"
PROCESS_ID_ENV = "VOLREN_PROCESS_ID"
TIMEOUT_ENV = "VOLREN_DISTRIBUTED_TIMEOUT"
DEFAULT_TIMEOUT = 300  # seconds: a peer may be compiling the frame's kernel (tens of seconds on 2 cores)
EXIT_TIMEOUT = 3  # exit status of a process whose peers stopped answering
SPLITS = ("tiles", "frames")


class DistributedError(VolrenError):
    """The processes of a run could not start together, or one of them failed."""


@dataclass(frozen=True)
class Session:
    """This process's place in the run: ``process_id`` of ``num_processes``."""

    coordinator: str
    num_processes: int
    process_id: int
    local_devices: int
    timeout: float


_session: Session | None = None
_local = threading.local()  # .depth > 0: frames use this process's devices only (split="frames")


def _positive(value, what: str, *, zero: bool = False) -> int:
    if isinstance(value, str):
        value = value.strip()
        if not re.fullmatch(r"[0-9]+", value):
            raise OptionsError(f"{what}: expected a {'non-negative' if zero else 'positive'} integer, got {value!r}")
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int) or value < (0 if zero else 1):
        raise OptionsError(f"{what}: expected a {'non-negative' if zero else 'positive'} integer, got {value!r}")
    return value


def check_coordinator(address: str) -> str:
    """``HOST:PORT`` (port 1-65535; an IPv6 host in brackets), as given."""
    m = re.fullmatch(r"(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):([0-9]{1,5})", str(address).strip())
    if not m or not 1 <= int(m.group(2)) <= 65535:
        raise OptionsError(f"coordinator {address!r}: expected HOST:PORT (a port from 1 to 65535)")
    return str(address).strip()


def timeout_from_env() -> float:
    """``$VOLREN_DISTRIBUTED_TIMEOUT`` seconds (a positive number), else :data:`DEFAULT_TIMEOUT`."""
    env = os.environ.get(TIMEOUT_ENV, "").strip()
    if not env:
        return float(DEFAULT_TIMEOUT)
    try:
        t = float(env)
    except ValueError:
        t = -1.0
    if not t > 0 or t == float("inf"):
        raise OptionsError(f"{TIMEOUT_ENV}={env!r}: expected a positive number of seconds")
    return t


def from_environment() -> dict | None:
    """``initialize``'s arguments from ``$VOLREN_COORDINATOR``, ``$VOLREN_NUM_PROCESSES`` and
    ``$VOLREN_PROCESS_ID`` (all three or none), or None when none is set."""
    names = (COORDINATOR_ENV, NUM_PROCESSES_ENV, PROCESS_ID_ENV)
    vals = [os.environ.get(n, "").strip() for n in names]
    if not any(vals):
        return None
    if not all(vals):
        missing = ", ".join(f"${n}" for n, v in zip(names, vals) if not v)
        raise OptionsError(
            f"a run over several processes needs ${COORDINATOR_ENV}, ${NUM_PROCESSES_ENV} and "
            f"${PROCESS_ID_ENV}; {missing} not set"
        )
    return dict(
        coordinator=vals[0],
        num_processes=_positive(vals[1], f"${NUM_PROCESSES_ENV}"),
        process_id=_positive(vals[2], f"${PROCESS_ID_ENV}", zero=True),
    )


def _backends_started() -> bool:
    from .devices import _backends_started as started

    return started()


def initialize(
    coordinator: str,
    num_processes: int,
    process_id: int,
    *,
    local_devices: int | None = None,
    timeout: float | None = None,
) -> Session:
    """Join a run of ``num_processes`` processes (this one ``process_id``) whose process 0
    listens at ``coordinator`` (``HOST:PORT``), each with ``local_devices`` XLA CPU devices
    (default :func:`volren.devices.default_count`).  Call it before anything starts JAX's
    backends, in every process, with the same coordinator and count.  ``timeout`` (default
    ``$VOLREN_DISTRIBUTED_TIMEOUT`` or :data:`DEFAULT_TIMEOUT` seconds): how long to wait
    for the others to join, and later for each answer (:func:`watched`).

    Raises :class:`~volren.errors.OptionsError` for impossible arguments and
    :class:`DistributedError` when the processes do not all join in time.
    """
    global _session
    from .devices import default_count

    coordinator = check_coordinator(coordinator)
    n = _positive(num_processes, "num_processes")
    pid = _positive(process_id, "process_id", zero=True)
    if pid >= n:
        raise OptionsError(f"process_id {pid} is not one of the {n} processes (0 to {n - 1})")
    local = default_count() if local_devices is None else _positive(local_devices, "local_devices")
    t = timeout_from_env() if timeout is None else float(timeout)
    if not t > 0 or t == float("inf"):
        raise OptionsError(f"timeout: expected a positive number of seconds, got {timeout!r}")
    if _session is not None:
        if (_session.coordinator, _session.num_processes, _session.process_id) == (coordinator, n, pid):
            return _session
        raise OptionsError(
            f"this process already joined a run ({_session.process_id} of {_session.num_processes} "
            f"at {_session.coordinator})"
        )
    if _backends_started():
        raise OptionsError("volren.distributed.initialize must come before any JAX computation in the process")
    import jax

    jax.config.update("jax_num_cpu_devices", local)
    _session = Session(coordinator, n, pid, local, t)
    # JAX ends a process whose peers do not join (or later stop answering its heartbeats)
    # with an abort and a C++ stack trace; its deadlines are set past ours, so that the
    # one-line exit of `watched` comes first
    late = int(t) + 30
    try:
        with watched(f"joining the run at {coordinator}"):
            jax.distributed.initialize(
                coordinator_address=coordinator,
                num_processes=n,
                process_id=pid,
                initialization_timeout=late,
                heartbeat_timeout_seconds=max(late, 10 * int(t)),
                shutdown_timeout_seconds=late,
            )
    except Exception as exc:  # JAX raises RuntimeError / XlaRuntimeError / ValueError
        _session = None
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise DistributedError(f"process {pid} of {n} could not join the run at {coordinator}: {first[:300]}") from None
    return _session


def session() -> Session | None:
    """This process's :class:`Session`, or None in a run of one process."""
    return _session


def process_count() -> int:
    return 1 if _session is None else _session.num_processes


def process_index() -> int:
    return 0 if _session is None else _session.process_id


def is_main() -> bool:
    """Whether this process writes a run's outputs (process 0; the only one alone)."""
    return process_index() == 0


def shutdown() -> None:
    """Leave the run (waits for the others to leave too, at most the timeout)."""
    global _session
    if _session is None:
        return
    import jax

    with watched("leaving the run"):
        jax.distributed.shutdown()
    _session = None


def _expired(what: str, t: float) -> None:
    s = _session
    who = f"process {s.process_id} of {s.num_processes}" if s else "this process"
    sys.stderr.write(
        f"volren: error: {who}: no answer from the other processes within {t:g} s while {what} "
        f"(a process stopped, failed or never started)\n"
    )
    sys.stderr.flush()
    os._exit(EXIT_TIMEOUT)


@contextlib.contextmanager
def watched(what: str):
    """Wait on the other processes inside this block for at most the session's timeout;
    past it, one line on stderr and exit status :data:`EXIT_TIMEOUT` (see the module
    docstring).  Nothing happens in a run of one process."""
    if _session is None:
        yield
        return
    timer = threading.Timer(_session.timeout, _expired, (what, _session.timeout))
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()


def to_host(tree, what: str = "gathering a frame"):
    """``jax.device_get(tree)``, where arrays that span processes are first gathered on
    every process (``multihost_utils.process_allgather``, under :func:`watched`)."""
    import jax

    leaves = jax.tree.leaves(tree)
    if _session is None or all(getattr(x, "is_fully_addressable", True) for x in leaves):
        return jax.device_get(tree)
    from jax.experimental import multihost_utils

    def get(x):
        if getattr(x, "is_fully_addressable", True):
            return jax.device_get(x)
        return multihost_utils.process_allgather(x, tiled=True)

    with watched(what):
        return jax.tree.map(get, tree)


def exchange(obj, what: str = "sharing results") -> list:
    """Every process's ``obj`` (picklable), in process order, on every process (one
    collective of each process's pickled bytes, padded to the longest)."""
    if _session is None:
        return [obj]
    import numpy as np
    from jax.experimental import multihost_utils

    data = np.frombuffer(pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL), np.uint8)
    with watched(what):
        sizes = multihost_utils.process_allgather(np.int64(data.size))
        buf = np.zeros(int(sizes.max()), np.uint8)
        buf[: data.size] = data
        got = multihost_utils.process_allgather(buf)
    return [pickle.loads(got[i, : int(sizes[i])].tobytes()) for i in range(len(sizes))]


@contextlib.contextmanager
def own_devices():
    """Frames rendered inside this block use this process's devices only."""
    _local.depth = getattr(_local, "depth", 0) + 1
    try:
        yield
    finally:
        _local.depth -= 1


def frame_devices() -> list:
    """The devices a frame may use: every process's (``jax.devices()``), or this
    process's inside :func:`own_devices`."""
    import jax

    return jax.local_devices() if getattr(_local, "depth", 0) else jax.devices()


def check_split(split: str) -> str:
    if split not in SPLITS:
        raise OptionsError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
    return split


def split_frames(render_one, items: Iterable) -> Iterator:
    """``render_one(item)`` for each item (a camera, say), each process rendering every
    N-th on its own devices; yields every result (:func:`portable`), in order, on every
    process.  A render that raises raises the same error on every process, at its place."""
    n, me = process_count(), process_index()
    it = iter(items)
    done = 0
    while True:
        batch = list(islice(it, n))  # (every process makes every item: the same cameras)
        if not batch:
            return
        mine = None
        if me < len(batch):
            try:
                with own_devices():
                    mine = (True, portable(render_one(batch[me])))
            except Exception as exc:
                mine = (False, _picklable(exc))
        got = exchange(mine, f"sharing frames {done} to {done + len(batch) - 1}") if n > 1 else [mine]
        for ok, value in got[: len(batch)]:  # type: ignore[misc]  # (the first len(batch) processes each sent a pair)
            if not ok:
                raise value
            done += 1
            yield value


def _picklable(exc: Exception) -> Exception:
    """``exc``, or a :class:`DistributedError` with its message where it does not pickle."""
    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:
        return DistributedError(f"process {process_index()}: {type(exc).__name__}: {exc}")


def portable(result):
    """``result`` (a Frame, or a tuple holding Frames) with nothing left on the devices:
    a frame's lazy per-pixel counters read, so that it can be sent to another process."""
    import dataclasses

    import numpy as np

    if isinstance(result, tuple):
        return tuple(portable(v) for v in result)
    counters = getattr(result, "counters", None)
    if (
        dataclasses.is_dataclass(result)
        and not isinstance(result, type)
        and counters is not None
        and not isinstance(counters, np.ndarray)
    ):
        result = dataclasses.replace(result, counters=np.asarray(counters))
    return result
