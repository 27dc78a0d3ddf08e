"""Adaptive image sampling across processors: the paper's corner-pixel protocol (section 2).

Its input is an :class:`dashsim.adaptive_work.AdaptiveWork` (an adaptive frame's record and rule).

The protocol (:class:`CornerProtocol`, the frame's tracer), per processor, in logical time
------------------------------------------------------------------------------------------
Pixel states ``UNTRACED -> IN_PROGRESS -> TRACED``: a pixel is in progress from the cycle a
processor starts its ray until the ray's cycles have elapsed, then traced.  For each
top-level region of a tile, in scan-line order, depth first (children in the order
top-left, top-right, bottom-left, bottom-right):

1. trace, one ray after the other, the corners that are neither traced nor in progress
   (the state is checked when the ray would start, so a corner another processor claimed
   meanwhile is skipped);
2. measure the colour difference of the corners that are traced (those in progress on
   other processors are left out; a region with fewer than 2 known corners measures 0);
3. if the rule says split, recurse into the children (steps 1-4 for each);
4. otherwise, if some corners are in progress elsewhere, append the region to this
   processor's FIFO wait queue (``wait_entries``); else the region is done (no split).
5. Once the scheme finds all task queues empty (``after_queues``; for static schemes:
   the processor's own tiles are done), take regions from the wait queue in order and
6. do steps 2-4 again, but instead of deferring, **busy wait** until every corner is
   traced, then decide with all of them.  Children of a region split here go through
   steps 1-4 and may enter the wait queue again, which is drained until empty.

Why this gives the serial decisions: the difference over a subset of the corners never
exceeds the difference over all of them, so a split decided early (``early_splits``) is
a split serially too; a region that does not split early is decided either with all its
corners (none in progress) or, deferred, after busy waiting for all of them.  Which
regions are examined then follows by induction from the top level, and the traced set is
the union of their corners, each traced once (the state check in step 1).  Side-1
regions decide nothing, so they never wait.  The protocol cannot deadlock: a pixel in
progress belongs to a ray that is running and needs nothing from anyone.

Costs, charged per processor
----------------------------
* a tile: its loop set-up, ``Costs.tile`` cycles before its first region, **busy**;
* a ray: ``rint(ray + sample * samples + cell * cells_visited + walk)`` cycles of its own
  work, ``walk`` its pyramid walk counted from the access trace (:func:`ray_cycles`,
  :meth:`dashsim.costs.Costs.ray_cycles`, the nonadaptive tile cost applied per ray),
  **busy**; the region tests themselves cost nothing extra (the fit folds them into
  ``ray``);
* a ray's memory stall (``memory.ray_stall``: its reads, pixel and pixel-state writes,
  from the caches when the ray starts), right after its compute cycles: the pixel is
  traced when both have elapsed; **stall**;
* a region decision's reads of its corners' states and values (``memory.pixel_stall``),
  before the decision (steps 2 and 6); **stall**;
* busy waiting on a pixel: from the start of the wait until the pixel is traced, plus the
  latency for the spinning processor to see the new value (``Machine.latency`` from its
  cluster to the tracer's: 30 cycles within a cluster, 100 across), **synchronization**;
* reading a corner another processor traced: a coherence miss, which is the memory
  model's business in ``pixel_stall`` (all these stalls are zero under
  :class:`dashsim.stall.NoStall`).

The sequential baseline (:func:`dashsim.frame.sequential_cycles`) is the same work on one SGI 4D/320
processor: shading table, every traced ray once, every tile's stall, interpolation.

Results (:class:`dashsim.results.AdaptiveResult`, ``FrameResult.adaptive``): per processor the wait-queue
entries, busy waits and their cycles, early splits, rays and regions; per pixel which
processor traced it (``pixel_owner``, -1 untraced) and how often (``trace_count``); the
traced pixels' colours (``colour``: rebuild the image with ``volren.fill.fill``); the
recomputed decisions in the record's region order; ``shared_corners``: pixels traced by
one processor and used in a region decision (side > 1) of another -- the pixels the
protocol communicates (few under task-queue blocks, many under interleaved and central
schemes, the paper's argument).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from .adaptive_work import AdaptiveWork
from .engine import Event
from .results import BUSY, STALL, SYNC, AdaptiveResult

UNTRACED, IN_PROGRESS, TRACED = 0, 1, 2


# -- the protocol -------------------------------------------------------------------------
def ray_cycles(work: AdaptiveWork, costs) -> np.ndarray:
    """(h, w) int64 compute cycles of each traced ray (0 where untraced): the record's
    counters (:meth:`AdaptiveWork.ray_cycles`) and, where ``costs`` charge it, the ray's
    pyramid walk from the access trace (:func:`dashsim.walk.pixel_walk`), rounded per ray."""
    if not getattr(costs, "walks", False):
        return work.ray_cycles(costs)
    key = ("rays+walk", costs)
    got = work._cache.get(key)
    if got is None:
        from .walk import pixel_walk

        walk = pixel_walk(work.accesses, work.height, work.width)
        got = np.where(work.traced, costs.ray_cycles(work.samples, work.cells_visited, work.marched, walk), 0)
        work._cache[key] = got
    return got


class CornerProtocol:
    """The frame's tracer in adaptive mode: the six steps (see the module docstring)."""

    adaptive = True  # the frame keeps its trace barrier even with nothing to interpolate

    def __init__(self, frame, work: AdaptiveWork):
        self.frame = frame
        self.work = work
        m = frame.machine
        P = m.P
        w, h = work.width, work.height
        self.w, self.h, self.n = w, h, w * h
        self.state = bytearray(self.n)
        self.tracer_of = [-1] * self.n
        self.count = [0] * self.n
        self.values = work.pixel_values
        self.cycles = ray_cycles(work, frame.costs).ravel().tolist()
        self.tile_cycles = int(np.rint(getattr(frame.costs, "tile", 0.0)))
        self.tiles = work.tile_regions()
        self.rule = work.rule
        self.always = work.rule.threshold <= 0
        self.gt = work.rule.compare == ">"
        self.thr = work.rule.threshold
        self.waitq: list[deque] = [deque() for _ in range(P)]
        self.wait_entries = [0] * P
        self.busy_waits = [0] * P
        self.busy_wait_cycles = [0] * P
        self.early_splits = [0] * P
        self.rays = [0] * P
        self.regions = [0] * P
        self.decisions: dict[int, tuple] = {}  # region key -> (split, processor, deferred)
        self.events: dict[int, Event] = {}  # pixel -> Event, made when a processor first spins on it
        self.lat = [[m.latency(p, c) for c in range(m.clusters)] for p in range(P)]
        self.ray_stall = frame.memory.ray_stall
        self.pixel_stall = frame.memory.pixel_stall
        self.cluster = [m.cluster_of(p) for p in range(P)]
        tx = work.grid[1]
        T = work.tile
        self.tile_of = lambda x, y: (y // T) * tx + x // T

    # -- geometry ------------------------------------------------------------------------
    def corners(self, b, x, y):
        w, h = self.w, self.h
        x1, y1 = x + b, y + b
        c = [y * w + x]
        if x1 < w:
            c.append(y * w + x1)
        if y1 < h:
            c.append(y1 * w + x)
            if x1 < w:
                c.append(y1 * w + x1)
        return c

    def children(self, b, x, y):
        """The 4 half-size regions that start inside the image, in stack (reversed) order."""
        hb = b // 2
        w, h = self.w, self.h
        out = []
        for cx, cy in ((x + hb, y + hb), (x, y + hb), (x + hb, y), (x, y)):
            if cx < w and cy < h:
                out.append((hb, cx, cy))
        return out

    def _decide(self, cs):
        """(split, corners not yet traced) from the corners traced now."""
        state, V = self.state, self.values
        vals, pending = [], []
        for c in cs:
            if state[c] == TRACED:
                vals.append(V[c])
            else:
                pending.append(c)
        if self.always:
            return True, pending
        if len(vals) < 2:
            d = 0.0
        else:
            r, g, b = zip(*vals)
            d = max(max(r) - min(r), max(g) - min(g), max(b) - min(b))
        return (d > self.thr if self.gt else d >= self.thr), pending

    def _record(self, proc, reg, split, deferred, early):
        b, x, y = reg
        key = b * self.n + y * self.w + x
        if key in self.decisions:
            raise RuntimeError(f"region {reg} examined twice")
        self.decisions[key] = (split, proc.id, deferred)
        self.regions[proc.id] += 1
        if early:
            self.early_splits[proc.id] += 1
        log = self.frame.log
        if log is not None and b > 1:
            log.append((self.frame.env.now, proc.id, "split" if split else "keep", reg))

    # -- pieces of a processor's work -----------------------------------------------------
    def _ray(self, proc, c, tile):
        """Trace pixel c: in progress now, traced when its cycles have elapsed (busy)."""
        p = proc.id
        cyc = self.cycles[c]
        if self.values[c] is None:
            raise RuntimeError(
                f"pixel ({c % self.w}, {c // self.w}) must be traced but the record has no colour for it"
            )
        self.state[c] = IN_PROGRESS
        self.tracer_of[c] = p
        self.count[c] += 1
        env = self.frame.env
        t0 = env.now
        log = self.frame.log
        if log is not None:
            log.append((t0, p, "ray", (c % self.w, c // self.w)))
        s = self.ray_stall(p, c)  # from the caches as they are when the ray starts
        yield cyc + s
        self.state[c] = TRACED
        ev = self.events.pop(c, None)
        if ev is not None:
            ev.succeed()
        proc.busy += cyc
        proc.stall += s
        self.rays[p] += 1
        if proc.segs is not None:
            proc.segs.append((t0, t0 + cyc, BUSY, tile))
            if s:
                proc.segs.append((t0 + cyc, t0 + cyc + s, STALL, tile))
        if log is not None:
            log.append((env.now, p, "traced", (c % self.w, c // self.w)))

    def _read_corners(self, proc, cs, tile):
        """A region decision reads its corners' states and values: the memory model's stall."""
        s = self.pixel_stall(proc.id, cs)
        if s:
            t0 = self.frame.env.now
            yield s
            proc.stall += s
            if proc.segs is not None:
                proc.segs.append((t0, t0 + s, STALL, tile))

    def _spin(self, proc, c, tile):
        """Busy wait until pixel c is traced and its value visible here (synchronization)."""
        p = proc.id
        env = self.frame.env
        t0 = env.now
        ev = self.events.get(c)
        if ev is None:
            ev = self.events[c] = Event(env, f"pixel({c % self.w},{c // self.w})")
        log = self.frame.log
        if log is not None:
            log.append((t0, p, "spin", (c % self.w, c // self.w)))
        yield ev
        yield self.lat[p][self.cluster[self.tracer_of[c]]]
        dt = env.now - t0
        proc.sync += dt
        self.busy_waits[p] += 1
        self.busy_wait_cycles[p] += dt
        if proc.segs is not None:
            proc.segs.append((t0, env.now, SYNC, tile))
        if log is not None:
            log.append((env.now, p, "seen", (c % self.w, c // self.w)))

    def _work(self, proc, stack, tile):
        """Steps 1-4 for the regions on ``stack`` (popped from the end), depth first."""
        state = self.state
        while stack:
            reg = stack.pop()
            b, x, y = reg
            cs = self.corners(b, x, y)
            for c in cs:  # step 1 (state checked when each ray would start)
                if state[c] == UNTRACED:
                    yield from self._ray(proc, c, tile)
            if b == 1:
                self._record(proc, reg, False, False, False)
                continue
            yield from self._read_corners(proc, cs, tile)
            split, pending = self._decide(cs)  # step 2
            if split:  # step 3
                self._record(proc, reg, True, False, bool(pending))
                stack.extend(self.children(b, x, y))
            elif pending:  # step 4: defer
                self.waitq[proc.id].append(reg)
                self.wait_entries[proc.id] += 1
                if self.frame.log is not None:
                    self.frame.log.append((self.frame.env.now, proc.id, "defer", reg))
            else:
                self._record(proc, reg, False, False, False)

    # -- the Tracer interface (dashsim.frame) -------------------------------------------------
    def run_tile(self, proc, t):
        f = self.frame
        t0 = f.tile_start(proc, t)
        c = self.tile_cycles
        if c:  # the tile loop's set-up (Costs.tile), before its first region
            yield c
            proc.busy += c
            if proc.segs is not None:
                proc.segs.append((t0, t0 + c, BUSY, t))
        yield from self._work(proc, self.tiles[t][::-1], t)
        f.tile_done(proc, t, t0)

    def after_queues(self, proc):
        """Steps 5-6: drain the local wait queue, busy waiting where a decision needs it."""
        wq = self.waitq[proc.id]
        log = self.frame.log
        while wq:
            reg = wq.popleft()
            b, x, y = reg
            tile = self.tile_of(x, y)
            if log is not None:
                log.append((self.frame.env.now, proc.id, "resume", reg))
            cs = self.corners(b, x, y)
            yield from self._read_corners(proc, cs, tile)
            split, pending = self._decide(cs)
            early = split and bool(pending)
            if not split and pending:
                for c in pending:
                    if self.state[c] == UNTRACED:  # nobody would ever trace it: a bug
                        raise RuntimeError(f"region {reg} waits for untraced pixel {c % self.w, c // self.w}")
                    if self.state[c] != TRACED:
                        yield from self._spin(proc, c, tile)
                split, pending = self._decide(cs)
            self._record(proc, reg, split, True, early)
            if split:
                yield from self._work(proc, self.children(b, x, y), tile)

    # -- results -------------------------------------------------------------------------
    def result(self) -> AdaptiveResult:
        work = self.work
        h, w, n = self.h, self.w, self.n
        owner = np.array(self.tracer_of, np.int64)
        count = np.array(self.count, np.int64)
        traced = owner >= 0
        R = len(work.region_size)
        split = np.zeros(R, bool)
        decider = np.full(R, -1, np.int64)
        deferred = np.zeros(R, bool)
        index = work.record_index
        extra = 0
        shared = np.zeros(n, bool)
        uses = 0
        for key, (sp, p, de) in self.decisions.items():
            row = index.get(key)
            if row is None:
                extra += 1
            else:
                split[row], decider[row], deferred[row] = sp, p, de
            b, rest = divmod(key, n)
            if b > 1:
                y, x = divmod(rest, w)
                for c in self.corners(b, x, y):
                    if self.tracer_of[c] != p:
                        shared[c] = True
                        uses += 1
        problems = []
        if extra:
            problems.append(f"{extra} regions examined that the serial run did not examine")
        if (decider < 0).any():
            problems.append(f"{int((decider < 0).sum())} of the serial run's regions never examined")
        if not np.array_equal(split, work.region_split):
            problems.append(f"{int((split != work.region_split).sum())} decisions differ from the serial run")
        if not np.array_equal(traced.reshape(h, w), work.traced):
            problems.append("traced set differs from the serial run's")
        if count.max(initial=0) > 1:
            problems.append(f"{int((count > 1).sum())} pixels traced more than once")
        colour = np.where(traced.reshape(h, w, 1), work.colour, 0).astype(np.float32)
        arr = lambda v: np.array(v, np.int64)  # noqa: E731
        return AdaptiveResult(
            rule=work.rule,
            wmax=work.wmax,
            wait_entries=arr(self.wait_entries),
            busy_waits=arr(self.busy_waits),
            busy_wait_cycles=arr(self.busy_wait_cycles),
            early_splits=arr(self.early_splits),
            rays=arr(self.rays),
            regions=arr(self.regions),
            pixel_owner=owner.reshape(h, w),
            trace_count=count.reshape(h, w),
            colour=colour,
            region_split=split,
            region_decider=decider,
            region_deferred=deferred,
            shared_corners=int(shared.sum()),
            shared_uses=uses,
            problems=problems,
        )
