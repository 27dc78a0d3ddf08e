"""Adaptive image sampling (the paper's section 2), batched per refinement level.

Regions are ``wmax`` pixels on a side, start at multiples of ``wmax`` (aligned to the
tile grid: ``tile % wmax == 0``), and have their corners ``wmax`` apart, so a region of
side ``b`` spans ``b + 1`` pixels and shares its corner rows and columns with its
neighbours.  Level by level, from ``b = wmax`` down to 1:

1. trace the corners of this level's regions that lie inside the image and have not
   been traced yet: **one kernel call per level**, all tiles' rays together in the
   kernel's fixed-shape pool (each pixel is traced at most once per frame);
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
(DESIGN.md 3.1).

Which pixels get traced depends only on traced values, never on the order of regions,
tiles or processors, so the image is deterministic.  :class:`AdaptiveTrace` records what
the simulator needs to replay the paper's parallel protocol.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .render import Frame, RenderOptions, Scene, make_tilework, trace_pixels

METRICS = ("maxdiff", "ciede2000")


@dataclass(frozen=True)
class AdaptiveOptions:
    """``wmax``: region side (a power of 2 dividing the tile size); ``threshold`` on the
    0-255 scale (or in CIEDE2000 units); ``compare``: ``">"`` (paper) or ``">="`` (C)."""

    wmax: int = 4
    threshold: float = 16.0
    compare: str = ">"
    metric: str = "maxdiff"

    def __post_init__(self):
        if int(self.wmax) != self.wmax or self.wmax < 1 or (self.wmax & (self.wmax - 1)):
            raise ValueError(f"wmax must be a power of two >= 1, got {self.wmax!r}")
        if not (np.isfinite(self.threshold) and self.threshold >= 0):
            raise ValueError(f"threshold must be a non-negative number, got {self.threshold!r}")
        if self.compare not in (">", ">="):
            raise ValueError(f"compare must be '>' or '>=', got {self.compare!r}")
        if self.metric not in METRICS:
            raise ValueError(f"metric must be one of {METRICS}, got {self.metric!r}")


@dataclass(frozen=True, eq=False)
class AdaptiveTrace:
    """What an adaptive frame did, as plain NumPy arrays (for the simulator's replay).

    Regions, one row per region examined (every level), in level order:
    ``region_size`` (R,) side b; ``region_xy`` (R, 2) top-left pixel (x, y);
    ``region_tile`` (R,) scan-line tile index of that pixel; ``region_corners`` (R, 4)
    pixel indices ``y * width + x`` of the corners (x, y), (x+b, y), (x, y+b), (x+b, y+b),
    -1 where outside the image; ``region_split`` (R,) bool; ``region_parent`` (R,) index
    of the parent region (-1 at the top level).
    Pixels, (h, w): ``traced`` bool; ``traced_level`` int8 (the level whose kernel call
    traced it, 0 first; -1 untraced); ``samples``, ``cells_visited``, ``cells_skipped``
    int32 (each traced ray's own work); ``colour`` float32 (h, w, 4) of traced pixels.
    The rule: ``threshold``, ``compare``, ``metric``, ``c_reference``.
    """

    wmax: int
    tile: int
    width: int
    height: int
    region_size: np.ndarray
    region_xy: np.ndarray
    region_tile: np.ndarray
    region_corners: np.ndarray
    region_split: np.ndarray
    region_parent: np.ndarray
    traced: np.ndarray
    traced_level: np.ndarray
    samples: np.ndarray
    cells_visited: np.ndarray
    cells_skipped: np.ndarray
    colour: np.ndarray
    threshold: float = 16.0  # the rule that decided the splits
    compare: str = ">"
    metric: str = "maxdiff"
    c_reference: bool = False  # corner values were 8-bit (the C reference's pixels)
    level_seconds: list = field(default_factory=list)

    _ARRAYS = ("region_size", "region_xy", "region_tile", "region_corners", "region_split",
               "region_parent", "traced", "traced_level", "samples", "cells_visited",
               "cells_skipped", "colour")

    def save(self, path: str | Path) -> None:
        """Write an ``.npz`` (atomically: temporary file, then rename)."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(tmp, wmax=self.wmax, tile=self.tile, width=self.width, height=self.height,
                 threshold=self.threshold, compare=self.compare, metric=self.metric,
                 c_reference=self.c_reference, **{k: getattr(self, k) for k in self._ARRAYS})
        tmp.replace(path)

    @classmethod
    def load(cls, path: str | Path) -> "AdaptiveTrace":
        with np.load(path) as z:
            return cls(wmax=int(z["wmax"]), tile=int(z["tile"]), width=int(z["width"]),
                       height=int(z["height"]), threshold=float(z["threshold"]), compare=str(z["compare"]),
                       metric=str(z["metric"]), c_reference=bool(z["c_reference"]),
                       **{k: z[k] for k in cls._ARRAYS})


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


def region_corners(xy: np.ndarray, b: int, width: int, height: int):
    """(R, 4) corner pixel indices of regions at xy (R, 2) of side b; -1 outside the image."""
    x, y = xy[:, 0:1], xy[:, 1:2]
    cx = np.concatenate([x, x + b, x, x + b], axis=1)
    cy = np.concatenate([y, y, y + b, y + b], axis=1)
    inside = (cx < width) & (cy < height)
    return np.where(inside, cy * width + cx, -1)


def fill(values: np.ndarray, traced: np.ndarray, wmax: int, truncate: bool = False) -> np.ndarray:
    """Recursive midpoint interpolation of untraced pixels (see the module docstring).

    ``values`` (h, w, C) float, meaningful where ``traced`` (h, w); returns a filled copy.

    Level by level (region side ``b = wmax ... 2``, half side ``s = b / 2``), the points
    of all regions at once form the grid of pixels at multiples of ``s``: corners at even
    grid indices (known from the level above), edge midpoints (one odd index) get the mean
    of their two corners, centres the mean of four; a corner past the image edge is the
    region's own first row or column.  These are the bilinear blends at (1/2, 0),
    (0, 1/2) and (1/2, 1/2).  Only untraced points are written.
    """
    out = np.array(values, np.float64)
    known = np.array(traced, bool)
    b = wmax
    while b >= 2:
        s = b // 2
        g = out[::s, ::s]  # views: writes go to `out`
        kg = known[::s, ::s]
        gy, gx = kg.shape

        def nb(idx, n):  # the corner after an odd index, or the region's own first one
            return np.where(idx + 1 < n, idx + 1, idx - 1)

        ox, oy = np.arange(1, gx, 2), np.arange(1, gy, 2)
        ex, ey = np.arange(0, gx, 2), np.arange(0, gy, 2)
        blends = []
        if len(ox):  # midpoints of horizontal edges: even row, odd column
            blends.append((np.ix_(ey, ox), 0.5 * (g[np.ix_(ey, ox - 1)] + g[np.ix_(ey, nb(ox, gx))])))
        if len(oy):  # midpoints of vertical edges: odd row, even column
            blends.append((np.ix_(oy, ex), 0.5 * (g[np.ix_(oy - 1, ex)] + g[np.ix_(nb(oy, gy), ex)])))
        if len(ox) and len(oy):  # centres
            y0, y1, x0, x1 = oy - 1, nb(oy, gy), ox - 1, nb(ox, gx)
            blends.append((np.ix_(oy, ox), 0.25 * (g[np.ix_(y0, x0)] + g[np.ix_(y0, x1)]
                                                   + g[np.ix_(y1, x0)] + g[np.ix_(y1, x1)])))
        for idx, v in blends:
            if truncate:  # C's (int) of a non-negative blend of integer values
                v = np.floor(v + 1e-9)
            todo = ~kg[idx]
            g[idx] = np.where(todo[..., None], v, g[idx])
            kg[idx] = True
        b = s
    return out


def render_adaptive(scene: Scene, camera, options: RenderOptions | None = None,
                    adaptive: AdaptiveOptions | None = None) -> Frame:
    """Render one frame with adaptive image sampling; ``frame.trace`` holds the record."""
    options = options or RenderOptions()
    adaptive = adaptive or AdaptiveOptions()
    wmax, tile = int(adaptive.wmax), int(options.tile)
    if tile % wmax:
        raise ValueError(f"wmax = {wmax} must divide the tile size {tile} (regions are aligned to tiles)")
    t0 = time.perf_counter()
    w, h = camera.width, camera.height
    n = w * h
    traced = np.zeros(n, bool)
    level_of = np.full(n, -1, np.int8)
    rgba = np.zeros((n, 4), np.float32)
    counters = np.zeros((n, 4), np.int32)
    hit = np.zeros(n, bool)
    tiles_x = -(-w // tile)

    xs, ys = np.meshgrid(np.arange(0, w, wmax), np.arange(0, h, wmax))
    xy = np.stack([xs.ravel(), ys.ravel()], axis=1)
    parent = np.full(len(xy), -1)
    regs = dict(size=[], xy=[], corners=[], split=[], parent=[])
    b, level, first_region = wmax, 0, 0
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
        inside = corners >= 0
        if b > 1:
            vals = rgba[np.maximum(corners, 0), :3].astype(np.float64) * 255.0
            if scene.c_reference:  # the C reference compares its 8-bit pixels
                vals = np.rint(vals)
            diff = _difference(vals, inside, adaptive.metric)
            if adaptive.threshold <= 0:
                split = np.ones(len(xy), bool)
            elif adaptive.compare == ">":
                split = diff > adaptive.threshold
            else:
                split = diff >= adaptive.threshold
        else:
            split = np.zeros(len(xy), bool)
        regs["size"].append(np.full(len(xy), b))
        regs["xy"].append(xy)
        regs["corners"].append(corners)
        regs["split"].append(split)
        regs["parent"].append(parent)
        idx = first_region + np.flatnonzero(split)
        first_region += len(xy)
        half = b // 2
        kids = [xy[split] + np.array([dx, dy]) for dy in (0, half) for dx in (0, half)]
        xy = np.concatenate(kids) if b > 1 else np.zeros((0, 2), int)
        # drop children that start outside the image (their corners all lie outside)
        keep = (xy[:, 0] < w) & (xy[:, 1] < h)
        parent = np.tile(idx, 4)[keep]
        xy = xy[keep]
        b, level = half, level + 1

    values = rgba.reshape(h, w, 4).astype(np.float64)
    scale = 255.0 if scene.c_reference else 1.0
    filled = fill(values * scale, traced.reshape(h, w), wmax, truncate=scene.c_reference) / scale
    image = filled.astype(np.float32)
    interpolated = ~traced
    work = make_tilework(tile, counters.reshape(h, w, 4), hit.reshape(h, w), traced.reshape(h, w),
                         interpolated.reshape(h, w))
    seconds = time.perf_counter() - t0
    region_xy = np.concatenate(regs["xy"]).astype(np.int32)
    trace = AdaptiveTrace(
        wmax=wmax, tile=tile, width=w, height=h,
        region_size=np.concatenate(regs["size"]).astype(np.int32), region_xy=region_xy,
        region_tile=((region_xy[:, 1] // tile) * tiles_x + region_xy[:, 0] // tile).astype(np.int32),
        region_corners=np.concatenate(regs["corners"]).astype(np.int64),
        region_split=np.concatenate(regs["split"]), region_parent=np.concatenate(regs["parent"]).astype(np.int64),
        traced=traced.reshape(h, w), traced_level=level_of.reshape(h, w),
        samples=counters[:, 0].reshape(h, w), cells_visited=counters[:, 1].reshape(h, w),
        cells_skipped=counters[:, 2].reshape(h, w),
        colour=np.where(traced[:, None], rgba, 0).reshape(h, w, 4).astype(np.float32),
        threshold=float(adaptive.threshold), compare=adaptive.compare, metric=adaptive.metric,
        c_reference=bool(scene.c_reference), level_seconds=level_seconds)
    stats = work.totals()
    stats.update(adaptive=dict(wmax=wmax, threshold=adaptive.threshold, compare=adaptive.compare,
                               metric=adaptive.metric, levels=len(level_seconds)),
                 kernel_iterations=kernel_iters, slots=options.slots, seconds=seconds,
                 image=[h, w])
    return Frame(rgba=image, work=work, stats=stats, c_reference=scene.c_reference, trace=trace)
