"""Image partitioning: which processor traces which tile, and what getting a tile costs.

Layouts (pure functions of P and the tile grid; tiles are flat scan-line indices)
--------------------------------------------------------------------------------
``block_grid(P, grid)``
    P blocks arranged as ``rows x cols`` with ``rows * cols == P``, the factor pair whose
    blocks are closest to square in tiles (48 -> 6 x 8 on a square grid; a prime P gives
    1 x P).  Ties go to fewer block rows.
``block_grid_cref(P)``
    The C reference's arrangement (SPLASH volrend, main.c): ``image_section[X]`` = the
    largest factor f of P with 2 <= f < floor(sqrt(P)) (1 if none), ``image_section[Y]`` =
    P / f; as ``(rows, cols) = (P / f, f)``: 48 -> 12 x 4, 4 -> 4 x 1 (strips), 64 -> 16 x 4.
``split(n, k)``
    Boundaries ``floor(i n / k)``, i = 0..k: k runs whose lengths differ by at most one,
    the longer ones spread evenly along the axis (e.g. 53 tiles in 8 block columns:
    6 7 6 7 7 6 7 7), never bunched at one end.  Block rows and block columns are
    split this way independently, so every block is a rectangle of tiles.  When there
    are more blocks than tiles along an axis some blocks are empty.
``blocks(P, grid, rule="square")``
    Per processor, its block's tiles in scan-line order; block ``b`` (blocks numbered in
    scan-line order of blocks) belongs to processor ``b``.  ``rule="cref"``: the blocks of
    ``block_grid_cref`` instead.
``interleaved(P, n)``
    Round robin: tile ``i`` (scan-line order) to processor ``i mod P``.

Schemes (selected by name, see ``SCHEMES``)
-------------------------------------------
``task-queue``
    The paper's scheme: processor p's queue holds its block.  It takes tiles from the
    front of its own queue; once that is empty it goes to queue p+1, p+2, ... (wrapping),
    taking one tile at a time from the front of the first queue that is not empty, until
    it has found every queue empty.  Queues only shrink, so a queue found empty is never
    visited again.
``task-queue-cref``
    The same with the C reference's block arrangement (``block_grid_cref``); the paper says
    only "P contiguous rectangular blocks of comparable size".
``static-contiguous``
    The same blocks, no stealing.
``static-interleaved``
    Round robin of tiles; the tile size is the frame's (``FrameWork.at_tile``).
``central-queue``
    One queue of all tiles in scan-line order.

Queue access cost (both queued schemes): every access -- a successful take or a probe
that finds the queue empty -- acquires and releases that queue's lock:

1. the request travels to the lock's home: ``lat`` cycles;
2. if another processor holds the lock it waits (FIFO);
3. holding the lock, it reads and advances the queue head: ``lat + queue_op`` cycles;
4. releases (a buffered write: the lock is free at once, the processor does not wait).

``lat = Machine.latency(p, home)``: 30 cycles if the queue's home is p's own cluster, 100
otherwise.  Queue q of the task-queue scheme lives in processor q's cluster (its owner
allocates it); the central queue lives in cluster 0.  All of it is synchronization time
(``lock_wait`` records step 2 apart).  Static schemes need no queue and take no locks.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from .errors import OptionsError
from .machine import check_processors
from .results import SYNC


# -- layouts --------------------------------------------------------------------------------
def split(n: int, k: int) -> list[int]:
    """k+1 boundaries ``floor(i n / k)``: k near-equal runs covering 0..n."""
    return [i * n // k for i in range(k + 1)]


def block_grid(P: int, grid) -> tuple[int, int]:
    """(block rows, block cols) with rows * cols == P, blocks closest to square."""
    P = check_processors(P)
    ty, tx = grid
    best: tuple[tuple[float, int], tuple[int, int]] | None = None
    for rows in range(1, P + 1):
        if P % rows:
            continue
        cols = P // rows
        # aspect of one block in tiles; |log| so 2:1 and 1:2 count the same
        aspect = abs(np.log((ty / rows) / (tx / cols))) if ty and tx else 0.0
        key = (round(aspect, 12), rows)
        if best is None or key < best[0]:
            best = (key, (rows, cols))
    assert best is not None  # rows = 1 always divides P
    return best[1]


def block_grid_cref(P: int) -> tuple[int, int]:
    """(block rows, block cols) as the C reference divides the image (see the module doc)."""
    P = check_processors(P)
    sq = int(P**0.5)
    while (sq + 1) * (sq + 1) <= P:  # floor(sqrt(P)) exactly
        sq += 1
    while sq * sq > P:
        sq -= 1
    f = max([1] + [i for i in range(2, sq) if P % i == 0])
    return P // f, f


def blocks(P: int, grid, rule: str = "square") -> list[list[int]]:
    """Per processor, its contiguous block's flat tile indices in scan-line order."""
    ty, tx = grid
    if rule not in ("square", "cref"):
        raise OptionsError(f"block rule {rule!r}: choose 'square' or 'cref'")
    rows, cols = block_grid(P, grid) if rule == "square" else block_grid_cref(P)
    ry, rx = split(ty, rows), split(tx, cols)
    out = []
    for br in range(rows):
        for bc in range(cols):
            out.append([y * tx + x for y in range(ry[br], ry[br + 1]) for x in range(rx[bc], rx[bc + 1])])
    return out


def interleaved(P: int, n: int) -> list[list[int]]:
    P = check_processors(P)
    return [list(range(p, n, P)) for p in range(P)]


