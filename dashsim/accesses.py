"""dashsim's copy of a frame's access trace: each traced ray's reads, in the paper's layout.

The record (keys :data:`dashsim.schema.ACCESS_KEYS`, written by ``volren.accesses`` into
the same ``.npz`` as the frame's TileWork or AdaptiveTrace) carries everything: the byte
address of every read, ray after ray (CSR), each ray's pixel and pixel write, and the
layout table of the arrays (name, base, bytes, whether the program writes it).  Reads are
the only accesses in it; the writes a frame makes besides its pixels (the shading table,
pixel states, queue words) are the simulator's, at addresses of the layout's arrays.

:meth:`AccessTrace.streams` turns it into what a cache model consumes for one line size:
per ray, its reads as line numbers followed by its pixel write (int64 line numbers and a
bool write flag per access), in the record's ray order.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import RecordError, reading_record
from .schema import ACCESS_KEYS


@dataclass(frozen=True, eq=False)
class Layout:
    """Arrays of the program: ``names`` (A,), ``base``/``nbytes`` int64 (A,), ``writable`` bool (A,).

    ``octree_levels`` int64 (levels,): each pyramid level's offset from the octree's base
    (None: unknown).  ``private`` bool (A,): arrays of which every processor has its own
    copy (:mod:`dashsim.layout`), processor p's ``p * private_stride`` bytes after the
    address given here; None: all shared."""

    names: tuple
    base: np.ndarray
    nbytes: np.ndarray
    writable: np.ndarray
    align: int
    octree_levels: np.ndarray | None = None
    private: np.ndarray | None = None
    private_stride: int = 0

    def span(self, name: str) -> tuple[int, int]:
        """Byte range ``[lo, hi)`` of array ``name``."""
        if name not in self.names:
            raise KeyError(f"the layout has no array {name!r} (it has {list(self.names)})")
        i = self.names.index(name)
        return int(self.base[i]), int(self.base[i] + self.nbytes[i])

    def is_private(self, name: str) -> bool:
        return self.private is not None and bool(self.private[self.names.index(name)])

    @property
    def total_bytes(self) -> int:
        """Bytes from 0 to the end of the last shared array, padded to ``align``."""
        shared = ~self.private if self.private is not None else np.ones(len(self.names), bool)
        end = int((self.base + self.nbytes)[shared].max(initial=0))
        return -(-end // self.align) * self.align

    @property
    def private_span(self) -> tuple[int, int] | None:
        """Byte range ``[lo, hi)`` of processor 0's private arrays (None: none)."""
        if self.private is None or not self.private.any():
            return None
        m = self.private
        return int(self.base[m].min()), int((self.base + self.nbytes)[m].max())

    @classmethod
    def single(cls, nbytes: int, align: int = 4096) -> Layout:
        """A layout of one read-only array (for synthetic traces)."""
        return cls(("data",), np.array([0], np.int64), np.array([nbytes], np.int64), np.array([False]), align)


