"""The R3000's TLB: which accesses of a stream miss in it, and what a refill costs.

DASH's and the SGI 4D/320's processor, the MIPS R3000, translates every data address
through an on-chip TLB: 64 entries, fully associative, 4 KB pages.  Entries 0-7 are wired
(the operating system's), so a user program's pages share the other 56.  A miss traps to
software: the user-TLB refill handler (nine instructions: read Context and EPC, load the
page-table entry, write EntryLo, ``tlbwr``, return) refills an entry, about 20 cycles with
its exception entry and return when the page-table entry's load hits in the cache (the
order measured for Ultrix on the R2000/R3000, Nagle et al., ISCA 1993).  The refill is
instructions of the kernel, not of the program, so a profile of the program's own
instructions leaves it in the residual the paper calls memory overhead: the model charges
it as memory stall.

Model (declared approximations):

* replacement is LRU over the 56 user entries; the R3000 writes a refill into the entry
  its free-running Random register names (an entry from 8 to 63); over the long runs of
  distinct pages a ray sweeps that misses somewhat less (the head's nonadaptive frame in
  program order: 1.62 misses per sample with uniformly random victims, 1.86 with LRU);
* the page-table entry's load (``TLB.pte``): ``"cached"`` (the default) reads the entry's
  line through the processor's caches like any load (the handler's ``lw`` of the PTE
  from kseg2, a cached, mapped segment: R3000 UTLB miss handler, Kane & Heinrich, *MIPS
  RISC Architecture*, 1992, ch. 6), at the end of the batch whose access missed
  (declared: not interleaved with the batch's other accesses); ``"free"``: the 20 cycles
  only, the load assumed a first-level hit (the model before 2026-12-24).  The memory
  model places the page table (4 bytes per 4 KB page) after the program's arrays;
* ``TLB.order``: ``"processor"`` (the default) gives every processor its own TLB, which
  follows the work it takes in the order it takes it (:class:`Profile` and
  :func:`Profile.run`: exact, equal to :func:`misses` over each processor's own stream);
  ``"program"``: one TLB follows the whole trace in scan-line tile order, as the
  sequential program runs it, and each tile is charged its own misses (the model before
  2026-12-24: a tile out of that order differs by at most 56 refills).
"""

from __future__ import annotations

from bisect import bisect_left, insort
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from .errors import OptionsError

ORDERS = ("processor", "program")
PTE_LOADS = ("cached", "free")
PTE_BYTES = 4  # an R3000 page-table entry (EntryLo): one word


@dataclass(frozen=True)
class TLB:
    """The R3000's data TLB: ``entries`` (64), of which ``wired`` (8) are the kernel's,
    ``page_bytes`` (4 KB), ``refill_cycles`` (20) per miss."""

    entries: int = 64
    wired: int = 8
    page_bytes: int = 4096
    refill_cycles: int = 20
    order: str = "processor"
    pte: str = "cached"

    def __post_init__(self):
        if self.order not in ORDERS:
            raise OptionsError(f"TLB order {self.order!r}: choose from {ORDERS}")
        if self.pte not in PTE_LOADS:
            raise OptionsError(f"TLB page-table entry load {self.pte!r}: choose from {PTE_LOADS}")
        if self.entries - self.wired < 1:
            raise OptionsError(f"TLB: {self.entries} entries with {self.wired} wired leave none for the program")
        if self.page_bytes < 1 or self.page_bytes & (self.page_bytes - 1):
            raise OptionsError(f"TLB page size {self.page_bytes}: a power of two")
        if self.refill_cycles < 0:
            raise OptionsError("TLB refill cycles must not be negative")

    @property
    def user_entries(self) -> int:
        return self.entries - self.wired


R3000 = TLB()


