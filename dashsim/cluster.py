"""Simulations on a Dask cluster: ``--workers N`` and ``--scheduler ADDRESS`` (optional extra).

Contract
--------
``session(workers, scheduler)`` is a context giving ``None`` when neither is set (the caller
runs serially and Dask is never imported), else a :class:`Pool` on a
``dask.distributed.LocalCluster`` of ``workers`` single-threaded worker processes, or on the
running scheduler at ``scheduler``; leaving it closes what it opened.  ``run(calls, pool)``
runs every ``(fn, *args)`` call and returns the results in submission order: a plain loop
without a pool, else one future per call, with a progress bar over the futures.

A call carries records as :class:`Load` specs (a module-level loader and its small
arguments, e.g. a path), never arrays: the worker loads a record itself, once per process
(:func:`resolve`; the last :data:`CACHED` loads are kept), and a record's calls prefer the
worker it went to first (:class:`Pool`).  Functions, arguments and results
travel pickled, so they are module-level and plain (``FrameResult`` is).  An error inside a
worker is raised here as itself (a :class:`dashsim.errors.DashsimError` stays one); a worker
that dies or a scheduler that cannot be reached is a :class:`dashsim.errors.ClusterError`.
Nothing here imports jax, and Dask only once a pool is asked for.
"""

from __future__ import annotations

import argparse
import logging
import uuid
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import lru_cache

from .errors import ClusterError, OptionsError

EXTRA = 'pip install -e ".[distributed]"'
CONNECT_TIMEOUT_S = 10.0  # how long --scheduler waits for the scheduler to answer
CACHED = 2  # records a worker process keeps loaded (a head frame with its traces: about 1 GB once simulated)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--workers N`` and ``--scheduler ADDRESS`` (one or the other) on ``parser``."""
    g = parser.add_argument_group(f"running on Dask (the optional extra: {EXTRA})")
    x = g.add_mutually_exclusive_group()
    x.add_argument(
        "--workers",
        type=_count,
        metavar="N",
        help="simulate on a local Dask cluster of N worker processes, one thread each",
    )
    x.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="simulate on the running Dask scheduler at ADDRESS (tcp://HOST:PORT); its workers "
        "read the records at the paths this machine gives",
    )


