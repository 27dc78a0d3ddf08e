"""Memory access traces: every traced ray's reads, as byte addresses in the paper's layout.

On request only (nothing here runs during a normal render), :func:`trace_frame` replays on
the host, in NumPy, the march of the kernel for the rays of a frame, and lists for each
ray, in the order it makes them, the reads the paper's C program makes for the same
samples.  The simulator (dashsim) charges memory stalls from these traces; it needs
nothing from volren but the record, which carries the layout table.

Layout (:class:`dashsim.accesses.Layout`): the paper's linearized arrays (section 3; about 4 bytes
per voxel: docs/dash.md, "What a voxel costs in memory"), in this order, each starting on an
``align``-byte (page) boundary:

========== ====================================================== ============
name        contents                                                written
========== ====================================================== ============
data        the input volume, 1 byte per voxel (never read by the   no
            march; it occupies memory pages all the same)
opacity     1 byte per working-volume voxel, index ``(z my + y) mx   no
            + x`` (x fastest)
normal      the 13-bit normal code, 2 bytes per voxel, same index    no
octree      the C program's binary pyramid, 1 bit per node; level 0  no
            first, each level ``(z ly + y) lx + x``, 8 nodes a byte,
            each level starting on a byte (``octree_levels`` gives
            their byte offsets); level 0 has the working volume's
            shape and level l+1 halves level l, rounding up
            (:func:`pyramid_shapes`, octree.c)
shading     the shading table, 1 byte per entry, ``TABLE_SIZE``      every frame
            (2^13) entries, indexed by the normal code (the C
            reference's mode: its ``LOOKUP_SIZE``, 7,938)
depth_cue   the depth-cueing factors, a 4-byte float per sample     no
            index ``k`` (0 ... kmax): the C program's
            ``depth_cueing`` table (view.c)
image       the output image, 1 byte per pixel (3 for coloured       per ray
            scenes), flat ``y w + x``
pixel_state the adaptive protocol's per-pixel states, 1 byte each    adaptive
queues      65 task-queue words (one per processor and a count),     per access
            each on its own 64-byte line, with their locks
========== ====================================================== ============

Per ray (the trace), the reads of the C program's ``Trace_Ray`` (raytrace.c) in its order
(:func:`_c_addresses`): the pyramid (octree) nodes of the boxes its walk visits, from level
``PYR_HIGHEST_LEVEL`` (5) down to ``PYR_LOWEST_LEVEL`` (2), the C reference's defaults
(option.c), popping up a level whenever the parent box changes; in an occupied level-2 box
the level-0 bit of every sample position; then, if that bit is set (the position is
interpolated: the same positions as the kernel's samples), per trilinear corner (in the
kernel's corner order) its opacity byte, its normal code (2 bytes: one read at the
code's first byte) and the shading-table entry that code indexes: 24 reads; then the
depth-cueing factor of the sample's index ``k`` (the C program's ``Trace_Ray`` multiplies
the sample's colour by ``depth_cueing[outz]``): 25 reads per interpolated sample
(``READS_PER_SAMPLE``).  When the ray ends, if it interpolated any sample, a read of its
pixel (``Trace_Ray`` composites the ray over the pixel's old value, ``*pixel_address``,
before it stores the result), and then its pixel write (dashsim adds the write from
``acc_write``).  Rays that miss the box have no reads; rays whose tile sees no occupied
block (the kernel skips them) still walk the pyramid, as the C program has no block
projection; rays that interpolated nothing have no pixel read (the C program
returns before compositing when the ray's opacity is 0); dashsim still charges every ray
its pixel write (buffered: it never stalls).

With the octree off (``RenderOptions(octree=False)``) every position the kernel reaches is
a sample and there are no octree reads.  The trace's octree reads are therefore not the
kernel's ``cells_visited`` (its descents from the top at every leap), which the record
keeps as counts.

The replay (:func:`replay`) runs the kernel's own geometry in NumPy, with its float32
arithmetic as XLA compiles it on the CPU (``a * b + c`` contracted into one fused
multiply-add: the ray starts, the sample positions and the block projection's dot
products; :mod:`volren.replay`), the same clamp, corner cell,
empty-cube leaps with ``LEAP_EPS``, and the per-tile sample range of the projected
occupied blocks.  Opacity is not replayed: a ray the kernel stopped early (its per-pixel
``stopped early`` counter) stops after its counted number of samples; any other ray
marches to the end of its range.  The replay's own per-ray sample, visit and leap counts
are returned with the trace so they can be compared with the kernel's counters
(:meth:`AccessTrace.mismatches`).

Record (:meth:`AccessTrace.arrays`, keys prefixed ``acc_``, stored in the same ``.npz`` as
the frame's TileWork or AdaptiveTrace): ``acc_addresses`` uint32 (N,) all reads, ray after
ray; ``acc_offsets`` int64 (R + 1,) ray r's reads are ``addresses[offsets[r]:offsets[r+1]]``;
``acc_pixel`` int32 (R,) the ray's pixel ``y * width + x``; ``acc_write`` uint32 (R,) the
byte its pixel write goes to; ``acc_samples``, ``acc_cells_visited``, ``acc_cells_skipped``
int32 (R,) the replay's counts; the layout as ``acc_layout_name`` (str), ``acc_layout_base``,
``acc_layout_bytes`` int64, ``acc_layout_writable`` bool, ``acc_align``, ``acc_octree_levels``
int64 (levels,) byte offsets of the octree levels, ``acc_width``, ``acc_height``.  Rays are
in tile order: tiles in scan-line order, a tile's pixels row by row (the order of a
processor tracing one tile); a reader must not rely on more than ``acc_pixel``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dashsim.accesses import Layout  # the record's layout table: the contract's, written once there
from dashsim.schema import ACCESS_KEYS

from .errors import RecordError
from .kernels.exact import madd
from .kernels.march import sample_positions
from .kernels.sampling import corner_cell, corner_offsets
from .kernels.types import PIXEL_COUNTERS, RAYS_EARLY, SAMPLES
from .replay import kernel_rays, replay, tile_order

__all__ = ["Layout", "AccessTrace", "layout", "replay", "trace_frame", "KEYS"]

PAGE = 4096
QUEUE_WORDS = 65  # 64 processors' queues and the count of queues still in use
QUEUE_PAD = 64  # bytes per queue word: one line each, also with the SGI's 64-byte lines
READS_PER_SAMPLE = 25  # 8 corners x (opacity, normal code, shade) + the depth-cueing factor
CORNER_READS = 24
DEPTH_CUE_BYTES = 4  # a C float per entry
KEYS = ACCESS_KEYS  # the trace's keys: the record contract, written once in dashsim.schema


def pyramid_shapes(shape) -> list[tuple[int, ...]]:
    """The C program's pyramid levels for a working volume of ``shape`` (mx, my, mz).

    SPLASH volrend's ``Compute_Octree`` (octree.c): level 0 has the opacity map's own shape
    (one bit per voxel; volren's octree has one per cell, ``shape - 1``), level l+1 halves
    each axis longer than 1, rounding up, and there are ``n`` levels for the smallest ``n``
    with ``2^(n-1) >= max(shape)``.  A node's children are ``2 c .. 2 c + 1`` per axis, as in
    volren's octree, so the level-L node of cell ``c`` is ``c >> L`` in both."""
    dims = tuple(int(s) for s in shape)
    n = 1
    while (1 << (n - 1)) < max(dims):
        n += 1
    out = [dims]
    for _ in range(1, n):
        out.append(tuple((s + 1) >> 1 if s > 1 else s for s in out[-1]))
    return out


def layout(scene, width: int, height: int, align: int = PAGE, depth: int = 1) -> Layout:
    """The paper's arrays for ``scene``, a ``width x height`` image and ``depth`` sample
    indices per ray (kmax + 1: the depth-cueing table's entries); see the module docstring."""
    mx, my, mz = scene.shape
    nvox = mx * my * mz
    data_shape = scene.volume.shape if scene.volume is not None else (mx + 2, my + 2, mz + 2)
    level_bytes = [(int(np.prod(sh)) + 7) // 8 for sh in pyramid_shapes(scene.shape)]
    level_off = np.concatenate([[0], np.cumsum(level_bytes)[:-1]]).astype(np.int64)
    pix_bytes = 3 if scene.coloured else 1
    sizes = [
        ("data", int(np.prod(data_shape)), False),
        ("opacity", nvox, False),
        ("normal", 2 * nvox, False),
        ("octree", int(sum(level_bytes)), False),
        ("shading", scene.rules.table_entries, True),
        ("depth_cue", DEPTH_CUE_BYTES * max(1, int(depth)), False),
        ("image", pix_bytes * width * height, True),
        ("pixel_state", width * height, True),
        ("queues", QUEUE_WORDS * QUEUE_PAD, True),
    ]
    base, at = [], 0
    for _, n, _ in sizes:
        base.append(at)
        at += -(-n // align) * align
    if at >= 2**32:
        raise RecordError(f"the layout needs {at} bytes: addresses are stored as uint32")
    return Layout(
        tuple(s[0] for s in sizes),
        np.array(base, np.int64),
        np.array([s[1] for s in sizes], np.int64),
        np.array([s[2] for s in sizes], bool),
        int(align),
        octree_levels=level_off,
    )


@dataclass(frozen=True, eq=False)
class AccessTrace:
    """The reads of a frame's rays (CSR) and its layout; see the module docstring."""

    layout: Layout
    addresses: np.ndarray  # uint32 (N,)
    offsets: np.ndarray  # int64 (R + 1,)
    pixel: np.ndarray  # int32 (R,)
    write: np.ndarray  # uint32 (R,)
    samples: np.ndarray  # int32 (R,) the replay's counts
    cells_visited: np.ndarray
    cells_skipped: np.ndarray
    width: int  # the image's sides
    height: int

    @property
    def rays(self) -> int:
        return len(self.pixel)

    def reads(self, r: int) -> np.ndarray:
        return self.addresses[self.offsets[r] : self.offsets[r + 1]]

    def arrays(self) -> dict:
        """The record's ``acc_*`` arrays (see the module docstring)."""
        L = self.layout
        return dict(
            acc_addresses=self.addresses,
            acc_offsets=self.offsets,
            acc_pixel=self.pixel,
            acc_write=self.write,
            acc_samples=self.samples,
            acc_cells_visited=self.cells_visited,
            acc_cells_skipped=self.cells_skipped,
            acc_layout_name=np.array(L.names),
            acc_layout_base=L.base,
            acc_layout_bytes=L.nbytes,
            acc_layout_writable=L.writable,
            acc_align=np.int64(L.align),
            acc_octree_levels=L.octree_levels,
            acc_width=np.int64(self.width),
            acc_height=np.int64(self.height),
        )

    def mismatches(self, counters: np.ndarray) -> dict:
        """Rays whose replayed counts differ from the kernel's per-pixel ``counters``
        (h, w, 4) int (samples, cells visited, cells skipped, stopped early)."""
        c = np.asarray(counters).reshape(-1, counters.shape[-1])[self.pixel]
        names = PIXEL_COUNTERS[:RAYS_EARLY]  # (samples, cells visited, cells skipped)
        differ = {k: getattr(self, k) != c[:, i] for i, k in enumerate(names)}
        out = {k: int(d.sum()) for k, d in differ.items()}
        out["rays"] = self.rays
        out["any"] = int(np.logical_or.reduce(list(differ.values())).sum())
        return out


def _normal_codes(scene) -> np.ndarray:
    """int64 (voxels,): each voxel's 13-bit normal code, flat (x fastest): the index of its
    shading-table entry."""
    codes = np.ascontiguousarray(np.asarray(scene.classified.normal_code).transpose(2, 1, 0)).reshape(-1)
    return codes.astype(np.int64) & 8191


def _addresses(scene, lay: Layout, ev: dict, chunk: int = 1 << 20) -> tuple[np.ndarray, np.ndarray]:
    """Expand the events of a replay without the octree (every position a sample) into byte
    addresses (uint32) and per-ray offsets (see module docstring)."""
    if ev["octree"]:
        raise ValueError("_addresses expands octree-free replays; the octree's reads are _c_addresses'")
    mx, my, _ = scene.shape
    R = len(ev["pixels"])
    sample = ev["level"] < 0
    n_ev = READS_PER_SAMPLE * sample.astype(np.int64)
    per_ray = np.bincount(ev["ray"], weights=n_ev, minlength=R).astype(np.int64)
    offsets = np.concatenate([[0], np.cumsum(per_ray)]).astype(np.int64)
    out = np.empty(int(offsets[-1]), np.uint32)
    codes = _normal_codes(scene)
    opc, nrm, shd = lay.base_of("opacity"), lay.base_of("normal"), lay.base_of("shading")
    dcue = lay.base_of("depth_cue")
    kk = ev["k"].astype(np.int64)
    coff = corner_offsets(mx, my).astype(np.int64)
    ev_start = np.concatenate([[0], np.cumsum(n_ev)]).astype(np.int64)
    cell = ev["cell"].astype(np.int64)
    for e0 in range(0, len(n_ev), chunk):
        e1 = min(len(n_ev), e0 + chunk)
        ne = n_ev[e0:e1]
        e = np.repeat(np.arange(e0, e1), ne)  # event of each address slot
        r = np.arange(len(e)) - np.repeat(ev_start[e0:e1] - ev_start[e0], ne)  # slot within the event
        cue = r == CORNER_READS  # the last read of a sample: its depth-cueing factor
        corner, which = np.minimum(r, CORNER_READS - 1) // 3, r % 3
        vox = (cell[e, 2] * my + cell[e, 1]) * mx + cell[e, 0] + coff[corner]
        out[ev_start[e0] : ev_start[e1]] = np.where(
            cue,
            dcue + DEPTH_CUE_BYTES * kk[e],
            np.where(which == 0, opc + vox, np.where(which == 1, nrm + 2 * vox, shd + codes[vox])),
        )
    # Trace_Ray's compositing over the old pixel: a ray that interpolated a sample reads its
    # pixel last (rays with none return before it)
    comp = np.asarray(ev["samples"]) > 0
    if comp.any():
        bpp = 3 if scene.coloured else 1
        pix = np.asarray(ev["pixels"], np.int64)[comp]
        out = np.insert(out, offsets[1:][comp], (lay.base_of("image") + bpp * pix).astype(np.uint32))
        offsets = offsets + np.concatenate([[0], np.cumsum(comp)]).astype(np.int64)
    return out, offsets


# -- the C program's pyramid traversal ---------------------------------------------------------
PYR_HIGHEST_LEVEL = 5  # option.c: pyr_highest_level, the level a ray's descent starts at
PYR_LOWEST_LEVEL = 2  # option.c: pyr_lowest_level, the box size whose positions are all examined


def _c_addresses(scene, camera, options, lay: Layout, pixels, early) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The reads of the C program's ``Trace_Ray`` for the rays of ``pixels``, in its order.

    The octree is read as the C program walks its pyramid: starting at the box clip's first
    sample, at level ``min(PYR_HIGHEST_LEVEL, top)``, it reads the node of the current box;
    an occupied node above ``PYR_LOWEST_LEVEL`` is descended (one read per level), an empty
    one is skipped whole; when the ray leaves a box it pops up one level for each level whose
    parent changes (capped at the starting level) and reads the new box's node.  In an
    occupied box of the lowest level every sample position reads its level-0 bit
    (``PYR(0, ...)``) and, when set, interpolates (the 25 reads of the module docstring).
    Boxes are entered at the ray's integer sample positions (a box the ray crosses between
    two samples is not read: the C program reads it, at the box boundary it computes in
    floats).  A ray stops after its last sample (the kernel's ``stopped early`` count) or
    at the end of the box clip; one that interpolated a sample then reads its pixel.

    Rays the kernel skips (their tile sees no occupied block) are walked too: the C program
    has no block projection.  Returns ``(addresses uint32, offsets int64 (R + 1,),
    samples int64 (R,))``; the samples are the positions with a set level-0 bit, the same as
    the kernel's (the caller checks them).
    """
    from dataclasses import replace

    f32 = np.float32
    cam = options.camera_for(camera)
    pixels = np.asarray(pixels, np.int64)
    R = len(pixels)
    start, d, k0, k1, _ = kernel_rays(scene, cam, replace(options, skip_tiles=False), int(options.tile))
    start, d, k0, k1 = start[pixels], d[pixels], k0[pixels].astype(np.int64), k1[pixels].astype(np.int64)
    flag, lim = np.asarray(early[0], bool), np.asarray(early[1], np.int64)
    step = f32(cam.step)
    mx, my, _ = scene.shape
    clamp = scene.rules.limit(scene.shape)
    tree = scene.octree
    top = tree.top
    l_top = min(PYR_HIGHEST_LEVEL, top)
    l_low = min(PYR_LOWEST_LEVEL, l_top)
    bits = [np.ascontiguousarray(np.asarray(lv).transpose(2, 1, 0)).reshape(-1) for lv in tree.levels]
    shapes = [np.array(lv.shape, np.int64) for lv in tree.levels]  # volren's octree: the walk's bits
    c_shapes = [np.array(sh, np.int64) for sh in pyramid_shapes(scene.shape)]  # the C pyramid: its addresses
    assert lay.octree_levels is not None  # (layout() always gives the octree's levels)
    oct_base = lay.base_of("octree") + lay.octree_levels
    codes = _normal_codes(scene)
    opc, nrm, shd, dcue = (lay.base_of(a) for a in ("opacity", "normal", "shading", "depth_cue"))
    coff = corner_offsets(mx, my).astype(np.int64)

    def node(c, lev, shapes=shapes):  # linear index of the level-lev node holding cells c (n, 3)
        sh = shapes[lev]
        return ((c[:, 2] >> lev) * sh[1] + (c[:, 1] >> lev)) * sh[0] + (c[:, 0] >> lev)

    def per_level(lev, fn, out):
        for lv in np.unique(lev):
            m = lev == lv
            out[m] = fn(m, int(lv))
        return out

    ev_r, ev_a = [], []

    def read(rays, c, lev):  # one pyramid read per ray; returns the bits
        a = np.empty(len(rays), np.int64)
        occ = np.empty(len(rays), bool)
        for lv in np.unique(lev):
            m = lev == lv
            a[m] = oct_base[lv] + (node(c[m], int(lv), c_shapes) >> 3)
            occ[m] = bits[lv][node(c[m], int(lv))]
        ev_r.append(rays)
        ev_a.append(a)
        return occ

    level = np.full(R, l_top, np.int64)
    box = np.full(R, -1, np.int64)  # the current box's node at the ray's level
    in_span = np.zeros(R, bool)  # the current box is occupied at the lowest level
    prev = np.zeros((R, 3), np.int64)
    ns = np.zeros(R, np.int64)
    k = k0.copy()
    first = np.ones(R, bool)
    idx = np.flatnonzero(k0 <= k1)
    while len(idx):
        _, pos = sample_positions(
            k[idx], [start[idx, ax] for ax in range(3)], [d[idx, ax] for ax in range(3)], step, madd
        )
        c = np.stack(corner_cell(pos, clamp, scene.shape, np)[1], axis=1).astype(np.int64)
        lev = level[idx]
        new = first[idx] | per_level(
            lev, lambda m, lv, c=c, idx=idx: node(c[m], lv) != box[idx[m]], np.zeros(len(idx), bool)
        )
        pop = new & ~first[idx]
        while True:  # pop up while the parent of the next box differs
            m = pop & (lev < l_top)
            if not m.any():
                break
            diff = np.zeros(len(idx), bool)
            diff[m] = per_level(
                lev[m],
                lambda mm, lv, c=c, m=m, idx=idx: node(c[m][mm], lv + 1) != node(prev[idx[m]][mm], lv + 1),
                np.zeros(int(m.sum()), bool),
            )
            lev = lev + diff
            pop = diff
        span = in_span[idx].copy()
        todo = new.copy()
        while todo.any():  # read the new box's node; descend while occupied above the lowest level
            t = np.flatnonzero(todo)
            occ = read(idx[t], c[t], lev[t])
            down = occ & (lev[t] > l_low)
            lev[t[down]] -= 1
            span[t[~down]] = occ[~down]
            todo[t[~down]] = False
        box[idx] = np.where(
            new, per_level(lev, lambda m, lv, c=c: node(c[m], lv), np.zeros(len(idx), np.int64)), box[idx]
        )
        level[idx], in_span[idx], first[idx], prev[idx] = lev, span, False, c
        stop = np.zeros(len(idx), bool)
        s = np.flatnonzero(span)
        if len(s):
            occ0 = read(idx[s], c[s], np.zeros(len(s), np.int64))
            hit = s[occ0]
            if len(hit):  # a sample: 8 x (opacity, normal code, shade), then its depth-cueing factor
                rr = idx[hit]
                v8 = ((c[hit, 2] * my + c[hit, 1]) * mx + c[hit, 0])[:, None] + coff[None]
                a = np.empty((len(hit), READS_PER_SAMPLE), np.int64)
                a[:, 0:CORNER_READS:3] = opc + v8
                a[:, 1:CORNER_READS:3] = nrm + 2 * v8
                a[:, 2:CORNER_READS:3] = shd + codes[v8]
                a[:, CORNER_READS] = dcue + DEPTH_CUE_BYTES * k[rr]
                ev_r.append(np.repeat(rr, READS_PER_SAMPLE))
                ev_a.append(a.reshape(-1))
                ns[rr] += 1
                stop[hit] = flag[rr] & (ns[rr] >= lim[rr])
        k[idx] += 1
        idx = idx[~(stop | (k[idx] > k1[idx]))]
    comp = np.flatnonzero(ns > 0)  # Trace_Ray composites over the old pixel, then stores it
    bpp = 3 if scene.coloured else 1
    ev_r.append(comp)
    ev_a.append(lay.base_of("image") + bpp * pixels[comp])
    r = np.concatenate(ev_r)
    a = np.concatenate(ev_a)
    order = np.argsort(r, kind="stable")  # per ray, in the order made
    offsets = np.concatenate([[0], np.cumsum(np.bincount(r, minlength=R))]).astype(np.int64)
    return a[order].astype(np.uint32), offsets, ns


def trace_frame(scene, camera, options=None, pixel_mask=None, counters=None, check: bool = True) -> AccessTrace:
    """The access trace of one frame's rays (see the module docstring).

    ``pixel_mask`` bool (h, w): the pixels the frame traced (an adaptive frame's
    ``trace.traced``; default: all).  ``counters`` (h, w, 4) int: the kernel's per-pixel
    counters for those rays; when not given they are measured with one kernel call
    (:func:`volren.rendering.trace_pixels`).  ``check``: raise ``RuntimeError`` unless the
    replay's sample, visit and leap counts equal the counters on every ray.
    """
    from .rendering import RenderOptions, trace_pixels

    options = options or RenderOptions()
    w, h = camera.width, camera.height
    if counters is None:
        counters = trace_pixels(scene, camera, options, pixel_mask)["counters"]
    counters = np.asarray(counters).reshape(h * w, -1)
    pixels = tile_order(w, h, int(options.tile))
    if pixel_mask is not None:
        pixels = pixels[np.asarray(pixel_mask, bool).reshape(-1)[pixels]]
    c = counters[pixels]
    early = (c[:, RAYS_EARLY] > 0, c[:, SAMPLES])
    ev = replay(scene, camera, options, pixels, early=early)
    lay = layout(scene, w, h, depth=options.camera_for(camera).kmax + 1)
    if options.octree:  # the C program's pyramid walk (its reads differ from the kernel's leaps)
        addr, offsets, ns = _c_addresses(scene, camera, options, lay, pixels, early=early)
        if check and not np.array_equal(ns, ev["samples"]):
            bad = int((ns != ev["samples"]).sum())
            raise RuntimeError(
                f"the C program's pyramid walk interpolates other samples than the kernel on {bad} of {len(ns)} rays"
            )
    else:  # no octree: every position is a sample (the C program has no such mode)
        addr, offsets = _addresses(scene, lay, ev)
    bpp = 3 if scene.coloured else 1
    tr = AccessTrace(
        lay,
        addr,
        offsets,
        pixels.astype(np.int32),
        (lay.base_of("image") + bpp * pixels).astype(np.uint32),
        ev["samples"],
        ev["cells_visited"],
        ev["cells_skipped"],
        w,
        h,
    )
    if check:
        diff = tr.mismatches(counters.reshape(h, w, -1))
        if diff["any"]:
            raise RuntimeError(
                f"the access replay differs from the kernel's counters on {diff['any']} of {diff['rays']} rays ({diff})"
            )
    return tr


def save_work(path, frame, scene, camera, options=None, accesses: bool = False) -> AccessTrace | None:
    """Write ``frame``'s work record for dashsim: its AdaptiveTrace (adaptive frames) or its
    TileWork, with the access trace's ``acc_*`` arrays when ``accesses`` (atomic).

    Returns the access trace (None without ``accesses``).
    """
    record = frame.trace if frame.trace is not None else frame.work
    tr = None
    if accesses:
        mask = frame.trace.traced if frame.trace is not None else None
        tr = trace_frame(scene, camera, options, pixel_mask=mask, counters=frame.counters)
    record.save(path, extra=tr.arrays() if tr is not None else None)
    return tr
