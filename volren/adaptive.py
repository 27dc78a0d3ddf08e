"""Adaptive image sampling (the paper's section 2): regions and their split rule, the frame.

Regions are ``wmax`` pixels on a side, start at multiples of ``wmax`` (aligned to the
tile grid: ``tile % wmax == 0``), and have their corners ``wmax`` apart, so a region of
side ``b`` spans ``b + 1`` pixels and shares its corner rows and columns with its
neighbours.  Level by level, from ``b = wmax`` down to 1:

1. trace the corners of this level's regions that lie inside the image and have not
   been traced yet (each pixel is traced at most once per frame);
2. a region of side ``b > 1`` whose corners (those inside the image) differ by more than
   the threshold splits into its 4 half-size regions, the next level's.

The colour difference is the largest per-channel ``max - min`` over the corners on the
0-255 scale (``compare=">"`` as in the paper, ``">="`` as in the C reference), or the
largest pairwise CIEDE2000 (``metric="ciede2000"``).  A threshold of 0 traces every
pixel whatever the comparison.  Once tracing is done, untraced pixels are filled by
recursive midpoint interpolation: for a region of side ``b`` at ``(x, y)``, each untraced
point ``(x + j, y + i)``, ``i, j`` in ``{0, b/2, b}``, gets the bilinear blend of the
region's 4 corner values, then each half-size region is filled the same way from the
values just written; a corner past the image edge is replaced by the region's own first
row or column.  On an unsplit region this is exactly bilinear interpolation of its 4
corners.  In C-reference mode values are 8-bit and blends are truncated to integers
(docs/c-reference.md, "Adaptive sampling").

Which pixels get traced depends only on traced values, never on the order of regions,
tiles or processors, so the image is deterministic.  :func:`render_adaptive` runs it as one
ray queue per device in one kernel call (:mod:`volren.kernels.adaptive`: a region's
children are queued as soon as its corners are known); :func:`render_adaptive_levels`
drives it level by level from the host, one kernel call per level, and is its reference.
:class:`volren.adaptive_trace.AdaptiveTrace` records what the simulator needs to replay the paper's
parallel protocol; :func:`volren.fill.fill` is the fill.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from . import distributed, kernels
from .adaptive_trace import AdaptiveTrace
from .errors import OptionsError
from .fill import fill, region_corners
from .kernels import executables
from .kernels.adaptive import layout_of as adaptive_layout
from .kernels.adaptive import merge_halo
from .kernels.bands import pixel_levels, region_grid, tile_rows_to_grid
from .kernels.types import CELLS_SKIPPED, CELLS_VISITED, SAMPLES, SUM_TRACED
from .rendering import (
    Frame,
    RenderOptions,
    _check_types,
    check_tile,
    kernel_inputs,
    largest_wmax,
    trace_pixels,
)
from .scene import Scene
from .tile_sums import make_tilework, tilework_from_sums

METRICS = ("maxdiff", "ciede2000")
# The adaptive kernel's pool is the frame's divided by this (at most one slot per tile of a
# device), with packets ADAPTIVE_PACKET times the frame's: fewer, longer-stepping slots (head,
# 2 devices: 512 slots of 4 samples, 0.70-0.87 of the full frame, 1,024 of 2 0.90-1.1).
ADAPTIVE_POOL = 4
ADAPTIVE_PACKET = 2
# ... and one leap-only sub-step more than the frame's (sparse rays leap more a sample; the same
# bits): head 237 -> 214 iterations, 0.80-0.91 of the full kernel (bench/log/2026-12-24-kernel.md).
ADAPTIVE_PRE_LEAPS = 3


@dataclass(frozen=True)
class AdaptiveOptions:
    """``wmax``: region side (a power of 2 dividing the tile size); ``threshold`` on the
    0-255 scale (or in CIEDE2000 units); ``compare``: ``">"`` (paper) or ``">="`` (C).
    ``band_tiles``: tile rows per band of a device in :func:`render_adaptive`'s kernel
    (None: one contiguous band per device; static: each value compiles; the image does not
    depend on it, only the speed)."""

    wmax: int = 4
    threshold: float = 16.0
    compare: str = ">"
    metric: str = "maxdiff"
    band_tiles: int | None = None

    def __post_init__(self):
        _check_types(
            self, ints=("wmax",), numbers=("threshold",), strs=("compare", "metric"), optional_ints=("band_tiles",)
        )
        if self.band_tiles is not None and self.band_tiles < 1:
            raise OptionsError(f"band_tiles must be a positive integer or None, got {self.band_tiles!r}")
        if int(self.wmax) != self.wmax or self.wmax < 1 or (self.wmax & (self.wmax - 1)):
            raise OptionsError(f"wmax must be a power of two >= 1, got {self.wmax!r}")
        if not (np.isfinite(self.threshold) and self.threshold >= 0):
            raise OptionsError(f"threshold must be a non-negative number, got {self.threshold!r}")
        if self.compare not in (">", ">="):
            raise OptionsError(f"compare must be '>' or '>=', got {self.compare!r}")
        if self.metric not in METRICS:
            raise OptionsError(f"metric must be one of {METRICS}, got {self.metric!r}")


def _difference(vals: np.ndarray, inside: np.ndarray, metric: str) -> np.ndarray:
    """Colour difference of each region's corners: vals (R, 4, 3) on 0-255, inside (R, 4)."""
    if metric == "maxdiff":
        hi = np.where(inside[..., None], vals, -np.inf).max(axis=1)
        lo = np.where(inside[..., None], vals, np.inf).min(axis=1)
        return (hi - lo).max(axis=1)
    from .images import ciede2000

    lin = np.clip(vals / 255.0, 0, 1)
    worst = np.zeros(len(vals))
    for a in range(4):
        for b in range(a + 1, 4):
            d = ciede2000(lin[:, a][None], lin[:, b][None])[0]
            worst = np.maximum(worst, np.where(inside[:, a] & inside[:, b], d, 0.0))
    return worst