@dataclass(frozen=True, eq=False)
class AccessTrace:
    """Per ray (R,): its reads ``addresses[offsets[r]:offsets[r+1]]`` (uint32 byte addresses;
    int64 once moved to another layout, :func:`dashsim.layout.relocate`),
    its ``pixel`` (y * width + x) and the byte of its pixel ``write``; the ``layout``."""

    layout: Layout
    addresses: np.ndarray
    offsets: np.ndarray
    pixel: np.ndarray
    write: np.ndarray
    width: int
    height: int
    _cache: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        R = len(self.pixel)
        if self.offsets.shape != (R + 1,) or self.offsets[0] != 0 or self.offsets[-1] != len(self.addresses):
            raise RecordError("access trace: offsets must be (rays + 1,), from 0 to the number of reads")
        if np.any(np.diff(self.offsets) < 0):
            raise RecordError("access trace: offsets must not decrease")
        if self.write.shape != (R,):
            raise RecordError("access trace: one pixel write per ray")

    @property
    def rays(self) -> int:
        return len(self.pixel)

    @property
    def reads(self) -> int:
        return len(self.addresses)

    @classmethod
    def from_arrays(cls, d) -> AccessTrace:
        """From a mapping with the ``acc_*`` keys (an open ``.npz`` or ``volren``'s ``arrays()``)."""
        missing = [k for k in ACCESS_KEYS if k not in d]
        if missing:
            raise RecordError(f"not an access trace: missing keys {missing}")
        lay = Layout(tuple(str(n) for n in np.asarray(d["acc_layout_name"])),
                     np.asarray(d["acc_layout_base"], np.int64), np.asarray(d["acc_layout_bytes"], np.int64),
                     np.asarray(d["acc_layout_writable"], bool), int(d["acc_align"]),
                     octree_levels=np.asarray(d["acc_octree_levels"], np.int64))
        return cls(lay, np.asarray(d["acc_addresses"], np.uint32), np.asarray(d["acc_offsets"], np.int64),
                   np.asarray(d["acc_pixel"], np.int64), np.asarray(d["acc_write"], np.int64),
                   int(d["acc_width"]), int(d["acc_height"]))

    @classmethod
    def load(cls, src) -> AccessTrace | None:
        """From an ``.npz`` path (None when the record has no trace), an object with
        ``arrays()`` (volren's AccessTrace), a mapping, or an AccessTrace (returned as is)."""
        if src is None or isinstance(src, AccessTrace):
            return src
        if isinstance(src, (str, Path)):
            with reading_record(src, "access trace"), np.load(src) as z:
                if "acc_addresses" not in z.files:
                    return None
                return cls.from_arrays({k: z[k] for k in ACCESS_KEYS})
        if hasattr(src, "arrays"):
            return cls.from_arrays(src.arrays())
        return cls.from_arrays(src)

    def streams(self, line_bytes: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(lines, is_write, offsets)``: per ray its reads' line numbers then its pixel
        write's, int64 (N + R,), bool (N + R,), int64 (R + 1,); cached per line size."""
        got = self._cache.get(line_bytes)
        if got is None:
            R = self.rays
            offsets = self.offsets + np.arange(R + 1)
            lines = np.empty(len(self.addresses) + R, np.int64)
            is_write = np.zeros(len(lines), bool)
            wpos = offsets[1:] - 1
            is_write[wpos] = True
            lines[~is_write] = self.addresses.astype(np.int64) // line_bytes
            lines[wpos] = self.write // line_bytes
            got = self._cache[line_bytes] = (lines, is_write, offsets)
        return got


def synthetic(addresses_per_ray, pixels=None, width: int | None = None, writes=None,
              layout: Layout | None = None) -> AccessTrace:
    """An access trace from lists of byte addresses per ray (tests, scenarios).

    ``pixels`` default 0 .. R-1 on a ``width x 1`` image; ``writes`` (R,) the pixel-write
    byte of each ray (default: one past the highest read, per pixel).
    """
    R = len(addresses_per_ray)
    pix = np.arange(R) if pixels is None else np.asarray(pixels, np.int64)
    flat = np.concatenate([np.asarray(a, np.int64) for a in addresses_per_ray]) if R else np.zeros(0, np.int64)
    off = np.concatenate([[0], np.cumsum([len(a) for a in addresses_per_ray])]).astype(np.int64)
    top = int(flat.max()) + 1 if len(flat) else 0
    if writes is None:
        writes = top + pix
    writes = np.asarray(writes, np.int64)
    if layout is None:
        layout = Layout.single(max(top, int(writes.max(initial=0)) + 1))
    w = int(width if width is not None else max(1, int(pix.max(initial=0)) + 1))
    return AccessTrace(layout, flat.astype(np.uint32), off, pix, writes, w, -(-int(pix.max(initial=0) + 1) // w))