def initial_owner(assignment: list[list[int]], grid) -> np.ndarray:
    """(tiles_y, tiles_x) array: the processor each tile is initially assigned to (-1: none)."""
    own = np.full(grid[0] * grid[1], -1, np.int64)
    for p, tiles in enumerate(assignment):
        own[tiles] = p
    return own.reshape(grid)


# -- schemes --------------------------------------------------------------------------------
class Scheme:
    """Base: ``setup`` once per frame, then each processor runs ``trace`` (a generator).

    ``trace(ctx, proc)`` yields engine commands, calls ``yield from ctx.run_tile(proc, t)``
    for every tile it obtains, and returns when this processor will find no more tiles
    (for the queued schemes: all queues are empty -- the point where the adaptive
    protocol's step 5 begins).  ``ctx`` is the frame (:class:`dashsim.frame.Frame`):
    ``env``, ``machine``, ``log``, ``record``.
    """

    name = "scheme"
    uses_locks = False

    def setup(self, ctx, grid) -> None:
        raise NotImplementedError

    def assignment(self) -> list[list[int]]:
        """Initial tiles per processor (what the paper's Figure 1 shows as blocks)."""
        raise NotImplementedError

    def trace(self, ctx, proc):
        raise NotImplementedError


class _Static(Scheme):
    @staticmethod
    def _layout(P: int, grid) -> list[list[int]]:
        """Each processor's tiles (the subclasses' static assignment)."""
        raise NotImplementedError

    def setup(self, ctx, grid):
        self._lists = self._layout(ctx.machine.P, grid)

    def assignment(self):
        return self._lists

    def trace(self, ctx, proc):
        for t in self._lists[proc.id]:
            yield from ctx.run_tile(proc, t)


class StaticContiguous(_Static):
    name = "static-contiguous"

    @staticmethod
    def _layout(P, grid):
        return blocks(P, grid)


class StaticInterleaved(_Static):
    name = "static-interleaved"

    @staticmethod
    def _layout(P, grid):
        return interleaved(P, grid[0] * grid[1])


class _Queued(Scheme):
    uses_locks = True

    def _make_queues(self, ctx, lists, homes):
        from .engine import Lock

        m = ctx.machine
        self._lists = lists
        self.queues = [deque(tiles) for tiles in lists]
        self.locks = [Lock(ctx.env, f"queue{q}") for q in range(len(lists))]
        # lat[p][q]: cycles from processor p to queue q's home cluster
        self._lat = [[m.latency(p, h) for h in homes] for p in range(m.P)]
        self._op = m.queue_op

    def assignment(self):
        return self._lists

    def _take(self, ctx, proc, q):
        """One locked access to queue q; returns its front tile, or -1 if it is empty."""
        env = ctx.env
        lock = self.locks[q]
        lat = self._lat[proc.id][q]
        log = ctx.log
        t0 = env.now
        yield lat  # the request reaches the lock's home
        t1 = env.now
        if log is not None and lock.holder is not None:
            log.append((t1, proc.id, "wait", q))
        yield lock  # FIFO wait while another processor holds it
        t2 = env.now
        yield lat + self._op  # read and advance the head with the lock held
        dq = self.queues[q]
        tile = dq.popleft() if dq else -1
        lock.release()
        t3 = env.now
        proc.sync += t3 - t0
        proc.lock_wait += t2 - t1
        proc.accesses += 1
        if ctx.record:
            proc.segs.append((t0, t3, SYNC, -1))
        if log is not None:
            log.append((t3, proc.id, "take" if tile >= 0 else "empty", (q, tile) if tile >= 0 else q))
        return tile


class TaskQueue(_Queued):
    name = "task-queue"
    rule = "square"

    def setup(self, ctx, grid):
        m = ctx.machine
        self._make_queues(ctx, blocks(m.P, grid, self.rule), [m.cluster_of(q) for q in range(m.P)])

    def trace(self, ctx, proc):
        p = proc.id
        P = len(self.queues)
        victim = p
        while True:
            t = yield from self._take(ctx, proc, victim)
            if t >= 0:
                if victim != p:
                    proc.steals += 1
                yield from ctx.run_tile(proc, t)
                continue
            victim = (victim + 1) % P
            if victim == p:
                return


class TaskQueueCref(TaskQueue):
    """Task queues over the C reference's blocks (``block_grid_cref``)."""

    name = "task-queue-cref"
    rule = "cref"


class CentralQueue(_Queued):
    name = "central-queue"

    def setup(self, ctx, grid):
        self._make_queues(ctx, [list(range(grid[0] * grid[1]))], [0])

    def assignment(self):
        # nothing is assigned up front: every tile waits in the one shared queue
        return [[] for _ in range(len(self._lat))]

    def trace(self, ctx, proc):
        while True:
            t = yield from self._take(ctx, proc, 0)
            if t < 0:
                return
            yield from ctx.run_tile(proc, t)


SCHEMES = {s.name: s for s in (TaskQueue, TaskQueueCref, StaticContiguous, StaticInterleaved, CentralQueue)}
ALIASES = {
    "task": "task-queue",
    "tq": "task-queue",
    "contiguous": "static-contiguous",
    "interleaved": "static-interleaved",
    "central": "central-queue",
    "dynamic": "central-queue",
}


def get_scheme(name) -> Scheme:
    """A fresh scheme object from its name (or an alias), or the given Scheme instance."""
    if isinstance(name, Scheme):
        return name
    key = ALIASES.get(name, name)
    if key not in SCHEMES:
        raise OptionsError(f"unknown scheme {name!r}; choose from {sorted(SCHEMES)} or aliases {sorted(ALIASES)}")
    return SCHEMES[key]()
