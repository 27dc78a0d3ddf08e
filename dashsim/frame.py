"""One frame on P simulated DASH processors: the paper's phases, in logical time.

Contract
--------
``simulate(work, P, scheme, ...) -> FrameResult`` runs one frame.  Every processor runs
the same process:

1. **shading**: the ``shading_entries`` of the table are split into P contiguous runs
   (``partition.split``); each processor computes its run (busy; the memory model's
   ``phase_stall`` as stall);
2. **barrier** (synchronization): nobody traces before the table is complete;
3. **ray tracing**: the scheme hands out tiles (``partition``); queue accesses are
   synchronization, tile compute is busy, the tile's memory stall is stall; in adaptive
   frames each ray is busy and busy waiting for another processor's corner pixel is
   synchronization (the wait queues are drained here, after the task queues are empty);
4. **adaptive only** (an AdaptiveWork, or a frame with ``pixels_interpolated``): barrier
   (synchronization), then the untraced pixels of the frame are split into P contiguous
   runs and interpolated (busy + stall);
5. **frame barrier**: the time from a processor's arrival until the frame ends is
   **idle** -- it is the end-of-frame load imbalance, which the paper's Table 3 folds
   into "idle synchronization" (``FrameResult.breakdown()['sync_idle']``).

Each barrier costs the arrival latency to cluster 0 plus the release latency
(``Machine.barrier_arrive``/``barrier_release``).  Per processor the four categories sum
to the frame time exactly: every cycle from 0 to the frame's end is charged to one.

Tracers: a tracer turns one tile into engine commands (``run_tile``, ending with the
frame's common end-of-tile bookkeeping, :meth:`Frame.tile_done`) and has a hook that
runs once the scheme finds all task queues empty (``after_queues``).
:class:`NonadaptiveTracer` charges each tile its cost-model cycles.  When ``work`` is a
:class:`dashsim.adaptive_work.AdaptiveWork` (an adaptive frame's ``AdaptiveTrace``), the tracer
is :class:`dashsim.protocol.CornerProtocol`: the paper's six steps with per-pixel states
in logical time, local wait queues drained in ``after_queues`` with busy waiting (charged
as synchronization), each ray charged on its own; the result has
``adaptive_protocol = True`` and ``FrameResult.adaptive`` (wait-queue entries, busy
waits, shared corners, per-pixel owners and the traced pixels' colours).  A FrameWork
with ``pixels_interpolated`` but no regions (e.g. ``synthetic_head(adaptive_rays=...)``)
still runs phases 1-5 with each tile's summed cost and no corner dependencies
(``adaptive_protocol`` False).

``sequential_cycles`` is the paper's baseline, for either kind of frame: the same work in
one sequential program on the SGI 4D/320 (no locks, no barriers, memory model queried with
that machine).
"""

from __future__ import annotations

import time as _time
import weakref
from collections.abc import Callable

import numpy as np

from .adaptive_work import AdaptiveWork
from .costs import Costs, default_costs
from .engine import Barrier, Environment
from .errors import OptionsError
from .machine import Machine, check_processors
from .partition import get_scheme, initial_owner, split
from .protocol import CornerProtocol
from .results import BUSY, IDLE, STALL, SYNC, FrameResult
from .stall import NoStall
from .work import FrameWork


class Proc:
    """Per-processor accounting, updated by the processes as they run."""

    __slots__ = (
        "id",
        "cluster",
        "busy",
        "stall",
        "sync",
        "idle",
        "lock_wait",
        "barrier_wait",
        "tiles",
        "steals",
        "accesses",
        "segs",
    )

    def __init__(self, p, cluster, record):
        self.id = p
        self.cluster = cluster
        self.busy = self.stall = self.sync = self.idle = self.lock_wait = self.barrier_wait = 0
        self.tiles = self.steals = self.accesses = 0
        self.segs: list[tuple[int, int, int, int]] | None = [] if record else None  # (t0, t1, category, tile)


