"""Where the frame's arrays lie in memory: the C program's allocation (default) or the record's own.

A record's access trace (:mod:`dashsim.accesses`) gives every read as a byte address in the
record's layout: each array page-aligned, in volren's order.  The cache model's conflicts
and the page placement depend on where the arrays really lie, so dashsim moves them to the
places the program being modelled gives them before it simulates (:func:`relocate`).
Within an array nothing moves: volren writes every index as the C program computes it
(``x`` fastest, its inset map's rows, its pyramid's level shapes), so a read's offset in its
array is the C program's.  Layouts (``LAYOUTS``):

``c-program`` (default)
    SPLASH volrend as it allocates its data (the sizes of a 32-bit R3000: ``long``, ``float``
    and pointers 4 bytes, ``short`` 2).  Shared data comes from the shared arena in the order
    ``main.c`` allocates it, each block after a malloc header of ``HEADER`` bytes and aligned
    to ``ALIGN`` bytes (a malloc of the time: one size word, double-word alignment):

    ============ ======================================================= ====================
    array         C declaration and size                                  source
    ============ ======================================================= ====================
    queues        ``Global``: ``struct GlobalMemory`` (``Index``,          main.c:122,
                  ``Queue[MAX_NUMPROC+1][PAD]`` longs, 2 barriers,         anl.h:26-35
                  3 locks): 1,049,604 bytes + the synchronization words
    data          the density map, ``map_len`` bytes (freed after the      map.c:87,104;
                  preprocessing, after every allocation below: its         main.c:219
                  addresses are not reused)
    normal        ``NORMAL`` (short) per voxel of the inset map            normal.c:53-59,82
    opacity       ``OPACITY`` (unsigned char) per voxel of the inset map   opacity.c:53-58,81
    shading       ``PIXEL`` per entry, ``LOOKUP_SIZE`` = 7,938 entries     main.c:165-166,450;
                  (the record's table: 7,938 in the C reference's mode,    const.h:68
                  volren's 2^13 otherwise)
    image         ``PIXEL`` per pixel, ``frust_len`` squared               main.c:168-171,374
    octree        one block per pyramid level, ``(x y z + 7) / 8`` bytes   octree.c:90-91,
                  each, level 0 first                                      137-139,285
    pixel_state   the mask image, ``MPIXEL`` per pixel (adaptive runs)     main.c:210-211,390
    ============ ======================================================= ====================

    Private data: ``depth_cueing[MAX_OUTLEN]`` (view.c:40, const.h:92: 4,096 floats) is a
    static of the program, and the ANL macros create the processors' processes by fork,
    so each processor reads its own copy (``Layout.private``), in its own cluster's
    memory.  The private data segment starts on an ``L2``-aligned boundary, as the shared
    arena does (both at addresses whose cache index is 0); each processor's copy is
    ``PRIVATE_STRIDE`` bytes after the previous one, so every copy maps to the same
    cache sets, as the same virtual address in every process would.

``record``
    The record's own layout: each array on a page boundary, in volren's order (data,
    opacity, normal, octree, shading, depth_cue, image, pixel_state, queues), all shared.

The task-queue words are not replayed through the caches (their cost is the scheduler's),
so where ``queues`` lies only shifts what follows it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .accesses import AccessTrace, Layout
from .errors import OptionsError, RecordError

LAYOUTS = ("c-program", "record")
DEFAULT_LAYOUT = "c-program"

HEADER = 8  # bytes of malloc's header before each block (one size word, padded to a double)
ALIGN = 8  # malloc's alignment: a double word
WORD = 4  # long, float, pointer on the R3000
MAX_NUMPROC = 1024  # const.h:26
PAD = 256  # anl.h:24: longs per queue slot
SYNC_BYTES = 2 * 16 + 3 * 16  # 2 barriers and 3 lock words (their size is the ANL macros'; assumed a line each)
GLOBAL_BYTES = WORD + (MAX_NUMPROC + 1) * PAD * WORD + SYNC_BYTES
MAX_OUTLEN = 4_096  # const.h:92
L2_BYTES = 256 * 1024  # DASH's second-level cache: the private segment's alignment
PRIVATE_STRIDE = L2_BYTES  # bytes between two processors' private copies (a multiple of L2)

C_ORDER = ("queues", "data", "normal", "opacity", "shading", "image", "octree", "pixel_state")
C_PRIVATE = ("depth_cue",)
C_SIZE = {"queues": GLOBAL_BYTES, "depth_cue": MAX_OUTLEN * WORD}


@dataclass(frozen=True, eq=False)
class Placement:
    """Segments ``[lo, hi)`` of the record's addresses, sorted by ``lo``, each moved by
    ``delta`` (int64 (S,) each); ``layout`` the arrays at their new places."""

    kind: str
    layout: Layout
    lo: np.ndarray
    hi: np.ndarray
    delta: np.ndarray

    def move(self, addresses) -> np.ndarray:
        """The addresses (any int array) at their new places, int64; raises RecordError for
        one outside every array the placement knows."""
        a = np.asarray(addresses, np.int64)
        seg = np.searchsorted(self.lo, a, side="right") - 1
        bad = (seg < 0) | (a >= self.hi[np.maximum(seg, 0)])
        if bad.any():
            raise RecordError(
                f"access trace: {int(bad.sum())} addresses (the first {int(a[bad][0])}) lie outside the layout's arrays"
            )
        return a + self.delta[seg]


def _segments(lay: Layout) -> list[tuple[str, int, int]]:
    """The record's arrays as (name, start, bytes), the octree split into its levels."""
    out = []
    for i, name in enumerate(lay.names):
        b, n = int(lay.base[i]), int(lay.nbytes[i])
        if name == "octree" and lay.octree_levels is not None and len(lay.octree_levels):
            offs = [int(o) for o in lay.octree_levels] + [n]
            out += [(f"octree{k}", b + offs[k], offs[k + 1] - offs[k]) for k in range(len(offs) - 1)]
        else:
            out.append((name, b, n))
    return out