def misses(pages: np.ndarray, entries: int) -> np.ndarray:
    """Which accesses of the page stream ``pages`` (int64 (N,), in program order, from an
    empty TLB) miss in a fully associative LRU TLB of ``entries``: bool (N,).

    An access to the page of the access before it always hits and leaves the LRU order as
    it is (that page is already the most recent), so only page changes are followed one by
    one (a ray's reads alternate among its arrays, so this saves little: ~7% on the head)."""
    pages = np.asarray(pages, np.int64)
    out = np.zeros(len(pages), bool)
    if not len(pages):
        return out
    change = np.flatnonzero(np.concatenate([[True], pages[1:] != pages[:-1]]))
    lru: OrderedDict = OrderedDict()
    hit = lru.move_to_end
    missed = []
    for k, pg in zip(change.tolist(), pages[change].tolist()):
        if pg in lru:
            hit(pg)
            continue
        missed.append(k)
        lru[pg] = None
        if len(lru) > entries:
            lru.popitem(last=False)
    out[missed] = True
    return out


def misses_slow(pages, entries: int) -> np.ndarray:
    """:func:`misses` one access at a time over a plain list, most recent last: the
    obviously-right reference."""
    recent: list[int] = []
    out: list[bool] = []
    for pg in np.asarray(pages, np.int64).tolist():
        if pg in recent:
            recent.remove(pg)
            out.append(False)
        else:
            out.append(True)
            if len(recent) == entries:
                recent.pop(0)
        recent.append(pg)
    return np.array(out, bool)


def misses_per_segment(lines: np.ndarray, offsets, line_bytes: int, tlb: TLB = R3000) -> np.ndarray:
    """TLB misses of each segment ``lines[offsets[i]:offsets[i+1]]`` of one stream of line
    numbers followed in order: int64 (len(offsets) - 1,)."""
    m = misses(_pages(lines, line_bytes, tlb), tlb.user_entries)
    c = np.concatenate([[0], np.cumsum(m, dtype=np.int64)])
    off = np.asarray(offsets, np.int64)
    return c[off[1:]] - c[off[:-1]]


def _pages(lines, line_bytes: int, tlb: TLB) -> np.ndarray:
    """The page of each line number (int64), ``line_bytes`` dividing the TLB's page."""
    if line_bytes > tlb.page_bytes or tlb.page_bytes % line_bytes:
        raise OptionsError(f"{line_bytes}-byte lines do not divide the TLB's {tlb.page_bytes}-byte pages")
    return np.asarray(lines, np.int64) // (tlb.page_bytes // line_bytes)


class Profile:
    """What a TLB needs to know of each segment (a tile's or a ray's accesses) to serve it
    from any state, computed once per stream (:func:`profile`).

    Within a segment, an access whose page the segment touched before hits or misses
    whatever the TLB held when the segment began: the pages used since its previous
    access all belong to the segment.  Only each page's first access in the segment
    depends on the state: the ``k``-th distinct page ``x`` hits iff the state holds it
    with ``r`` more recent pages and ``|those r pages U the segment's first k pages| <
    entries`` (its LRU stack distance).  After the segment, the TLB holds its most recent
    distinct pages, then the state's others, up to ``entries``.

    ``internal`` (S,): misses of the repeat accesses (from an empty TLB); ``first``: per
    segment its distinct pages in the order of their first access; ``last``: its last
    ``entries`` distinct pages, most recent first; ``internal_pages``: the pages of the
    internal misses, in order (for the page-table entries' loads).
    """

    def __init__(self, entries, internal, first, last, internal_pages):
        self.entries, self.internal, self.first, self.last = entries, internal, first, last
        self.internal_pages = internal_pages

    def run(self, state: list, s: int) -> tuple[int, list, list]:
        """Serve segment ``s`` from ``state`` (pages, most recent first): ``(misses, the
        pages of the first-access misses, the new state)``."""
        E = self.entries
        pos = {pg: r for r, pg in enumerate(state)}
        missed = []
        ranks: list = []  # sorted state ranks of the segment's earlier first pages that the state holds
        first = self.first[s]
        for k, x in enumerate(first):
            r = pos.get(x)
            if r is None or k >= E:
                missed.append(x)
                continue
            if r + k - bisect_left(ranks, r) >= E:
                missed.append(x)
            insort(ranks, r)
        last = self.last[s]
        if len(last) < E and state:
            held = set(last)
            new = last + [y for y in state if y not in held]
            del new[E:]
        else:
            new = list(last)
        return self.internal[s] + len(missed), missed, new