def _count(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a number of worker processes, got {s!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"at least 1 worker process, got {v}")
    return v


@dataclass(frozen=True)
class Load:
    """``loader(*args)``, called where a job runs: a record as a job carries it."""

    loader: Callable
    args: tuple = ()


def resolve(x, cache: bool = True):
    """``x`` loaded when it is a :class:`Load` (once per process, unless ``cache`` is False:
    a frame used once), else ``x`` itself."""
    if not isinstance(x, Load):
        return x
    return _loaded(x) if cache else x.loader(*x.args)


@lru_cache(maxsize=CACHED)
def _loaded(spec: Load):
    return spec.loader(*spec.args)


def _call(fn, args):
    """What a worker runs: ``fn`` on the call's arguments, its :class:`Load` specs loaded."""
    return fn(*[resolve(a) for a in args])


class Pool:
    """A Dask client to map calls over (see the module docstring).

    A call whose arguments hold a record (a :class:`Load`) prefers the worker that got that
    record first (new records go to the worker with the fewest), so that each record is
    loaded and prepared (its traces relocated, its lines derived: seconds for a head frame)
    on one worker, not on all; an idle worker still takes the others' calls (Dask's work
    stealing: the preference is loose)."""

    def __init__(self, client):
        self.client = client
        self._homes: dict = {}  # Load -> the worker it was sent to first

    def _home(self, call) -> str | None:
        spec = next((a for a in call[1:] if isinstance(a, Load)), None)
        if spec is None:
            return None
        if spec not in self._homes:
            workers = sorted(self.client.scheduler_info(n_workers=-1)["workers"])
            if not workers:
                return None
            count = Counter(self._homes.values())
            self._homes[spec] = min(workers, key=lambda w: count[w])
        return self._homes[spec]

    def _submit(self, call):
        fn, home = call[0], self._home(call)
        name = getattr(getattr(fn, "func", fn), "__name__", "job").strip("_<>") or "job"
        where = {} if home is None else {"workers": [home], "allow_other_workers": True}
        return self.client.submit(_call, fn, tuple(call[1:]), key=f"{name}-{uuid.uuid4().hex}", **where)

    def map(self, calls, desc: str = "jobs", unit: str = "job", progress: bool = True) -> list:
        """Every ``(fn, *args)`` of ``calls`` as a future; the results in submission order."""
        from distributed import as_completed
        from tqdm import tqdm

        futures = [self._submit(c) for c in calls]
        try:
            with tqdm(total=len(futures), desc=desc, unit=unit, disable=not progress) as bar:
                for f in as_completed(futures, loop=self.client.loop):
                    if f.status == "error":
                        f.result()  # the worker's exception, raised here
                    bar.update()
            return self.client.gather(futures)
        except Exception as e:
            self.client.cancel(futures)
            err = _cluster_error(e)
            if err is e:
                raise
            raise err from e


def _cluster_error(e: Exception) -> Exception:
    """What the user sees of a failed future: the job's own error, or a ClusterError."""
    from distributed import KilledWorker
    from distributed.comm.core import CommClosedError

    if isinstance(e, KilledWorker):
        where = getattr(getattr(e, "last_worker", None), "address", "?")
        return ClusterError(f"Dask workers died running a job, the last on {where} (out of memory? its log says)")
    if isinstance(e, CommClosedError):
        return ClusterError(f"lost the connection to the Dask scheduler ({e})")
    return e


def run(calls, pool: Pool | None = None, desc: str = "jobs", unit: str = "job", progress: bool = True) -> list:
    """The results of every ``(fn, *args)`` in order: here, one after another, without a
    pool (no progress bar), else on the pool's workers (:meth:`Pool.map`)."""
    if pool is None:
        return [c[0](*c[1:]) for c in calls]
    return pool.map(calls, desc, unit, progress)


def _distributed():
    try:
        import distributed
    except ImportError as e:
        raise OptionsError(f"--workers and --scheduler run on Dask, which is not installed ({e}): {EXTRA}") from None
    return distributed


def _check_address(address) -> None:
    """A scheduler address Dask can dial (``tcp://HOST:PORT``, ``HOST:PORT``, ``tls://...``),
    checked before connecting (a client made with a bad one lingers on exit)."""
    from distributed.comm import parse_address
    from distributed.comm.addressing import parse_host_port
    from distributed.comm.registry import get_backend

    try:
        scheme, location = parse_address(str(address))
        get_backend(scheme)
        if scheme != "inproc":
            parse_host_port(location)
    except ValueError as e:
        raise OptionsError(
            f"--scheduler {address!r}: not a Dask scheduler address ({e}); give tcp://HOST:PORT"
        ) from None


@contextmanager
def session(
    workers: int | None = None, scheduler: str | None = None, timeout: float | None = None
) -> Iterator[Pool | None]:
    """A :class:`Pool` on a new local cluster (``workers``) or a running scheduler (waited
    for ``timeout`` seconds, default :data:`CONNECT_TIMEOUT_S`), closed on leaving; ``None``
    (and no Dask import) when neither is given."""
    if workers is None and scheduler is None:
        yield None
        return
    if workers is not None and scheduler is not None:
        raise OptionsError("give --workers (a local cluster) or --scheduler (a running one), not both")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise OptionsError(f"--workers: at least 1 worker process, got {workers!r}")
    distributed = _distributed()
    timeout = CONNECT_TIMEOUT_S if timeout is None else timeout
    cluster = None
    if scheduler is not None:
        _check_address(scheduler)
        try:
            client = distributed.Client(scheduler, timeout=timeout, set_as_default=False)
        except OSError as e:  # unreachable: a timeout is an OSError
            msg = " ".join(str(e).split())
            raise ClusterError(
                f"--scheduler {scheduler!r}: no Dask scheduler answered within {timeout:g} s ({msg})"
            ) from None
    else:
        import dask

        # the dashboard on a free port (without bokeh there is none); glibc's own malloc
        # tuning: Dask's nannies set MALLOC_TRIM_THRESHOLD_, which fixes the mmap threshold,
        # so every large temporary of the simulator is mapped and unmapped (a warm head
        # frame 1.2 -> 2.2 s)
        with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
            cluster = distributed.LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=":0",
                silence_logs=logging.CRITICAL,
            )
        client = distributed.Client(cluster, set_as_default=False)
    try:
        if cluster is not None:
            client.wait_for_workers(workers, timeout=60)  # (records go to workers by name)
        yield Pool(client)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