class NonadaptiveTracer:
    """A tile is one block of compute (its cost-model cycles) followed by its stall."""

    def __init__(self, frame):
        self.frame = frame

    def run_tile(self, proc, t):
        f = self.frame
        c = f.tile_cost[t]
        s = f.tile_stall(proc.id, t)
        t0 = f.tile_start(proc, t)
        yield c + s
        proc.busy += c
        proc.stall += s
        f.tile_done(proc, t, t0)
        if proc.segs is not None:
            proc.segs.append((t0, t0 + c, BUSY, t))
            if s:
                proc.segs.append((t0 + c, t0 + c + s, STALL, t))

    def after_queues(self, proc):
        """Nothing deferred without the corner-pixel protocol."""
        return
        yield  # pragma: no cover  (makes this a generator)


class Frame:
    """The live state of one simulated frame (what schemes and tracers see as ``ctx``)."""

    frame_cycles: int  # set by _run, from run()

    def __init__(self, work, machine, scheme, costs, memory, record, log, tracer_cls):
        self.work = work
        self.machine = machine
        self.env = Environment()
        self.scheme = scheme
        self.costs = costs
        self.memory = memory
        self.record = record
        self.log: list[tuple[int, int, str, int | str]] | None = [] if log else None  # (time, processor, what, arg)
        grid = work.grid
        n = work.ntiles
        # Plain Python ints: the engine's timeouts must be int, and list indexing is
        # faster than numpy scalar access in the hot loop.
        self.tile_cost = costs.tile_cycles(work).ravel().tolist()
        self.tile_stall = memory.tile_stall
        self.owner = [-1] * n
        self.visits = [0] * n
        self.start = [0] * n
        self.end = [0] * n
        P = machine.P
        self.procs = [Proc(p, machine.cluster_of(p), record) for p in range(P)]
        rel = machine.barrier_release()
        self.barriers = {name: Barrier(self.env, P, rel, name) for name in ("shade", "trace", "frame")}
        self.shade_share = _shares(work.shading_entries, P, costs.entry)
        npix = int(work.count("pixels_interpolated").sum())
        self.interp_share = _shares(npix, P, costs.pixel)
        self.tracer = tracer_cls(self)
        # an adaptive protocol always ends tracing with the barrier (interpolation reads
        # other processors' pixels), even when nothing is left to interpolate
        self.interpolate = npix > 0 or getattr(self.tracer, "adaptive", False)
        self.run_tile = self.tracer.run_tile
        scheme.setup(self, grid)

    # -- the bookkeeping of every tile, whatever the tracer ----------------------------
    def tile_start(self, proc, t) -> int:
        """Log the start of tile t; returns the start time."""
        t0 = self.env.now
        if self.log is not None:
            self.log.append((t0, proc.id, "start", t))
        return t0

    def tile_done(self, proc, t, t0) -> None:
        """Log the end of tile t (started at t0) and record its owner, visits, start and end."""
        now = self.env.now
        if self.log is not None:
            self.log.append((now, proc.id, "end", t))
        proc.tiles += 1
        self.owner[t] = proc.id
        self.visits[t] += 1
        self.start[t] = t0
        self.end[t] = now

    # -- pieces of the processor process -------------------------------------------
    def _compute(self, proc, share, phase):
        """A phase's share ``(units, cycles)``: busy cycles, then the memory model's stall."""
        units, c = share
        if not units:
            return
        env = self.env
        s = self.memory.phase_stall(proc.id, phase, units)
        t0 = env.now
        yield c + s
        proc.busy += c
        proc.stall += s
        if proc.segs is not None:
            proc.segs.append((t0, t0 + c, BUSY, -1))
            if s:
                proc.segs.append((t0 + c, t0 + c + s, STALL, -1))

    def _barrier(self, proc, name, category):
        if not self.machine.parallel:  # a sequential program (the SGI baseline) has no barriers
            return
            yield
        env = self.env
        t0 = env.now
        if self.log is not None:
            self.log.append((t0, proc.id, "arrive", name))
        yield self.machine.barrier_arrive(proc.id)  # fetch-and-increment of the counter
        yield self.barriers[name]
        dt = env.now - t0
        if category == SYNC:
            proc.sync += dt
            proc.barrier_wait += dt
        else:
            proc.idle += dt
        if proc.segs is not None and category == SYNC:
            proc.segs.append((t0, env.now, SYNC, -1))
        if self.log is not None:
            self.log.append((env.now, proc.id, "leave", name))

    def processor(self, proc):
        p = proc.id
        yield from self._compute(proc, self.shade_share[p], "shade")
        yield from self._barrier(proc, "shade", SYNC)
        yield from self.scheme.trace(self, proc)
        yield from self.tracer.after_queues(proc)
        if self.interpolate:
            yield from self._barrier(proc, "trace", SYNC)
            yield from self._compute(proc, self.interp_share[p], "interp")
        yield from self._barrier(proc, "frame", IDLE)

    def run(self) -> int:
        self.memory.start_frame(self.machine, self.work)
        for proc in self.procs:
            self.env.process(self.processor(proc), f"P{proc.id}")
        return self.env.run()