def profile(lines, offsets, line_bytes: int, tlb: TLB = R3000) -> Profile:
    """The :class:`Profile` of the segments ``lines[offsets[i]:offsets[i+1]]`` (line
    numbers of ``line_bytes``) for ``tlb``'s user entries."""
    pages = _pages(lines, line_bytes, tlb)
    E = tlb.user_entries
    off = np.asarray(offsets, np.int64)
    S, n = len(off) - 1, len(pages)
    seg = np.repeat(np.arange(S, dtype=np.int64), np.diff(off))
    start = np.zeros(n, bool)
    start[off[:-1][off[:-1] < off[1:]]] = True
    change = start.copy()
    if n:
        change[0] = True
        change[1:] |= pages[1:] != pages[:-1]
    idx = np.flatnonzero(change)
    miss = np.zeros(n, bool)
    last: list = [[] for _ in range(S)]
    missed: list = []
    add = missed.append
    cut = np.searchsorted(idx, off).tolist()  # each segment's page changes: idx[cut[s]:cut[s + 1]]
    il, pl = idx.tolist(), pages[idx].tolist()
    for s_ in range(S):
        a, b = cut[s_], cut[s_ + 1]
        if a == b:
            continue
        lru: OrderedDict = OrderedDict()
        hit, evict = lru.move_to_end, lru.popitem
        for k, pg in zip(il[a:b], pl[a:b]):
            if pg in lru:
                hit(pg)
                continue
            add(k)
            lru[pg] = None
            if len(lru) > E:
                evict(last=False)
        last[s_] = list(reversed(lru))
    miss[missed] = True
    # each page's first access in its segment
    firsts = np.zeros(n, bool)
    if n:
        key = seg * (int(pages.max()) + 1) + pages
        firsts[np.unique(key, return_index=True)[1]] = True
    internal_miss = miss & ~firsts
    c = np.concatenate([[0], np.cumsum(internal_miss, dtype=np.int64)])
    internal = (c[off[1:]] - c[off[:-1]]).tolist()
    fpos = np.flatnonzero(firsts)
    fc = np.concatenate([[0], np.cumsum(firsts, dtype=np.int64)])[off].tolist()
    fp = pages[fpos].tolist()
    first = [fp[fc[i] : fc[i + 1]] for i in range(S)]
    ip = pages[internal_miss].tolist()
    internal_pages = [ip[c[off[i]] : c[off[i + 1]]] for i in range(S)] if len(ip) else None
    return Profile(E, internal, first, last, internal_pages)


def misses_per_processor(lines, offsets, line_bytes: int, runs, tlb: TLB = R3000) -> np.ndarray:
    """The reference for :meth:`Profile.run`: each processor's TLB follows its own stream,
    the segments of ``runs[p]`` (a list of segment indices in the order processor p took
    them) one after the other, from an empty TLB (:func:`misses_slow`): int64 (S,)."""
    pages = _pages(lines, line_bytes, tlb)
    off = np.asarray(offsets, np.int64)
    out = np.zeros(len(off) - 1, np.int64)
    for run in runs:
        if not len(run):
            continue
        parts = [pages[off[s] : off[s + 1]] for s in run]
        m = misses_slow(np.concatenate(parts), tlb.user_entries)
        b = np.concatenate([[0], np.cumsum([len(x) for x in parts])])
        for i, s in enumerate(run):
            out[s] += int(m[b[i] : b[i + 1]].sum())
    return out