def _check(options, adaptive, camera=None):
    """The options, defaults filled in; OptionsError for a wmax that does not divide the
    tile, and (given the camera) for a wmax or tile larger than the image needs: both size
    the kernel's layout (``tile % wmax == 0``: a huge wmax forces a huge tile)."""
    options = options or RenderOptions()
    adaptive = adaptive or AdaptiveOptions()
    if int(options.tile) % int(adaptive.wmax):
        raise OptionsError(
            f"wmax = {adaptive.wmax} must divide the tile size {options.tile} (regions are aligned to tiles)"
        )
    if camera is not None:
        top = largest_wmax(camera)
        if int(adaptive.wmax) > top:
            raise OptionsError(
                f"wmax (--wmax) {adaptive.wmax} is larger than a {camera.width} x {camera.height} "
                f"image needs: the largest useful wmax is {top}"
            )
        check_tile(options, camera, int(adaptive.wmax))
    return options, adaptive


def _splits(diff: np.ndarray, adaptive: AdaptiveOptions) -> np.ndarray:
    if adaptive.threshold <= 0:
        return np.ones(len(diff), bool)
    return diff > adaptive.threshold if adaptive.compare == ">" else diff >= adaptive.threshold


def _children(xy: np.ndarray, split: np.ndarray, first: int, b: int, w: int, h: int):
    """Half-size children of the split regions that start inside the image, in row-major
    order (y, then x), with the index of each one's parent region."""
    half = b // 2
    idx = first + np.flatnonzero(split)
    kids = np.concatenate([xy[split] + np.array([dx, dy]) for dy in (0, half) for dx in (0, half)])
    parent = np.tile(idx, 4)
    keep = (kids[:, 0] < w) & (kids[:, 1] < h)
    kids, parent = kids[keep], parent[keep]
    order = np.lexsort((kids[:, 0], kids[:, 1]))
    return kids[order], parent[order]