def _shares(n, P, per_unit):
    """Per processor ``(units, cycles)`` of a phase of n units split into P contiguous runs.

    Cycles are rounded cumulatively, so they sum to ``round(n * per_unit)`` exactly, as in
    the sequential baseline (work is conserved whatever the per-unit cost).
    """
    b = split(n, P)
    r = [int(round(x * per_unit)) for x in b]
    return [(b[p + 1] - b[p], r[p + 1] - r[p]) for p in range(P)]


def simulate(
    work,
    P: int = 48,
    scheme="task-queue",
    *,
    costs: Costs | None = None,
    memory=None,
    machine: Machine | None = None,
    tile: int | None = None,
    record: bool = True,
    log: bool = False,
) -> FrameResult:
    """Simulate one frame of ``work`` on P DASH processors under ``scheme``.

    ``work``: a FrameWork, a TileWork-like object or a TileWork ``.npz`` path (nonadaptive
    scheduling of per-tile costs), or a :class:`dashsim.adaptive_work.AdaptiveWork` (the
    corner-pixel protocol; make one with ``AdaptiveWork.load(trace, threshold, compare)``).
    ``tile`` reschedules with larger tiles (a multiple of the record's; for an adaptive
    frame, any multiple of ``wmax``).  ``costs`` defaults to the fitted
    :func:`dashsim.costs.default_costs`; ``memory`` to :class:`NoStall`; ``machine`` to
    ``Machine(P)`` (pass one to change latencies; its P must equal P).  ``record`` keeps
    timeline segments; ``log`` keeps the event log.
    """
    P = check_processors(P)
    costs = default_costs() if costs is None else costs
    memory = NoStall() if memory is None else memory
    if machine is None:
        machine = Machine(P)
    elif machine.P != P:
        raise OptionsError(f"machine has P={machine.P}, simulate was asked for P={P}")
    wall = _time.perf_counter()
    f, sch, bw = _run(work, machine, scheme, costs, memory, tile, record, log)
    frame_cycles = f.frame_cycles
    wall = _time.perf_counter() - wall
    fw = f.work
    grid = fw.grid
    adaptive = f.tracer.result() if isinstance(f.tracer, CornerProtocol) else None

    def per_proc(attr):
        return np.array([getattr(pr, attr) for pr in f.procs], np.int64)

    res = FrameResult(
        work_name=fw.name,
        scheme=sch.name,
        P=P,
        machine=machine,
        costs=costs,
        tile=fw.tile,
        image_shape=fw.image_shape,
        frame_cycles=int(frame_cycles),
        busy=per_proc("busy"),
        stall=per_proc("stall"),
        sync=per_proc("sync"),
        idle=per_proc("idle"),
        lock_wait=per_proc("lock_wait"),
        barrier_wait=per_proc("barrier_wait"),
        tiles=per_proc("tiles"),
        steals=per_proc("steals"),
        accesses=per_proc("accesses"),
        owner=np.array(f.owner, np.int64).reshape(grid),
        initial_owner=initial_owner(sch.assignment(), grid),
        visits=np.array(f.visits, np.int64).reshape(grid),
        tile_start=np.array(f.start, np.int64).reshape(grid),
        tile_end=np.array(f.end, np.int64).reshape(grid),
        baseline_cycles=0,
        events=f.env.events,
        wall_s=wall,
        adaptive_protocol=adaptive is not None,
        adaptive=adaptive,
        segments=[pr.segs for pr in f.procs] if record else None,
        log=f.log,
        memory=memory.stats(),
    )
    res.baseline_cycles = _baseline(bw, costs, memory.baseline(), tile)
    return res