def placement(lay: Layout, kind: str = DEFAULT_LAYOUT) -> Placement:
    """Where the arrays of the record's layout ``lay`` go under layout ``kind`` (see module doc)."""
    if kind not in LAYOUTS:
        raise OptionsError(f"layout {kind!r}: choose from {LAYOUTS}")
    segs = _segments(lay)
    if kind == "record":
        lo = np.array([s[1] for s in segs], np.int64)
        order = np.argsort(lo, kind="stable")
        lo = lo[order]
        hi = lo + np.array([s[2] for s in segs], np.int64)[order]
        return Placement(kind, lay, lo, hi, np.zeros(len(lo), np.int64))
    by_name = {s[0]: s for s in segs}
    placed, size, at = {}, {}, 0

    def alloc(name: str, nbytes: int) -> None:
        nonlocal at
        start = -(-(at + HEADER) // ALIGN) * ALIGN
        placed[name], size[name] = start, nbytes
        at = start + nbytes

    for name in C_ORDER:
        if name == "octree":
            for seg in segs:
                if seg[0].startswith("octree"):
                    alloc(seg[0], seg[2])
        elif name in by_name:
            alloc(name, max(C_SIZE.get(name, 0), by_name[name][2]))
    unknown = [s[0] for s in segs if s[0] not in placed and s[0] not in C_PRIVATE]
    for name in unknown:  # arrays the C program does not have (a synthetic record's): after the rest
        alloc(name, by_name[name][2])
    priv0 = priv = -(-at // L2_BYTES) * L2_BYTES  # the private segment, after the shared arena
    for name in C_PRIVATE:
        if name in by_name:
            placed[name] = priv
            size[name] = max(C_SIZE.get(name, 0), by_name[name][2])
            priv += size[name]
    if priv - priv0 > PRIVATE_STRIDE:
        raise RecordError("the private arrays exceed a processor's private segment")
    lo = np.array([s[1] for s in segs], np.int64)
    n = np.array([s[2] for s in segs], np.int64)
    new = np.array([placed[s[0]] for s in segs], np.int64)
    order = np.argsort(lo, kind="stable")
    # the new layout: one row per array of the record, its allocated size (the octree's
    # levels as one array again, from its first level to the end of its last)
    names, base, nbytes, writable, private = [], [], [], [], []
    for i, name in enumerate(lay.names):
        if name == "octree" and "octree0" in placed:
            assert lay.octree_levels is not None  # _segments split the octree at its levels
            last = f"octree{len(lay.octree_levels) - 1}"
            b, nb = placed["octree0"], placed[last] + size[last] - placed["octree0"]
        else:
            b, nb = placed[name], size[name]
        names.append(name)
        base.append(b)
        nbytes.append(nb)
        writable.append(bool(lay.writable[i]))
        private.append(name in C_PRIVATE)
    octree_levels = None
    if "octree0" in placed:
        octree_levels = np.array(
            [placed[s[0]] - placed["octree0"] for s in segs if s[0].startswith("octree")], np.int64
        )
    new_lay = Layout(
        tuple(names),
        np.array(base, np.int64),
        np.array(nbytes, np.int64),
        np.array(writable),
        lay.align,
        octree_levels=octree_levels,
        private=np.array(private, bool),
        private_stride=PRIVATE_STRIDE,
    )
    return Placement(kind, new_lay, lo[order], (lo + n)[order], (new - lo)[order])


def relocate(trace: AccessTrace, kind: str = DEFAULT_LAYOUT) -> AccessTrace:
    """The trace with its reads and pixel writes at the places of layout ``kind`` (cached on
    the trace; ``record`` returns it as it is)."""
    if kind == "record":
        placement(trace.layout, kind)  # validates the name
        return trace
    got = trace._cache.get(("layout", kind))
    if got is None:
        pl = placement(trace.layout, kind)
        got = AccessTrace(
            pl.layout,
            pl.move(trace.addresses),
            trace.offsets,
            trace.pixel,
            pl.move(trace.write),
            trace.width,
            trace.height,
        )
        trace._cache[("layout", kind)] = got
    return got
