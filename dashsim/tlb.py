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
* the page-table entry's load is not replayed through the caches (assumed a hit);
* :func:`misses` follows one stream in the program's order; the memory model counts a
  frame's misses over its whole trace in scan-line tile order, as the sequential program
  runs it, and charges each tile its own.  A processor that takes tiles out of that order
  starts a tile with another's pages in its TLB, which a ray's working set (hundreds of
  pages) flushes within its first samples: at most 56 refills a tile differ.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from .errors import OptionsError


@dataclass(frozen=True)
class TLB:
    """The R3000's data TLB: ``entries`` (64), of which ``wired`` (8) are the kernel's,
    ``page_bytes`` (4 KB), ``refill_cycles`` (20) per miss."""

    entries: int = 64
    wired: int = 8
    page_bytes: int = 4096
    refill_cycles: int = 20

    def __post_init__(self):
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
    recent, out = [], []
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
    per_page = tlb.page_bytes // line_bytes if line_bytes <= tlb.page_bytes else None
    if per_page is None or tlb.page_bytes % line_bytes:
        raise OptionsError(f"{line_bytes}-byte lines do not divide the TLB's {tlb.page_bytes}-byte pages")
    m = misses(np.asarray(lines, np.int64) // per_page, tlb.user_entries)
    c = np.concatenate([[0], np.cumsum(m, dtype=np.int64)])
    off = np.asarray(offsets, np.int64)
    return c[off[1:]] - c[off[:-1]]