def _run(work, machine: Machine, scheme, costs: Costs, memory, tile, record: bool, log: bool):
    """Run one frame; returns the finished :class:`Frame`, the scheme and the work as scheduled."""
    sch = get_scheme(scheme)
    tracer: Callable[[Frame], CornerProtocol | NonadaptiveTracer]  # the Frame's tracer_cls
    if isinstance(work, AdaptiveWork):
        aw = work.at_tile(tile)
        fw = aw.framework()
        tracer = lambda frame: CornerProtocol(frame, aw)  # noqa: E731
        scheduled: AdaptiveWork | FrameWork = aw
    else:
        fw = FrameWork.load(work).at_tile(tile)
        tracer = NonadaptiveTracer
        scheduled = fw
    f = Frame(fw, machine, sch, costs, memory, record, log, tracer)
    f.frame_cycles = f.run()
    return f, sch, scheduled


def _baseline(work, costs: Costs, memory, tile) -> int:
    """:func:`sequential_cycles` of the frame, remembered by a stateful baseline model
    (``memory.results``, keyed by the access trace, the costs and the tile) for sweeps.  The
    trace is held weakly: a model that runs many frames (a rotation, one at a time) does not
    keep every frame's trace, and what was derived from it, alive."""
    cache = getattr(memory, "results", None)
    trace = getattr(work, "accesses", None)
    if cache is None or trace is None:
        return sequential_cycles(work, costs, memory)
    key = (id(trace), costs, tile)
    got = cache.get(key)
    if got is None or got[0]() is not trace:
        try:
            ref: Callable[[], object] = weakref.ref(trace)
        except TypeError:  # not weakly referable: held
            ref = _Held(trace)
        got = cache[key] = (ref, sequential_cycles(work, costs, memory))
    return got[1]


class _Held:
    """A strong reference with weakref.ref's call: ``_Held(x)() is x``."""

    def __init__(self, obj):
        self.obj = obj

    def __call__(self):
        return self.obj


def sequential_cycles(work, costs: Costs | None = None, memory=None, machine: Machine | None = None) -> int:
    """The paper's baseline: one SGI 4D/320 processor, sequential (no locks, no barriers).

    ``work``: anything :func:`simulate` takes.  The frame on one processor of ``machine``
    (default the SGI 4D/320) taking its tiles in scan-line order: shading table, every
    tile (an adaptive frame: its corner-pixel regions, every traced ray once, each charged
    on its own), then interpolation; the result is that processor's compute and memory
    stall (``memory``'s, zero with :class:`NoStall`), its barrier waits left out.
    """
    return sum(sequential_parts(work, costs, memory, machine))


def sequential_parts(work, costs: Costs | None = None, memory=None, machine: Machine | None = None) -> tuple[int, int]:
    """:func:`sequential_cycles` as ``(compute, stall)`` cycles."""
    costs = default_costs() if costs is None else costs
    memory = NoStall() if memory is None else memory
    machine = Machine.sgi_4d320() if machine is None else machine
    if machine.P != 1:
        raise OptionsError("the sequential baseline runs on one processor")
    f, _, _ = _run(work, machine, "static-contiguous", costs, memory, None, False, False)
    p = f.procs[0]
    return int(p.busy), int(p.stall)
