"""The TLB's part of :class:`dashsim.memory.DashMemory`: refills charged as memory stall.

Per processor and tile, the refills of a tile's or a ray's stream of accesses (counted by
:mod:`dashsim.tlb` over the trace, cached with it) cost ``TLB.refill_cycles`` each; with a
page table in the layout, each refill's page-table entry is then read through the caches
(:meth:`TLBCharges._tlb` returns their lines for the model to serve).
"""

from __future__ import annotations

import numpy as np

from .accesses import AccessTrace
from .tlb import PTE_BYTES, TLB, misses_per_segment, profile


class TLBCharges:
    """The TLB refills' charges (a base of :class:`dashsim.memory.DashMemory`, whose
    ``start_frame`` sets the state below)."""

    trace: AccessTrace  # the frame's accesses (its ``_cache`` keeps the counts)
    line: int  # cache line bytes
    _tile: int  # the record's tile side
    proc_stall: np.ndarray  # int64 (P,) stall cycles charged per processor
    tile_stall_: np.ndarray  # int64 (tiles,) and per tile
    proc_tlb: np.ndarray  # int64 (P,) refills per processor
    tile_tlb: np.ndarray  # int64 (tiles,) and per tile
    _tlb_state: list[list]  # per processor: its TLB's pages (dashsim.tlb.Profile.run)
    _pt_line: tuple[int, int] | None  # (page table's first byte, line bytes); None: no entries read
    _priv: tuple[int, int, int] | None  # (first line, end line, stride in lines) of the private arrays

    def _refills(self, t: TLB, p: int, tile: int, n: int) -> int:
        """Charge ``n`` TLB refills to processor ``p`` (and ``tile``): their stall cycles."""
        self.proc_tlb[p] += n
        self.tile_tlb[tile] += n
        stall = n * t.refill_cycles
        self.proc_stall[p] += stall
        self.tile_stall_[tile] += stall
        return stall

    def _tlb_counts(self, t: TLB, kind: str, lines, off) -> list:
        """TLB misses per tile (``kind`` "tiles") or per ray ("rays") over the frame's
        stream in that order (:mod:`dashsim.tlb`), cached with the trace (by pages: the
        SGI's 64-byte lines share the count of DASH's 16-byte ones)."""
        key = ("tlb", kind, self._tile if kind == "tiles" else 0, t.page_bytes, t.user_entries)
        got = self.trace._cache.get(key)
        if got is None:
            got = self.trace._cache[key] = misses_per_segment(lines, off, self.line, t).tolist()
        return got

    def _tlb_profile(self, t: TLB, kind: str, lines, off):
        """The :class:`dashsim.tlb.Profile` of the tiles' or rays' segments, cached with
        the trace (by pages, as :meth:`_tlb_counts`)."""
        key = ("tlb-profile", kind, self._tile if kind == "tiles" else 0, t.page_bytes, t.user_entries)
        got = self.trace._cache.get(key)
        if got is None:
            got = self.trace._cache[key] = profile(lines, off, self.line, t)
        return got

    def _tlb(self, t: TLB, p: int, tile: int, kind: str, seg: int, lines, off):
        """The TLB refills of segment ``seg`` (a tile or a ray) on processor ``p``: their
        stall cycles, and the lines of their page-table entries to read (None: none)."""
        if t.order == "program":
            return self._refills(t, p, tile, self._tlb_counts(t, kind, lines, off)[seg]), None
        prof = self._tlb_profile(t, kind, lines, off)
        n, missed, self._tlb_state[p] = prof.run(self._tlb_state[p], seg)
        stall = self._refills(t, p, tile, n)
        if not n or self._pt_line is None:
            return stall, None
        pages = missed if prof.internal_pages is None else prof.internal_pages[seg] + missed
        pg = np.asarray(pages, np.int64)
        if self._priv is not None and p:  # processor p's own copies of the private arrays
            lo, hi, stride = self._priv
            per = t.page_bytes // self.line
            m = (pg >= lo // per) & (pg < -(-hi // per))
            pg = pg + m * (p * stride // per)
        base, line = self._pt_line
        return stall, (base + pg * PTE_BYTES) // line