class RegionLevel(NamedTuple):
    """One level's examined regions: side ``b``, top-left pixels ``xy`` int (R, 2), ``split``
    bool (R,), ``parent`` int (R,) (the parent's index in the record; -1 at the top level)."""

    b: int
    xy: np.ndarray
    split: np.ndarray
    parent: np.ndarray


class TracedRays(NamedTuple):
    """The frame's traced rays per pixel (npix = width * height, scan-line order): ``rgba``
    float32 (npix, 4) (0-1 colour; zero where untraced), ``counters`` int32 (npix, 4),
    ``hit`` and ``traced`` bool (npix,), ``level_of`` int8 (npix,) (-1 untraced)."""

    rgba: np.ndarray
    counters: np.ndarray
    hit: np.ndarray
    traced: np.ndarray
    level_of: np.ndarray


def _finish(
    scene,
    camera,
    options,
    adaptive,
    rays: TracedRays,
    regions: list[RegionLevel],
    *,
    level_seconds: list,
    kernel_iters: int,
    t0: float,
    work=None,
) -> Frame:
    """Fill the untraced pixels, sum the work per tile and build the frame's record.

    ``rays``: the traced rays (their ``rgba`` is the trace's ``colour`` as it is);
    ``regions``: per level; ``work``: the TileWork if the kernel summed it already.
    """
    rgba, counters, hit, traced, level_of = rays
    w, h, tile, wmax = camera.width, camera.height, int(options.tile), int(adaptive.wmax)
    # a grey scene's three colour channels are equal: fill one of them and the opacity
    chans = [0, 1, 2, 3] if scene.coloured else [0, 3]
    values = rgba.reshape(h, w, 4)[..., chans].astype(np.float64)
    if scene.rules.round8:  # 8-bit values: the blends are truncated on the 0-255 scale
        values *= 255.0
        image = fill(values, traced.reshape(h, w), wmax, truncate=True, inplace=True)
        image /= 255.0
    else:
        image = fill(values, traced.reshape(h, w), wmax, inplace=True)
    rgba8 = image.astype(np.float32)
    if not scene.coloured:  # (converted first: copying float32 channels is the cheaper half)
        rgba8 = rgba8[..., [0, 0, 0, 1]]
    if work is None:
        work = make_tilework(
            tile, counters.reshape(h, w, 4), hit.reshape(h, w), traced.reshape(h, w), ~traced.reshape(h, w)
        )
    region_xy = np.concatenate([r.xy for r in regions]).astype(np.int32)
    tiles_x = -(-w // tile)
    trace = AdaptiveTrace(
        wmax=wmax,
        tile=tile,
        width=w,
        height=h,
        region_size=np.concatenate([np.full(len(r.xy), r.b) for r in regions]).astype(np.int32),
        region_xy=region_xy,
        region_tile=((region_xy[:, 1] // tile) * tiles_x + region_xy[:, 0] // tile).astype(np.int32),
        region_corners=np.concatenate([region_corners(r.xy, r.b, w, h) for r in regions]).astype(np.int64),
        region_split=np.concatenate([r.split for r in regions]).astype(bool),
        region_parent=np.concatenate([r.parent for r in regions]).astype(np.int64),
        traced=traced.reshape(h, w),
        traced_level=level_of.reshape(h, w),
        samples=counters[:, SAMPLES].reshape(h, w),
        cells_visited=counters[:, CELLS_VISITED].reshape(h, w),
        cells_skipped=counters[:, CELLS_SKIPPED].reshape(h, w),
        colour=np.asarray(rgba, np.float32).reshape(h, w, 4),
        threshold=float(adaptive.threshold),
        compare=adaptive.compare,
        metric=adaptive.metric,
        c_reference=scene.rules.c_reference,
        level_seconds=level_seconds,
    )
    stats = work.totals()
    stats.update(
        adaptive=dict(
            wmax=wmax,
            threshold=adaptive.threshold,
            compare=adaptive.compare,
            metric=adaptive.metric,
            levels=len(regions),
        ),
        kernel_iterations=int(kernel_iters),
        slots=options.slots,
        seconds=time.perf_counter() - t0,
        image=[h, w],
    )
    return Frame(
        rgba=rgba8,
        work=work,
        stats=stats,
        rules=scene.rules,
        trace=trace,
        counters=np.asarray(counters).reshape(h, w, -1),
    )


def render_adaptive(
    scene: Scene, camera, options: RenderOptions | None = None, adaptive: AdaptiveOptions | None = None
) -> Frame:
    """Render one frame with adaptive image sampling; ``frame.trace`` holds the record.

    All refinement levels run in one jitted call (:func:`volren.kernels.render_adaptive_frame`:
    one ray queue per device, the split decisions and the children's rays added to it as
    their corners finish); only the merge of the devices' halo rows, the fill and the
    record are built on the host.  The CIEDE2000 metric, which needs colour-science, takes
    :func:`render_adaptive_levels`.
    """
    options, adaptive = _check(options, adaptive, camera)
    if adaptive.metric != "maxdiff":
        return render_adaptive_levels(scene, camera, options, adaptive)
    t0 = time.perf_counter()
    k = kernel_inputs(scene, camera, options, tile_multiple=int(adaptive.wmax))
    camera = k.camera
    rule = kernels.SplitRule(
        threshold=np.float32(adaptive.threshold),
        ge=np.bool_(adaptive.compare == ">="),
        round8=np.bool_(scene.rules.round8),
    )
    wmax = int(adaptive.wmax)
    cfg = adaptive_config(k.cfg, wmax, adaptive.band_tiles)
    out = distributed.to_host(executables.run("adaptive", kernels.render_adaptive_frame, (k.scene, k.view, rule), cfg))
    bd = adaptive_layout(cfg)
    w, h, tile = camera.width, camera.height, int(options.tile)
    traced, rgba, counters, hit, halo_only = merge_halo(bd, out.traced, out.rgba, out.counters, out.hit)
    sums = tile_rows_to_grid(out.tile_sums, bd).astype(np.int64)
    if halo_only.size:  # rays traced only as another band's halo: counted in their own tile
        py, px = np.divmod(halo_only, w)
        add = np.concatenate(
            [counters[halo_only], hit[halo_only, None], np.ones((halo_only.size, 1), np.int32)], axis=1
        )
        np.add.at(sums, (py // tile, px // tile), add)
    work = tilework_from_sums(tile, (h, w), sums, traced=sums[..., SUM_TRACED])
    level_of = np.where(traced, pixel_levels(w, h, wmax), np.int8(-1))
    regions, first, b = [], 0, wmax
    parent_of, prx = None, 0  # flat index of each region of the level above in the record (-1 none), its width
    levels = len(out.regions)
    for lv, (grid, split) in enumerate(zip(out.regions, out.splits)):
        shape = (bd.n_dev, bd.nb) + grid.shape[1:]
        grid = region_grid(np.asarray(grid).reshape(shape), bd, lv)
        rx = grid.shape[1]
        at = np.flatnonzero(grid)  # (flat: several times faster than nonzero on 2-D grids)
        ys, xs = np.divmod(at, rx)
        xy = np.stack([xs, ys], axis=1) * b
        parent = np.full(len(xy), -1) if parent_of is None else parent_of[(ys // 2) * prx + xs // 2]
        if lv + 1 < levels:  # (the last level has no children: no index of it)
            parent_of = np.full(grid.size, -1)
            parent_of[at] = first + np.arange(len(xy))
            prx = rx
        split = region_grid(np.asarray(split).reshape(shape), bd, lv).reshape(-1)[at]
        regions.append(RegionLevel(b, xy, split, parent))
        first += len(xy)
        b //= 2
    iters = int(np.max(out.iterations))
    rays = TracedRays(rgba, counters, hit, traced, level_of)
    return _finish(
        scene, camera, options, adaptive, rays, regions, level_seconds=[], kernel_iters=iters, t0=t0, work=work
    )


def adaptive_config(cfg: kernels.Config, wmax: int, band_tiles: int | None = None) -> kernels.Config:
    """The adaptive kernel's configuration from the frame's: its pool, packets and leap
    sub-steps, regions of side ``wmax``, bands of ``band_tiles`` tile rows (None: one a device)."""
    return dataclasses.replace(
        cfg,
        wmax=int(wmax),
        slots=adaptive_slots(cfg),
        packet=cfg.packet * ADAPTIVE_PACKET,
        pre_leaps=ADAPTIVE_PRE_LEAPS,
        band_tiles=int(band_tiles or 0),
    )


def adaptive_slots(cfg: kernels.Config) -> int:
    """Ray slots per device of the one-queue adaptive kernel: the frame's pool divided by
    :data:`ADAPTIVE_POOL`, and at most one per tile of a device (an iteration costs in
    proportion to its slots, and an adaptive frame traces about a tenth of the rays)."""
    local_tiles = -(-cfg.n_tiles // cfg.n_dev)
    return max(64, min(cfg.slots // ADAPTIVE_POOL, kernels.pool_size(local_tiles)))


def render_adaptive_levels(
    scene: Scene, camera, options: RenderOptions | None = None, adaptive: AdaptiveOptions | None = None
) -> Frame:
    """The same frame driven from the host: one :func:`trace_pixels` call per level.

    The straightforward reference of :func:`render_adaptive` (tests compare the two
    exactly), and the path for the CIEDE2000 metric.
    """
    options, adaptive = _check(options, adaptive, camera)
    wmax = int(adaptive.wmax)
    t0 = time.perf_counter()
    w, h = camera.width, camera.height
    n = w * h
    traced = np.zeros(n, bool)
    level_of = np.full(n, -1, np.int8)
    rgba = np.zeros((n, 4), np.float32)
    counters = np.zeros((n, 4), np.int32)
    hit = np.zeros(n, bool)
    xs, ys = np.meshgrid(np.arange(0, w, wmax), np.arange(0, h, wmax))
    xy = np.stack([xs.ravel(), ys.ravel()], axis=1)
    parent = np.full(len(xy), -1)
    regions, b, level, first = [], wmax, 0, 0
    kernel_iters, level_seconds = 0, []
    while len(xy):
        corners = region_corners(xy, b, w, h)
        want = np.zeros(n, bool)
        want[corners[corners >= 0]] = True
        want &= ~traced
        if want.any():
            tl = time.perf_counter()
            out = trace_pixels(scene, camera, options, want.reshape(h, w))
            level_seconds.append(time.perf_counter() - tl)
            kernel_iters += out["iterations"]
            rgba[want] = out["rgba"].reshape(n, 4)[want]
            counters[want] = out["counters"].reshape(n, 4)[want]
            hit[want] = out["hit"].reshape(n)[want]
            traced |= want
            level_of[want] = level
        if b > 1:
            vals = rgba[np.maximum(corners, 0), :3].astype(np.float64) * 255.0
            if scene.rules.round8:  # the C reference compares its 8-bit pixels
                vals = np.rint(vals)
            split = _splits(_difference(vals, corners >= 0, adaptive.metric), adaptive)
        else:
            split = np.zeros(len(xy), bool)
        regions.append(RegionLevel(b, xy, split, parent))
        if b == 1:
            break
        xy, parent = _children(xy, split, first, b, w, h)
        first += len(regions[-1].xy)
        b, level = b // 2, level + 1
    rays = TracedRays(rgba, counters, hit, traced, level_of)
    return _finish(
        scene, camera, options, adaptive, rays, regions, level_seconds=level_seconds, kernel_iters=kernel_iters, t0=t0
    )
