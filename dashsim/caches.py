"""DASH's caches and directory as arrays: where each access of a batch is served.

State (:class:`Caches`): per processor a direct-mapped first-level (``l1``, (P, l1_sets))
and second-level (``l2``, (P, l2_sets)) data cache of tags, int64 line numbers (-1:
invalid), and per line the processor holding it dirty (``owner``, -1: memory is up to
date).  Lines are ``address // line_bytes``; a line's set is ``line mod sets`` and its tag
the whole line number.  Every line has a home cluster (``home``, from the page placement).

A batch is one processor's accesses in program order (line numbers and a write flag);
:meth:`Caches.access` serves it and returns its counts and stall cycles.  A **read** is
served by the first of

=============  ===========================================================  =============
``l1``          the processor's own first-level cache                         ``l1_hit`` (1)
``l2``          its own second-level cache                                    ``l2_hit`` (14)
``cluster``     another second-level cache of its cluster (snooping bus)      ``local`` (30)
``local``       its cluster's memory (the line's home is its own cluster)     ``local`` (30)
``home``        the home cluster's memory, or a dirty copy in the home        ``home`` (100)
                cluster or (home is local) in one remote cluster: 2 hops
``remote``      a dirty copy in a third cluster: 3 hops                       ``remote_dirty`` (135)
=============  ===========================================================  =============

and fills the processor's L1 and L2.  It stalls the processor ``latency - l1_hit`` cycles
(an L1 hit is part of the instruction's own cycle, which the compute cost counts).  A read
of a line another cluster holds dirty makes memory up to date (``owner`` cleared: a
sharing write-back); one served by a dirty copy in the reader's own cluster leaves it dirty
there.

Write policy.  Writes (pixels, pixel states, the shading table, queue words) go through
the write buffer under release consistency.  Without a :class:`WriteBuffer` (``write_buffer=None``)
they never stall the processor; with one, a write that finds the buffer full waits for its
oldest write to drain (below).  Each one
obtains exclusive ownership: it invalidates the line in every other processor's L1 and
L2, allocates it in the writer's L1 and L2 like a read (L1 write-through, L2 write-back),
and makes the writer its dirty owner.  A dirty line evicted from its owner's L2 is written
back (lazily: ``owner`` counts only while the owner's L2 still holds the line).

Inclusion.  Both caches have the same line size and L2 has a multiple of L1's sets, so a
line's L2 set determines its L1 set; since every L2 fill (reads and writes) also fills L1,
the line an L2 fill evicts can no longer be in L1 (its L1 set now holds the new line).
Invalidations remove a line from both.  So L1 is always a subset of L2, and "is line x
cached by processor q" is ``l2[q, x mod l2_sets] == x``: the model relies on that.

Fast and slow.  :meth:`Caches.access` is vectorised: in a direct-mapped cache an access
hits iff the previous access to its set in the batch, or the set's tag before the batch,
is the same line (stable sort by set, compare with the predecessor); L2 sees the L1-miss
subsequence; misses are resolved against the other caches' tags, which do not change
during the batch.  :meth:`Caches.access_slow` does the same one access at a time, the
obviously-right reference that tests compare it with (they agree exactly).

Write buffer (:class:`WriteBuffer`, switchable).  The R3000's first-level data cache is
write-through: every store goes into the write buffer between it and the second-level
cache, and the processor stalls only when a store finds the buffer full (DASH: "a read
buffer and a four-word-deep write buffer" between the 64 KB first-level and the 256 KB
second-level data cache, Lenoski et al., "The Stanford Dash Multiprocessor", IEEE
Computer 25(3), 1992, the paper's reference [10]; the SGI POWER Series' data cache "drives
out through a custom write buffer", SGI's POWER Series technical report, section 2.2).
The depth is quoted from the DASH paper as remembered, not checked against a copy here.
Declared timing: a batch's accesses issue ``spacing`` cycles apart (13: the paper's ~320
instructions of a sample over the trace's ~25 reads of one), each write also after
``write_gap`` cycles of its own work (60: the least the C program computes per written
unit, an interpolated pixel, ``Costs.pixel``; a ray that misses the volume costs 150, a
shading-table entry 300), and each read's stall delays everything after it; the buffer
retires one write at a time, in order, each taking the second-level access (``l2_hit``,
14 cycles) when L2 holds the line, else its memory's
latency (``local`` or ``home``: the write waits for its line and ownership there, the
write-back L2 allocating on a write); every batch starts with an empty buffer (the
compute between two tiles or rays is hundreds of cycles).  A write that arrives with
``depth`` writes not yet retired stalls until the oldest retires.  Both models implement it
(:meth:`Caches.access` loops over the batch's writes only); :attr:`Caches.wb_stall` counts
its cycles per processor.

Caching off (``enabled=False``): every read goes to memory (``local`` or ``home``); writes
go to memory and change nothing.  Bus and network transfers per cluster (line transfers
of L2 misses and write ownership; :attr:`bus_lines`, :attr:`mesh_lines`) are counted for
the queueing model of :mod:`dashsim.memory`, which may set per-transfer waits
(:attr:`bus_wait`, :attr:`mesh_wait`, cycles) that read misses then add to their stall.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from .errors import OptionsError

# Where a read was served (indices of the per-batch counts after READS).
L1, L2, CLUSTER, LOCAL, HOME, REMOTE = range(6)
SERVED = ("l1", "l2", "cluster", "local", "home", "remote")
# counts vector of a batch: reads, reads served at each place (SERVED), writes
READS, WRITES = 6, 7
COUNT_NAMES = SERVED + ("reads", "writes")
NCOUNTS = 8


@dataclass(frozen=True)
class WriteBuffer:
    """The first-level cache's write buffer: ``depth`` writes (4, DASH's), accesses issued
    ``spacing`` cycles apart (13), each write ``write_gap`` (60) cycles more; see the module
    docstring."""

    depth: int = 4
    spacing: int = 13
    write_gap: int = 60

    def __post_init__(self):
        if not isinstance(self.depth, int) or self.depth < 1:
            raise OptionsError(f"write buffer depth {self.depth!r}: a whole number of writes, >= 1")
        if not isinstance(self.spacing, int) or self.spacing < 0:
            raise OptionsError(f"write buffer spacing {self.spacing!r}: whole cycles between accesses, >= 0")
        if not isinstance(self.write_gap, int) or self.write_gap < 0:
            raise OptionsError(f"write buffer write_gap {self.write_gap!r}: whole cycles before a write, >= 0")


DASH_WRITE_BUFFER = WriteBuffer()


def _buffer_stall(wb: WriteBuffer, pos, drain, before) -> int:
    """Stall cycles of writes at batch positions ``pos`` (increasing), each retiring in
    ``drain`` cycles, with ``before[k]`` the read stall of the batch before each of them."""
    pending: deque = deque()
    extra = 0
    depth, sp, gap = wb.depth, wb.spacing, wb.write_gap
    for j, (k, d, b) in enumerate(zip(pos, drain, before)):
        t = k * sp + j * gap + b + extra
        while pending and pending[0] <= t:
            pending.popleft()
        if len(pending) >= depth:
            wait = pending[0] - t
            extra += wait
            t += wait
            while pending and pending[0] <= t:
                pending.popleft()
        pending.append(max(t, pending[-1] if pending else t) + d)
    return extra


class Caches:
    """Caches of P processors in clusters of ``cluster_size``; see the module docstring.

    ``home``: int16 (lines,) home cluster of every line of the address space.  ``latency``:
    dict of ``l1_hit``, ``l2_hit``, ``local``, ``home``, ``remote_dirty`` (cycles).
    """

    def __init__(
        self,
        P: int,
        cluster_size: int,
        l1_sets: int,
        l2_sets: int,
        home: np.ndarray,
        latency: dict,
        enabled: bool = True,
        write_buffer: WriteBuffer | None = None,
    ):
        if l2_sets % l1_sets:
            raise ValueError("the model relies on inclusion: L2 sets must be a multiple of L1 sets")
        self.P, self.enabled = int(P), bool(enabled)
        self.n1, self.n2 = int(l1_sets), int(l2_sets)
        self.l1 = np.full((P, self.n1), -1, np.int64)
        self.l2 = np.full((P, self.n2), -1, np.int64)
        self.home = np.asarray(home, np.int16)
        self.owner = np.full(len(self.home), -1, np.int32)
        self.cluster_of = np.arange(P) // cluster_size
        clusters = int(self.cluster_of[-1]) + 1
        self.mates = [
            np.array([q for q in range(P) if self.cluster_of[q] == self.cluster_of[p] and q != p], np.int64)
            for p in range(P)
        ]
        h = self.home.max(initial=0) + 1
        self.nclusters = max(clusters, int(h))
        lat = latency
        base = lat["l1_hit"]
        self.stall_of = np.array(
            [
                0,
                lat["l2_hit"] - base,
                lat["local"] - base,
                lat["local"] - base,
                lat["home"] - base,
                lat["remote_dirty"] - base,
            ],
            np.int64,
        )
        self.wb = write_buffer
        self.wb_stall = np.zeros(P, np.int64)
        self.drain_of = (int(lat["l2_hit"]), int(lat["local"]), int(lat["home"]))
        self.bus_lines = np.zeros(self.nclusters, np.int64)
        self.mesh_lines = np.zeros(self.nclusters, np.int64)
        self.bus_wait = np.zeros(self.nclusters, np.int64)
        self.mesh_wait = np.zeros(self.nclusters, np.int64)

    def flush(self) -> None:
        """Empty every cache (dirty lines written back)."""
        self.l1.fill(-1)
        self.l2.fill(-1)
        self.owner.fill(-1)

    def state(self) -> tuple:
        """Copies of (l1, l2, owner), e.g. to compare two models."""
        return self.l1.copy(), self.l2.copy(), self.owner.copy()

    # -- the vectorised model ------------------------------------------------------------
    @staticmethod
    def _direct(tags: np.ndarray, x: np.ndarray, sets: int) -> np.ndarray:
        """Hits of the accesses ``x`` to a direct-mapped cache ``tags`` (updated in place)."""
        n = len(x)
        s = x % sets
        if n > 512 and sets <= 32768:  # a 16-bit key: numpy's stable sort is a radix sort then
            s = s.astype(np.int16)
        order = np.argsort(s, kind="stable")
        xs, ss = x[order], s[order]
        first = np.empty(n, bool)
        first[0] = True
        np.not_equal(ss[1:], ss[:-1], out=first[1:])
        prev = np.empty(n, np.int64)
        prev[1:] = xs[:-1]
        fs = ss[first]
        prev[first] = tags[fs]
        hit = np.empty(n, bool)
        hit[order] = prev == xs
        last = np.empty(n, bool)
        last[-1] = True
        last[:-1] = first[1:]
        tags[ss[last]] = xs[last]
        return hit

    def access(self, p: int, x: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, int]:
        """Serve processor p's batch: lines ``x`` int64 (n,), writes ``w`` bool (n,).

        Returns ``(counts, stall)``: counts int64 (NCOUNTS,) (reads, where each read was
        served, writes; indices as ``SERVED``, ``READS``, ``WRITES``) and the stall cycles.
        """
        counts = np.zeros(NCOUNTS, np.int64)
        n = len(x)
        if n == 0:
            return counts, 0
        wpos = np.flatnonzero(w)
        nw = len(wpos)
        counts[READS], counts[WRITES] = n - nw, nw
        c = int(self.cluster_of[p])
        nc_ = self.nclusters
        if not self.enabled:
            rx = x[~w] if nw else x
            local = self.home[rx] == c
            nl = int(np.count_nonzero(local))
            counts[LOCAL], counts[HOME] = nl, len(rx) - nl
            self.bus_lines[c] += len(rx)
            far = self.home[rx[~local]]
            nf = np.bincount(far, minlength=nc_)
            self.bus_lines += nf
            self.mesh_lines += nf
            stall = nl * self.stall_of[LOCAL] + (len(rx) - nl) * self.stall_of[HOME]
            stall += len(rx) * self.bus_wait[c] + int(nf @ (self.bus_wait + self.mesh_wait))
            if self.wb is not None and nw >= self.wb.depth:  # fewer writes than the depth never wait
                rs = np.zeros(n, np.int64)
                hr = self.home[rx].astype(np.int64)
                rs[~w] = (
                    np.where(local, self.stall_of[LOCAL], self.stall_of[HOME] + self.bus_wait[hr] + self.mesh_wait[hr])
                    + self.bus_wait[c]
                )
                stall += self._wb(p, wpos, self.home[x[wpos]] == c, np.zeros(nw, bool), rs)
            return counts, int(stall)
        hit1 = self._direct(self.l1[p], x, self.n1)
        mi = np.flatnonzero(~hit1)
        counts[L1] = n - len(mi) - (np.count_nonzero(hit1[wpos]) if nw else 0)
        if len(mi) == 0:  # every access hit L1; writes still take ownership (found by a property test)
            stall = 0
            if nw:
                uw = np.unique(x[wpos])
                self._invalidate_others(p, uw)
                self.owner[uw] = p
                if self.wb is not None and nw >= self.wb.depth:
                    stall = self._wb(p, wpos, None, np.ones(nw, bool), np.zeros(n, np.int64))
            return counts, stall
        x2 = x[mi]
        hit2 = self._direct(self.l2[p], x2, self.n2)
        if nw:
            w2 = w[mi]
            counts[L2] = np.count_nonzero(hit2 & ~w2)
            miss = mi[~hit2]  # stream positions of the L2 misses, in order
            mw = w[miss]
            rpos = miss[~mw]
        else:
            counts[L2] = np.count_nonzero(hit2)
            miss = rpos = mi[~hit2]
        rx = x[rpos]
        s2 = rx % self.n2
        after = None
        if nw and len(rpos) and wpos[0] < rpos[-1]:  # some read follows one of the batch's writes
            wl = x[wpos]
            uw, ui = np.unique(wl, return_index=True)
            fpos = wpos[ui]  # first write of each written line
            k = np.minimum(np.searchsorted(uw, rx), len(uw) - 1)
            after = (uw[k] == rx) & (fpos[k] < rpos)  # read after this batch's own write
            if not after.any():
                after = None
        incl = np.zeros(len(rx), bool)
        for q in self.mates[p]:
            incl |= self.l2[q, s2] == rx
        if after is not None:
            incl &= ~after
        home = self.home[rx].astype(np.int64)
        o = self.owner[rx]
        maybe = o >= 0
        dirty = None
        if maybe.any():
            od = np.maximum(o, 0)
            dirty = maybe & (self.l2[od, s2] == rx) & (self.cluster_of[od] != c) & ~incl
            if after is not None:
                dirty &= ~after
            if dirty.any():
                firstocc = np.zeros(len(rx), bool)
                firstocc[np.unique(rx, return_index=True)[1]] = True
                dirty &= firstocc
            if not dirty.any():
                dirty = None
        cat = np.where(home == c, LOCAL, HOME)
        cat[incl] = CLUSTER
        if dirty is not None:
            two_hop = (home == c) | (home == self.cluster_of[od])
            cat[dirty] = np.where(two_hop[dirty], HOME, REMOTE)
        nc = np.bincount(cat, minlength=6)
        counts[CLUSTER : REMOTE + 1] = nc[CLUSTER : REMOTE + 1]
        stall = int(counts[L2]) * int(self.stall_of[L2]) + int(nc @ self.stall_of)
        # bus and network transfers; queueing waits of the read misses
        hf = home[cat >= HOME]
        self.bus_lines[c] += len(miss)
        nf = np.bincount(hf, minlength=nc_)
        if nw and len(miss) > len(rpos):
            wm = self.home[x[miss[mw]]]
            nf = nf + np.bincount(wm[wm != c], minlength=nc_)
        self.bus_lines += nf
        self.mesh_lines += nf
        waits = self.bus_wait.any() or self.mesh_wait.any()
        if waits:
            stall += len(rx) * int(self.bus_wait[c]) + int((self.bus_wait[hf] + self.mesh_wait[hf]).sum())
        if self.wb is not None and nw >= self.wb.depth:
            rs = np.zeros(n, np.int64)  # each read's stall, in batch order
            rs[mi[hit2 & ~w[mi]]] = self.stall_of[L2]
            rr = self.stall_of[cat]
            if waits:
                far = cat >= HOME
                rr = rr + self.bus_wait[c] + far * (self.bus_wait[home] + self.mesh_wait[home])
            rs[rpos] = rr
            l2w = np.ones(nw, bool)  # writes whose line L2 held (after L1, or in L2)
            wm = miss[w[miss]]
            l2w[np.searchsorted(wpos, wm)] = False
            stall += self._wb(p, wpos, self.home[x[wpos]] == c, l2w, rs)
        if dirty is not None:
            self.owner[rx[dirty]] = -1
        if nw:
            uw = np.unique(x[wpos])
            self._invalidate_others(p, uw)
            self.owner[uw] = p
        return counts, stall

    def _wb(self, p: int, wpos, local, l2, rs) -> int:
        """The write buffer's stall of a batch's writes at ``wpos``: ``l2`` (bool per
        write) those L2 held, ``local`` whether the others' home is the writer's cluster,
        ``rs`` every access's read stall (batch order)."""
        assert self.wb is not None  # (called only with a write buffer)
        d2, dl, dh = self.drain_of
        drain = np.where(l2, d2, np.where(local, dl, dh)) if local is not None else np.full(len(wpos), d2)
        before = np.concatenate([[0], np.cumsum(rs)])[wpos]
        st = _buffer_stall(self.wb, wpos.tolist(), drain.tolist(), before.tolist())
        self.wb_stall[p] += st
        return st

    def _invalidate_others(self, p: int, lines: np.ndarray) -> None:
        for tags, sets in ((self.l1, self.n1), (self.l2, self.n2)):
            s = lines % sets
            m = tags[:, s] == lines[None, :]
            m[p] = False
            rows, cols = np.nonzero(m)
            tags[rows, s[cols]] = -1

    # -- the reference: one access at a time --------------------------------------------
    def access_slow(self, p: int, x, w) -> tuple[np.ndarray, int]:
        """The same as :meth:`access`, one access after the other in plain Python."""
        counts = np.zeros(NCOUNTS, np.int64)
        c = int(self.cluster_of[p])
        stall = 0
        l1, l2, owner, home = self.l1, self.l2, self.owner, self.home
        wb = self.wb
        pending: deque = deque()  # the write buffer: when each write in it retires
        d2, dl, dh = self.drain_of
        j = 0  # writes so far
        for k, (xi, wi) in enumerate(zip(np.asarray(x).tolist(), np.asarray(w).tolist())):
            counts[WRITES if wi else READS] += 1
            h = int(home[xi])
            if wi and wb is not None:  # the write enters the buffer, waiting while it is full
                t = k * wb.spacing + j * wb.write_gap + stall  # after the batch's earlier accesses and stalls
                j += 1
                while pending and pending[0] <= t:
                    pending.popleft()
                if len(pending) == wb.depth:
                    wait = pending[0] - t
                    stall += wait
                    self.wb_stall[p] += wait
                    t = pending.popleft()
                in_l2 = self.enabled and l2[p, xi % self.n2] == xi
                drain = d2 if in_l2 else (dl if h == c else dh)
                pending.append(max(t, pending[-1] if pending else t) + drain)
            if not self.enabled:
                if not wi:
                    where: int | None = LOCAL if h == c else HOME  # None (below): a write miss, counted in WRITES
                    counts[where] += 1
                    stall += int(self.stall_of[where]) + int(self.bus_wait[c])
                    self.bus_lines[c] += 1
                    if h != c:
                        self.bus_lines[h] += 1
                        self.mesh_lines[h] += 1
                        stall += int(self.bus_wait[h] + self.mesh_wait[h])
                continue
            s1, s2 = xi % self.n1, xi % self.n2
            if l1[p, s1] == xi:
                where = L1
            else:
                l1[p, s1] = xi
                if l2[p, s2] == xi:
                    where = L2
                else:
                    l2[p, s2] = xi
                    self.bus_lines[c] += 1
                    if wi:
                        where = None
                        if h != c:
                            self.bus_lines[h] += 1
                            self.mesh_lines[h] += 1
                    elif any(l2[q, s2] == xi for q in self.mates[p]):
                        where = CLUSTER
                    else:
                        o = int(owner[xi])
                        if o >= 0 and l2[o, s2] == xi and self.cluster_of[o] != c:
                            where = HOME if h == c or h == self.cluster_of[o] else REMOTE
                            owner[xi] = -1
                        else:
                            where = LOCAL if h == c else HOME
                    if not wi:
                        stall += int(self.bus_wait[c])
                        if where in (HOME, REMOTE):
                            self.bus_lines[h] += 1
                            self.mesh_lines[h] += 1
                            stall += int(self.bus_wait[h] + self.mesh_wait[h])
            if wi:
                for q in range(self.P):
                    if q != p:
                        if l1[q, xi % self.n1] == xi:
                            l1[q, xi % self.n1] = -1
                        if l2[q, s2] == xi:
                            l2[q, s2] = -1
                owner[xi] = p
            else:
                counts[where] += 1
                stall += int(self.stall_of[where])
        return counts, stall
