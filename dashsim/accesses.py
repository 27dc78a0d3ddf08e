"""dashsim's copy of a frame's access trace: each traced ray's reads, in the paper's layout.

:class:`Layout` is the record's layout table for both packages: volren's writer
(``volren.access_trace.layout``) makes one and dashsim reads it back.

The record (keys :data:`dashsim.schema.ACCESS_KEYS`, written by ``volren.access_trace`` into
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
from .schema import ACCESS_KEYS, MAX_IMAGE_SIDE, check_npz, int_array, scalar_int

# A record's shared arrays end within this many bytes: the largest memory of the machines
# modelled (the SGI 4D/320's 256 MB; DASH's 16 clusters of 16 MB), which the placement and
# the caches' line table are sized by.  Addresses are uint32 in the record besides.
MAX_LAYOUT_BYTES = 1 << 28
# The arrays dashsim's memory model addresses besides the reads: pixel writes and states,
# and the shading table the shading phase writes.
REQUIRED_ARRAYS = ("image", "pixel_state", "shading")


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

    def __post_init__(self):
        A = len(self.names)
        for k in ("base", "nbytes", "writable"):
            if np.shape(getattr(self, k)) != (A,):
                raise RecordError(f"layout: {k} has shape {np.shape(getattr(self, k))}, one per array ({A})")
        if self.private is not None and np.shape(self.private) != (A,):
            raise RecordError(f"layout: private has shape {np.shape(self.private)}, one per array ({A})")
        if int(self.align) < 1:  # total_bytes rounds to it
            raise RecordError(f"layout: align must be >= 1, got {self.align}")

    def base_of(self, name: str) -> int:
        """Byte address of array ``name``'s first byte."""
        return self.span(name)[0]

    def span(self, name: str) -> tuple[int, int]:
        """Byte range ``[lo, hi)`` of array ``name``."""
        if name not in self.names:
            raise RecordError(f"access trace: the layout has no array {name!r} (it has {list(self.names)})")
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
        """From a mapping with the ``acc_*`` keys (an open ``.npz`` or ``volren``'s ``arrays()``);
        every field is checked, and named in the RecordError that refuses it."""
        missing = [k for k in ACCESS_KEYS if k not in d]
        if missing:
            raise RecordError(f"not an access trace: missing keys {missing}")
        lay = _layout_from(d)
        width = scalar_int(d["acc_width"], "acc_width", 1, MAX_IMAGE_SIDE)
        height = scalar_int(d["acc_height"], "acc_height", 1, MAX_IMAGE_SIDE)
        pixel = int_array(d["acc_pixel"], "acc_pixel", (None,), 0, width * height - 1)
        R = len(pixel)
        if len(np.unique(pixel)) != R:
            raise RecordError("acc_pixel: a pixel has more than one ray")
        offsets = int_array(d["acc_offsets"], "acc_offsets", (R + 1,), 0)
        addresses = np.asarray(d["acc_addresses"])
        if addresses.dtype != np.uint32 or addresses.ndim != 1:  # volren's; any other is checked (a copy)
            addresses = int_array(addresses, "acc_addresses", (None,), 0, 2**32 - 1)
        if offsets[0] != 0 or offsets[-1] != len(addresses) or np.any(np.diff(offsets) < 0):
            raise RecordError(f"acc_offsets: must rise from 0 to the number of reads ({len(addresses)})")
        write = int_array(d["acc_write"], "acc_write", (R,), 0)
        for k in ("acc_samples", "acc_cells_visited", "acc_cells_skipped"):
            int_array(d[k], k, (R,), 0)
        # every read in one of the layout's arrays and every pixel write in the image: the
        # caches' line table covers the layout only
        lo = np.asarray(lay.base, np.int64)
        order = np.argsort(lo, kind="stable")
        lo, hi = lo[order], (lo + lay.nbytes)[order]
        outside = _outside(addresses, lo, hi)
        if outside:
            raise RecordError(f"acc_addresses: {outside} reads lie outside the layout's arrays")
        img_lo, img_hi = lay.span("image")
        if R and (int(write.min()) < img_lo or int(write.max()) >= img_hi):
            raise RecordError(f"acc_write: a pixel write outside the image array [{img_lo}, {img_hi})")
        for name in ("image", "pixel_state"):
            b, e = lay.span(name)
            if e - b < width * height:
                raise RecordError(
                    f"acc_layout_bytes: {name} holds {e - b} bytes, fewer than the "
                    f"{width} x {height} pixels of acc_width x acc_height"
                )
        return cls(lay, addresses.astype(np.uint32), offsets, pixel, write, width, height)

    def check_covers(
        self, image_shape, rays_per_tile=None, tile: int = 1, traced=None, shading_entries: int = 0
    ) -> None:
        """Raise RecordError unless the trace is the frame's: its image ``image_shape`` (h, w),
        one ray for every traced ray (``rays_per_tile``, (tiles_y, tiles_x), at ``tile``; or
        the pixels of the (h, w) bool ``traced``), and the ``shading_entries`` the shading
        phase writes within the layout's table."""
        h, w = (int(v) for v in image_shape)
        if (self.height, self.width) != (h, w):
            raise RecordError(f"acc_width x acc_height: {self.width} x {self.height}, but the frame is {w} x {h}")
        if traced is not None:
            want: np.ndarray = np.flatnonzero(np.asarray(traced).ravel())  # (rays,); below (tiles_y, tiles_x)
            if len(want) != self.rays or not np.array_equal(np.sort(self.pixel), want):
                raise RecordError(
                    f"acc_pixel: the trace has {self.rays} rays, not the {len(want)} traced pixels of the frame"
                )
        if rays_per_tile is not None:
            want = np.asarray(rays_per_tile, np.int64)
            px, py = self.pixel % w, self.pixel // w
            got = np.bincount((py // tile) * want.shape[1] + px // tile, minlength=want.size).reshape(want.shape)
            if not np.array_equal(got, want):
                bad = int((got != want).sum())
                raise RecordError(
                    f"acc_pixel: the trace has {self.rays} rays, the frame {int(want.sum())}; "
                    f"{bad} tiles differ (an access trace must cover every ray of its frame)"
                )
        lo, hi = self.layout.span("shading")
        if int(shading_entries) > hi - lo:
            raise RecordError(
                f"shading_entries: {shading_entries} entries, but the layout's shading table holds {hi - lo}"
            )

    @classmethod
    def load(cls, src) -> AccessTrace | None:
        """From an ``.npz`` path (None when the record has no trace), an object with
        ``arrays()`` (volren's AccessTrace), a mapping, or an AccessTrace (returned as is)."""
        if src is None or isinstance(src, AccessTrace):
            return src
        if isinstance(src, (str, Path)):
            check_npz(src)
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


def _layout_from(d) -> Layout:
    """The record's layout table, each ``acc_layout_*`` field checked."""
    table = np.asarray(d["acc_layout_name"])
    if table.ndim != 1 or table.dtype.kind not in "US":
        raise RecordError(f"acc_layout_name: one string per array, got {table.dtype} of shape {table.shape}")
    names = tuple(str(n) for n in table)
    A = len(names)
    if len(set(names)) != A:
        raise RecordError(f"acc_layout_name: an array is named twice in {list(names)}")
    missing = [n for n in REQUIRED_ARRAYS if n not in names]
    if missing:
        raise RecordError(f"acc_layout_name: the layout has no {missing} (the memory model writes to them)")
    base = int_array(d["acc_layout_base"], "acc_layout_base", (A,), 0)
    nbytes = int_array(d["acc_layout_bytes"], "acc_layout_bytes", (A,), 0, MAX_LAYOUT_BYTES)
    writable = np.asarray(d["acc_layout_writable"])
    if (
        writable.shape != (A,)
        or writable.dtype.kind not in "biu"
        or (writable.dtype.kind != "b" and (A and (writable.min() < 0 or writable.max() > 1)))
    ):
        raise RecordError(
            f"acc_layout_writable: one bool per array ({A}), got {writable.dtype} of shape {writable.shape}"
        )
    end = base + nbytes
    if A and int(end.max()) > MAX_LAYOUT_BYTES:
        raise RecordError(
            f"acc_layout_base: the arrays end at byte {int(end.max())}, beyond the simulator's limit "
            f"of {MAX_LAYOUT_BYTES} (the modelled machines' memory)"
        )
    order = np.argsort(base, kind="stable")
    if np.any(base[order][1:] < end[order][:-1]):
        raise RecordError("acc_layout_base: two arrays of the layout overlap")
    align = scalar_int(d["acc_align"], "acc_align", 1, MAX_LAYOUT_BYTES)
    if align & (align - 1):
        raise RecordError(f"acc_align: {align} is not a power of two")
    levels = int_array(d["acc_octree_levels"], "acc_octree_levels", (None,), 0)
    if len(levels):
        if "octree" not in names:
            raise RecordError("acc_octree_levels: octree levels, but the layout has no octree array")
        size = int(nbytes[names.index("octree")])
        if levels[0] != 0 or np.any(np.diff(levels) <= 0) or int(levels[-1]) >= max(size, 1):
            raise RecordError(f"acc_octree_levels: offsets must rise from 0 within the octree's {size} bytes")
    return Layout(names, base, nbytes, writable.astype(bool), align, octree_levels=levels)


def _outside(addresses: np.ndarray, lo: np.ndarray, hi: np.ndarray, chunk: int = 1 << 22) -> int:
    """How many of ``addresses`` lie in none of the sorted, disjoint ranges ``[lo, hi)``
    (in chunks: a head frame has tens of millions of reads)."""
    n = 0
    for i in range(0, len(addresses), chunk):
        a = addresses[i : i + chunk]
        seg = np.searchsorted(lo, a, side="right") - 1
        n += int(((seg < 0) | (a >= hi[np.maximum(seg, 0)])).sum())
    return n


def synthetic(
    addresses_per_ray, pixels=None, width: int | None = None, writes=None, layout: Layout | None = None
) -> AccessTrace:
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
