"""Adaptive image sampling across processors: the paper's corner-pixel protocol (section 2).

Input: :class:`AdaptiveWork`
----------------------------
dashsim's own copy of an adaptive frame's record (the renderer's ``AdaptiveTrace``, or the
``.npz`` that ``AdaptiveTrace.save`` writes), plus the rule that decided it.  Per pixel
(h, w): ``traced`` (the serial run's traced set), ``colour`` (float32 RGBA, 0-1, of traced
pixels), and each traced ray's own work (``samples``, ``cells_visited``,
``cells_skipped``).  Per region examined: ``region_size``/``region_xy``/``region_split``/
``region_parent`` -- kept **only to verify** the replay: decisions are recomputed from the
corner colours and the :class:`AdaptiveRule`, never copied.

Regions are ``wmax`` pixels on a side, start at multiples of ``wmax`` (so each top-level
region lies in one tile: ``tile % wmax == 0``), and have corners ``(x, y), (x+b, y),
(x, y+b), (x+b, y+b)``, those outside the image left out.  The rule
(:class:`AdaptiveRule`): a region of side ``b > 1`` splits when the colour difference of
its in-image corners -- max over R, G, B of (max - min) of ``colour * 255`` (rounded to
integers with ``c_reference=True``, the C reference's 8-bit pixels) -- exceeds the
threshold (``compare=">"``, the paper) or reaches it (``">="``, the C reference);
threshold 0 always splits; a region of side 1 never splits; its children are the 4
half-size regions that start inside the image.  Only this "maxdiff" metric is replayed
(CIEDE2000 needs colour-science; a record made with it fails verification).

:meth:`AdaptiveWork.load` re-runs the serial algorithm from the colours (level order,
vectorized) and raises ``ValueError`` if the rule does not reproduce the record's regions,
decisions and traced set (wrong threshold, compare or rounding).

The protocol (:class:`CornerProtocol`, the frame's tracer), per processor, in logical time
------------------------------------------------------------------------------------------
Pixel states ``UNTRACED -> IN_PROGRESS -> TRACED``: a pixel is in progress from the cycle a
processor starts its ray until the ray's cycles have elapsed, then traced.  For each
top-level region of a tile, in scan-line order, depth first (children in the order
top-left, top-right, bottom-left, bottom-right):

1. trace, one ray after the other, the corners that are neither traced nor in progress
   (the state is checked when the ray would start, so a corner another processor claimed
   meanwhile is skipped);
2. measure the colour difference of the corners that are traced (those in progress on
   other processors are left out; a region with fewer than 2 known corners measures 0);
3. if the rule says split, recurse into the children (steps 1-4 for each);
4. otherwise, if some corners are in progress elsewhere, append the region to this
   processor's FIFO wait queue (``wait_entries``); else the region is done (no split).
5. Once the scheme finds all task queues empty (``after_queues``; for static schemes:
   the processor's own tiles are done), take regions from the wait queue in order and
6. do steps 2-4 again, but instead of deferring, **busy wait** until every corner is
   traced, then decide with all of them.  Children of a region split here go through
   steps 1-4 and may enter the wait queue again, which is drained until empty.

Why this gives the serial decisions: the difference over a subset of the corners never
exceeds the difference over all of them, so a split decided early (``early_splits``) is
a split serially too; a region that does not split early is decided either with all its
corners (none in progress) or, deferred, after busy waiting for all of them.  Which
regions are examined then follows by induction from the top level, and the traced set is
the union of their corners, each traced once (the state check in step 1).  Side-1
regions decide nothing, so they never wait.  The protocol cannot deadlock: a pixel in
progress belongs to a ray that is running and needs nothing from anyone.

Costs, charged per processor
----------------------------
* a ray: ``rint(ray + sample * samples + cell * cells_visited)`` cycles of its own work
  (:meth:`dashsim.costs.Costs.ray_cycles`, the nonadaptive tile cost applied per ray),
  **busy**; the region tests themselves cost nothing extra (the fit folds them into
  ``ray``);
* a tile's memory stall (``memory.tile_stall``) once, at the end of ``run_tile``;
* busy waiting on a pixel: from the start of the wait until the pixel is traced, plus the
  latency for the spinning processor to see the new value (``Machine.latency`` from its
  cluster to the tracer's: 30 cycles within a cluster, 100 across), **synchronization**;
* reading a corner another processor traced without waiting: a coherence miss, which is
  the memory model's business (zero under :class:`dashsim.memory.NoStall`).

The sequential baseline (:func:`sequential_cycles`) is the same work on one SGI 4D/320
processor: shading table, every traced ray once, every tile's stall, interpolation.

Results (:class:`AdaptiveResult`, ``FrameResult.adaptive``): per processor the wait-queue
entries, busy waits and their cycles, early splits, rays and regions; per pixel which
processor traced it (``pixel_owner``, -1 untraced) and how often (``trace_count``); the
traced pixels' colours (``colour``: rebuild the image with ``volren.adaptive.fill``); the
recomputed decisions in the record's region order; ``shared_corners``: pixels traced by
one processor and used in a region decision (side > 1) of another -- the pixels the
protocol communicates (few under task-queue blocks, many under interleaved and central
schemes, the paper's argument).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path

import numpy as np

from .engine import Event
from .partition import BUSY, STALL, SYNC
from .work import FrameWork, tile_grid

UNTRACED, IN_PROGRESS, TRACED = 0, 1, 2
COMPARES = (">", ">=")
DEFAULT_SHADING_ENTRIES = 7_938  # the 13-bit normal-code table (DESIGN.md 3.1); volren's N_CODES
TRACE_KEYS = ("wmax", "tile", "width", "height", "region_size", "region_xy", "region_split",
              "region_parent", "traced", "samples", "cells_visited", "cells_skipped", "colour")


# -- the rule ----------------------------------------------------------------------------
@dataclass(frozen=True)
class AdaptiveRule:
    """When a region splits; see the module docstring."""

    threshold: float = 16.0
    compare: str = ">"
    c_reference: bool = False  # corner values rounded to integers (the C reference's pixels)

    def __post_init__(self):
        t = float(self.threshold)
        if not (np.isfinite(t) and t >= 0):
            raise ValueError(f"threshold must be a non-negative number, got {self.threshold!r}")
        if self.compare not in COMPARES:
            raise ValueError(f"compare must be one of {COMPARES}, got {self.compare!r}")
        object.__setattr__(self, "threshold", t)
        object.__setattr__(self, "c_reference", bool(self.c_reference))

    def values(self, colour: np.ndarray) -> np.ndarray:
        """(..., 3) float64 on the 0-255 scale from RGBA colour (..., 4) in 0-1."""
        v = np.asarray(colour)[..., :3].astype(np.float64) * 255.0
        return np.rint(v) if self.c_reference else v

    def splits(self, diff):
        """Split decision(s) of a region of side > 1 whose corners differ by ``diff``."""
        if self.threshold <= 0:
            return np.ones(np.shape(diff), bool) if np.ndim(diff) else True
        return diff > self.threshold if self.compare == ">" else diff >= self.threshold

    def __str__(self):
        return f"diff {self.compare} {self.threshold:g}" + (" (8-bit)" if self.c_reference else "")


# -- the replay input ----------------------------------------------------------------------
def _corners(xy: np.ndarray, b: int, width: int, height: int) -> np.ndarray:
    x, y = xy[:, 0:1], xy[:, 1:2]
    cx = np.concatenate([x, x + b, x, x + b], axis=1)
    cy = np.concatenate([y, y, y + b, y + b], axis=1)
    return np.where((cx < width) & (cy < height), cy * width + cx, -1)


@dataclass(frozen=True)
class SerialReplay:
    """The serial algorithm recomputed from colours: regions in level order and decisions."""

    size: np.ndarray  # (R,) side
    xy: np.ndarray  # (R, 2)
    split: np.ndarray  # (R,) bool
    traced: np.ndarray  # (h, w) bool: union of the examined regions' corners
    split_with_unknown: int  # regions with a corner the record did not trace


@dataclass(frozen=True, eq=False)
class AdaptiveWork:
    """An adaptive frame to replay; see the module docstring.  Arrays are NumPy, (h, w)."""

    wmax: int
    tile: int  # scheduling tile (a multiple of wmax); the record's is ``record_tile``
    width: int
    height: int
    rule: AdaptiveRule
    traced: np.ndarray  # (h, w) bool
    colour: np.ndarray  # (h, w, 4) float32
    samples: np.ndarray  # (h, w) int64
    cells_visited: np.ndarray
    cells_skipped: np.ndarray
    region_size: np.ndarray  # (R,) the record's regions: for verification only
    region_xy: np.ndarray  # (R, 2)
    region_split: np.ndarray  # (R,) bool
    region_parent: np.ndarray  # (R,)
    record_tile: int = 0
    shading_entries: int = DEFAULT_SHADING_ENTRIES
    name: str = ""

    def __post_init__(self):
        wmax, tile = int(self.wmax), int(self.tile)
        if wmax < 1 or wmax & (wmax - 1):
            raise ValueError(f"wmax must be a power of two >= 1, got {self.wmax}")
        if tile < 1 or tile % wmax:
            raise ValueError(f"tile {tile} is not a multiple of wmax {wmax}: regions must lie in one tile")
        w, h = int(self.width), int(self.height)
        for k in ("traced", "samples", "cells_visited", "cells_skipped"):
            if np.shape(getattr(self, k)) != (h, w):
                raise ValueError(f"{k}: shape {np.shape(getattr(self, k))}, expected (height, width) = {(h, w)}")
        if np.shape(self.colour) != (h, w, 4):
            raise ValueError(f"colour: shape {np.shape(self.colour)}, expected {(h, w, 4)}")
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731  (frozen dataclass)
        set_("wmax", wmax), set_("tile", tile), set_("width", w), set_("height", h)
        set_("record_tile", int(self.record_tile or tile))
        set_("traced", np.asarray(self.traced, bool))
        set_("colour", np.asarray(self.colour, np.float32))
        for k in ("samples", "cells_visited", "cells_skipped"):
            a = np.asarray(getattr(self, k)).astype(np.int64)
            if a.size and a.min() < 0:
                raise ValueError(f"{k}: counts must be >= 0")
            set_(k, a)
        set_("region_size", np.asarray(self.region_size, np.int64).ravel())
        set_("region_xy", np.asarray(self.region_xy, np.int64).reshape(-1, 2))
        set_("region_split", np.asarray(self.region_split, bool).ravel())
        set_("region_parent", np.asarray(self.region_parent, np.int64).ravel())
        set_("shading_entries", int(self.shading_entries))

    # -- construction ------------------------------------------------------------------
    @classmethod
    def load(cls, src, threshold: float | None = None, compare: str | None = None,
             c_reference: bool | None = None, *,
             rule: AdaptiveRule | None = None, shading_entries: int | None = None, tilework=None,
             name: str | None = None, verify: bool = True) -> "AdaptiveWork":
        """From an ``AdaptiveTrace``-like object or its ``.npz``; an AdaptiveWork is returned as is.

        The rule (``threshold``, ``compare``, ``c_reference``, or ``rule``) is the one the
        frame was rendered with; what is not given comes from the record when it stores its
        rule (volren's traces do), else the paper's defaults (> 16, float colours).  ``tilework`` (a TileWork,
        its ``.npz`` or a FrameWork of the same frame) supplies ``shading_entries`` and is
        cross-checked (rays traced and samples per tile); otherwise ``shading_entries``
        defaults to 7,938.  ``verify`` re-runs the serial rule (:meth:`verify`).
        """
        if isinstance(src, AdaptiveWork):
            return src
        def pick(given, key, default, conv, rec):
            if given is not None:
                return given
            return conv(rec[key]) if key in rec else default

        if isinstance(src, (str, Path)):
            path = Path(src)
            if not path.exists():
                raise FileNotFoundError(f"no adaptive trace at {path}")
            with np.load(path) as z:
                missing = [k for k in TRACE_KEYS if k not in z.files]
                if missing:
                    raise ValueError(f"{path}: not an AdaptiveTrace .npz, missing keys {missing}")
                d = {k: z[k] for k in TRACE_KEYS}
                stored = {k: z[k] for k in ("threshold", "compare", "c_reference", "metric") if k in z.files}
            name = path.stem if name is None else name
        else:
            missing = [k for k in TRACE_KEYS if not hasattr(src, k)]
            if missing:
                raise TypeError(f"{type(src).__name__} is not an AdaptiveTrace-like record: no {missing}")
            d = {k: getattr(src, k) for k in TRACE_KEYS}
            stored = {k: getattr(src, k) for k in ("threshold", "compare", "c_reference", "metric")
                      if hasattr(src, k)}
        if str(stored.get("metric", "maxdiff")) != "maxdiff":
            raise ValueError(f"the trace was decided by {stored['metric']}: only the max-difference "
                             "rule is replayed")
        rule = rule or AdaptiveRule(pick(threshold, "threshold", 16.0, float, stored),
                                    pick(compare, "compare", ">", str, stored),
                                    pick(c_reference, "c_reference", False, bool, stored))
        fw = None
        if tilework is not None:
            fw = FrameWork.load(tilework)
            if shading_entries is None:
                shading_entries = fw.shading_entries
        traced = np.asarray(d["traced"], bool)
        aw = cls(wmax=int(d["wmax"]), tile=int(d["tile"]), width=int(d["width"]), height=int(d["height"]),
                 rule=rule, traced=traced,
                 colour=np.where(traced[..., None], np.asarray(d["colour"], np.float32), 0),
                 samples=np.where(traced, d["samples"], 0), cells_visited=np.where(traced, d["cells_visited"], 0),
                 cells_skipped=np.where(traced, d["cells_skipped"], 0),
                 region_size=d["region_size"], region_xy=d["region_xy"], region_split=d["region_split"],
                 region_parent=d["region_parent"], record_tile=int(d["tile"]),
                 shading_entries=DEFAULT_SHADING_ENTRIES if shading_entries is None else shading_entries,
                 name=name or "")
        if fw is not None:
            aw._check_tilework(fw)
        if verify:
            aw.verify()
        return aw

    def _check_tilework(self, fw: FrameWork) -> None:
        if fw.image_shape != self.image_shape:
            raise ValueError(f"tilework image {fw.image_shape} != trace image {self.image_shape}")
        mine = self.framework().at_tile(fw.tile) if fw.tile % self.tile == 0 else None
        if mine is None:
            return
        for k in ("rays_traced", "samples"):
            if k in fw.counts and not np.array_equal(fw.count(k), mine.count(k)):
                raise ValueError(f"tilework's {k} per tile differ from the trace's: not the same frame")

    def renamed(self, name: str) -> "AdaptiveWork":
        other = replace(self, name=name)
        other.__dict__["_cache"] = {k: v for k, v in self._cache.items()
                                    if not (isinstance(k, tuple) and k[0] == "framework")}
        return other

    def at_tile(self, tile: int | None) -> "AdaptiveWork":
        """The same frame scheduled with ``tile``-pixel tiles (a multiple of ``wmax``)."""
        if tile is None or int(tile) == self.tile:
            return self
        other = replace(self, tile=int(tile))
        other.__dict__["_cache"] = self._cache  # same frame: share what was derived from it
        return other

    # -- shape -------------------------------------------------------------------------
    @property
    def image_shape(self) -> tuple[int, int]:
        return (self.height, self.width)

    @property
    def grid(self) -> tuple[int, int]:
        return tile_grid(self.image_shape, self.tile)

    @property
    def ntiles(self) -> int:
        return self.grid[0] * self.grid[1]

    @property
    def adaptive(self) -> bool:
        return True

    @property
    def rays_traced(self) -> int:
        return int(self.traced.sum())

    @property
    def pixels_interpolated(self) -> int:
        return self.width * self.height - self.rays_traced

    def region_key(self, size, x, y):
        """Integer key of region(s) (side, x, y): ``size * w * h + y * w + x``."""
        return size * (self.width * self.height) + y * self.width + x

    # -- derived inputs (cached: a sweep reuses them) ------------------------------------
    def framework(self) -> FrameWork:
        """Per-tile counts at the scheduling tile (phases, totals, the owner map's grid)."""
        got = self._cache.get(("framework", self.tile))
        if got is None:
            got = self._cache[("framework", self.tile)] = self._make_framework()
        return got

    @cached_property
    def _cache(self) -> dict:
        """Derived inputs that do not depend on the scheduling tile are shared by at_tile copies."""
        return {}

    def _make_framework(self) -> FrameWork:
        t = self.traced.astype(np.int64)
        counts = {"rays_cast": np.ones_like(t), "rays_traced": t, "pixels_interpolated": 1 - t,
                  "samples": self.samples, "cells_visited": self.cells_visited,
                  "cells_skipped": self.cells_skipped}
        return FrameWork.from_pixels(counts, tile=self.tile, shading_entries=self.shading_entries,
                                     name=self.name)

    def tile_regions(self) -> list:
        """Per tile (scan-line order), its top-level regions ``(wmax, x, y)`` in scan-line order."""
        got = self._cache.get(("tiles", self.tile))
        if got is None:
            T, b = self.tile, self.wmax
            tx = self.grid[1]
            got = [[] for _ in range(self.ntiles)]
            for y in range(0, self.height, b):
                for x in range(0, self.width, b):
                    got[(y // T) * tx + x // T].append((b, x, y))
            self._cache[("tiles", self.tile)] = got
        return got

    @property
    def pixel_values(self) -> list:
        """Per pixel (flat y * w + x): its (r, g, b) on the rule's 0-255 scale, None if untraced."""
        got = self._cache.get("values")
        if got is None:
            v = self.rule.values(self.colour).reshape(-1, 3).tolist()
            got = [tuple(c) if t else None for c, t in zip(v, self.traced.ravel().tolist())]
            self._cache["values"] = got
        return got

    def ray_cycles(self, costs) -> np.ndarray:
        """(h, w) int64 compute cycles of each traced ray (0 where untraced)."""
        got = self._cache.get(("rays", costs))
        if got is None:
            got = np.where(self.traced, costs.ray_cycles(self.samples, self.cells_visited), 0)
            self._cache[("rays", costs)] = got
        return got

    # -- the serial algorithm, recomputed ---------------------------------------------------
    def serial(self) -> SerialReplay:
        """Regions and decisions of the serial algorithm, from the colours and the rule."""
        w, h, b = self.width, self.height, self.wmax
        n = w * h
        vals = self.rule.values(self.colour).reshape(n, 3)
        known = self.traced.ravel()
        need = np.zeros(n, bool)
        xs, ys = np.meshgrid(np.arange(0, w, b), np.arange(0, h, b))
        xy = np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.int64)
        sizes, xys, splits, unknown = [], [], [], 0
        while len(xy):
            corners = _corners(xy, b, w, h)
            inside = corners >= 0
            need[corners[inside]] = True
            unknown += int((inside & ~known[np.maximum(corners, 0)]).any(axis=1).sum())
            if b > 1:
                v = vals[np.maximum(corners, 0)]
                hi = np.where(inside[..., None], v, -np.inf).max(axis=1)
                lo = np.where(inside[..., None], v, np.inf).min(axis=1)
                split = np.asarray(self.rule.splits((hi - lo).max(axis=1)), bool)
            else:
                split = np.zeros(len(xy), bool)
            sizes.append(np.full(len(xy), b))
            xys.append(xy)
            splits.append(split)
            half = b // 2
            if b == 1:
                break
            kids = np.concatenate([xy[split] + np.array([dx, dy]) for dy in (0, half) for dx in (0, half)])
            xy = kids[(kids[:, 0] < w) & (kids[:, 1] < h)]
            b = half
        return SerialReplay(np.concatenate(sizes), np.concatenate(xys), np.concatenate(splits),
                            need.reshape(h, w), unknown)

    def verify(self) -> SerialReplay:
        """Raise ValueError unless the rule reproduces the record; returns the replay."""
        s = self.serial()
        hint = (f"the rule ({self.rule}) does not reproduce this record: give the threshold, "
                "compare ('>' paper, '>=' C reference) and c_reference it was rendered with")
        if s.split_with_unknown:
            raise ValueError(f"{hint} ({s.split_with_unknown} regions need pixels the record did not trace)")
        mine = self.region_key(s.size, s.xy[:, 0], s.xy[:, 1])
        rec = self.region_key(self.region_size, self.region_xy[:, 0], self.region_xy[:, 1])
        if len(np.unique(rec)) != len(rec):
            raise ValueError("the record lists a region twice")
        if len(mine) != len(rec) or not np.array_equal(np.sort(mine), np.sort(rec)):
            raise ValueError(f"{hint} (regions examined: {len(mine)} recomputed, {len(rec)} recorded)")
        order = np.argsort(mine)[np.argsort(np.argsort(rec))]  # recomputed row of each record row
        bad = int((s.split[order] != self.region_split).sum())
        if bad:
            raise ValueError(f"{hint} ({bad} of {len(rec)} split decisions differ)")
        if not np.array_equal(s.traced, self.traced):
            raise ValueError("the record's traced set is not the union of its regions' corners")
        return s

    @property
    def record_index(self) -> dict:
        """Region key -> row of the record."""
        got = self._cache.get("index")
        if got is None:
            keys = self.region_key(self.region_size, self.region_xy[:, 0], self.region_xy[:, 1])
            got = self._cache["index"] = {int(k): i for i, k in enumerate(keys.tolist())}
        return got


def load_work(src, threshold: float | None = None, compare: str | None = None,
              c_reference: bool | None = None, **kw):
    """A FrameWork (TileWork record) or an AdaptiveWork (AdaptiveTrace record), by content.

    ``.npz`` files with ``region_size`` are adaptive traces; objects with
    ``region_size`` likewise; anything else goes to :meth:`FrameWork.load`.
    """
    if isinstance(src, (FrameWork, AdaptiveWork)):
        return src
    if isinstance(src, (str, Path)):
        path = Path(src)
        if path.exists() and path.suffix == ".npz":
            with np.load(path) as z:
                is_trace = "region_size" in z.files
            if is_trace:
                return AdaptiveWork.load(path, threshold, compare, c_reference, **kw)
        return FrameWork.load(path)
    if hasattr(src, "region_size"):
        return AdaptiveWork.load(src, threshold, compare, c_reference, **kw)
    return FrameWork.load(src)


# -- the protocol -------------------------------------------------------------------------
class CornerProtocol:
    """The frame's tracer in adaptive mode: the six steps (see the module docstring)."""

    adaptive = True  # the frame keeps its trace barrier even with nothing to interpolate

    def __init__(self, frame, work: AdaptiveWork):
        self.frame = frame
        self.work = work
        m = frame.machine
        P = m.P
        w, h = work.width, work.height
        self.w, self.h, self.n = w, h, w * h
        self.state = bytearray(self.n)
        self.tracer_of = [-1] * self.n
        self.count = [0] * self.n
        self.values = work.pixel_values
        self.cycles = work.ray_cycles(frame.costs).ravel().tolist()
        self.tiles = work.tile_regions()
        self.rule = work.rule
        self.always = work.rule.threshold <= 0
        self.gt = work.rule.compare == ">"
        self.thr = work.rule.threshold
        self.waitq = [deque() for _ in range(P)]
        self.wait_entries = [0] * P
        self.busy_waits = [0] * P
        self.busy_wait_cycles = [0] * P
        self.early_splits = [0] * P
        self.rays = [0] * P
        self.regions = [0] * P
        self.decisions = {}  # region key -> (split, processor, deferred)
        self.events = {}  # pixel -> Event, made when a processor first spins on it
        self.lat = [[m.latency(p, c) for c in range(m.clusters)] for p in range(P)]
        self.cluster = [m.cluster_of(p) for p in range(P)]
        tx = work.grid[1]
        T = work.tile
        self.tile_of = lambda x, y: (y // T) * tx + x // T

    # -- geometry ------------------------------------------------------------------------
    def corners(self, b, x, y):
        w, h = self.w, self.h
        x1, y1 = x + b, y + b
        c = [y * w + x]
        if x1 < w:
            c.append(y * w + x1)
        if y1 < h:
            c.append(y1 * w + x)
            if x1 < w:
                c.append(y1 * w + x1)
        return c

    def children(self, b, x, y):
        """The 4 half-size regions that start inside the image, in stack (reversed) order."""
        hb = b // 2
        w, h = self.w, self.h
        out = []
        for cx, cy in ((x + hb, y + hb), (x, y + hb), (x + hb, y), (x, y)):
            if cx < w and cy < h:
                out.append((hb, cx, cy))
        return out

    def _decide(self, cs):
        """(split, corners not yet traced) from the corners traced now."""
        state, V = self.state, self.values
        vals, pending = [], []
        for c in cs:
            if state[c] == TRACED:
                vals.append(V[c])
            else:
                pending.append(c)
        if self.always:
            return True, pending
        if len(vals) < 2:
            d = 0.0
        else:
            r, g, b = zip(*vals)
            d = max(max(r) - min(r), max(g) - min(g), max(b) - min(b))
        return (d > self.thr if self.gt else d >= self.thr), pending

    def _record(self, proc, reg, split, deferred, early):
        b, x, y = reg
        key = b * self.n + y * self.w + x
        if key in self.decisions:
            raise RuntimeError(f"region {reg} examined twice")
        self.decisions[key] = (split, proc.id, deferred)
        self.regions[proc.id] += 1
        if early:
            self.early_splits[proc.id] += 1
        log = self.frame.log
        if log is not None and b > 1:
            log.append((self.frame.env.now, proc.id, "split" if split else "keep", reg))

    # -- pieces of a processor's work -----------------------------------------------------
    def _ray(self, proc, c, tile):
        """Trace pixel c: in progress now, traced when its cycles have elapsed (busy)."""
        p = proc.id
        cyc = self.cycles[c]
        if self.values[c] is None:
            raise RuntimeError(f"pixel ({c % self.w}, {c // self.w}) must be traced but the record "
                               "has no colour for it")
        self.state[c] = IN_PROGRESS
        self.tracer_of[c] = p
        self.count[c] += 1
        env = self.frame.env
        t0 = env.now
        log = self.frame.log
        if log is not None:
            log.append((t0, p, "ray", (c % self.w, c // self.w)))
        yield cyc
        self.state[c] = TRACED
        ev = self.events.pop(c, None)
        if ev is not None:
            ev.succeed()
        proc.busy += cyc
        self.rays[p] += 1
        if proc.segs is not None:
            proc.segs.append((t0, t0 + cyc, BUSY, tile))
        if log is not None:
            log.append((env.now, p, "traced", (c % self.w, c // self.w)))

    def _spin(self, proc, c, tile):
        """Busy wait until pixel c is traced and its value visible here (synchronization)."""
        p = proc.id
        env = self.frame.env
        t0 = env.now
        ev = self.events.get(c)
        if ev is None:
            ev = self.events[c] = Event(env, f"pixel({c % self.w},{c // self.w})")
        log = self.frame.log
        if log is not None:
            log.append((t0, p, "spin", (c % self.w, c // self.w)))
        yield ev
        yield self.lat[p][self.cluster[self.tracer_of[c]]]
        dt = env.now - t0
        proc.sync += dt
        self.busy_waits[p] += 1
        self.busy_wait_cycles[p] += dt
        if proc.segs is not None:
            proc.segs.append((t0, env.now, SYNC, tile))
        if log is not None:
            log.append((env.now, p, "seen", (c % self.w, c // self.w)))

    def _work(self, proc, stack, tile):
        """Steps 1-4 for the regions on ``stack`` (popped from the end), depth first."""
        state = self.state
        while stack:
            reg = stack.pop()
            b, x, y = reg
            cs = self.corners(b, x, y)
            for c in cs:  # step 1 (state checked when each ray would start)
                if state[c] == UNTRACED:
                    yield from self._ray(proc, c, tile)
            if b == 1:
                self._record(proc, reg, False, False, False)
                continue
            split, pending = self._decide(cs)  # step 2
            if split:  # step 3
                self._record(proc, reg, True, False, bool(pending))
                stack.extend(self.children(b, x, y))
            elif pending:  # step 4: defer
                self.waitq[proc.id].append(reg)
                self.wait_entries[proc.id] += 1
                if self.frame.log is not None:
                    self.frame.log.append((self.frame.env.now, proc.id, "defer", reg))
            else:
                self._record(proc, reg, False, False, False)

    # -- the Tracer interface (dashsim.frame) -------------------------------------------------
    def run_tile(self, proc, t):
        f = self.frame
        env = f.env
        t0 = env.now
        log = f.log
        if log is not None:
            log.append((t0, proc.id, "start", t))
        yield from self._work(proc, self.tiles[t][::-1], t)
        s = f.tile_stall(proc.id, t)
        if s:
            t1 = env.now
            yield s
            proc.stall += s
            if proc.segs is not None:
                proc.segs.append((t1, t1 + s, STALL, t))
        if log is not None:
            log.append((env.now, proc.id, "end", t))
        proc.tiles += 1
        f.owner[t] = proc.id
        f.visits[t] += 1
        f.start[t] = t0
        f.end[t] = env.now

    def after_queues(self, proc):
        """Steps 5-6: drain the local wait queue, busy waiting where a decision needs it."""
        wq = self.waitq[proc.id]
        log = self.frame.log
        while wq:
            reg = wq.popleft()
            b, x, y = reg
            tile = self.tile_of(x, y)
            if log is not None:
                log.append((self.frame.env.now, proc.id, "resume", reg))
            cs = self.corners(b, x, y)
            split, pending = self._decide(cs)
            early = split and bool(pending)
            if not split and pending:
                for c in pending:
                    if self.state[c] == UNTRACED:  # nobody would ever trace it: a bug
                        raise RuntimeError(f"region {reg} waits for untraced pixel {c % self.w, c // self.w}")
                    if self.state[c] != TRACED:
                        yield from self._spin(proc, c, tile)
                split, pending = self._decide(cs)
            self._record(proc, reg, split, True, early)
            if split:
                yield from self._work(proc, self.children(b, x, y), tile)

    # -- results -------------------------------------------------------------------------
    def result(self) -> "AdaptiveResult":
        work = self.work
        h, w, n = self.h, self.w, self.n
        owner = np.array(self.tracer_of, np.int64)
        count = np.array(self.count, np.int64)
        traced = owner >= 0
        R = len(work.region_size)
        split = np.zeros(R, bool)
        decider = np.full(R, -1, np.int64)
        deferred = np.zeros(R, bool)
        index = work.record_index
        extra = 0
        shared = np.zeros(n, bool)
        uses = 0
        for key, (sp, p, de) in self.decisions.items():
            row = index.get(key)
            if row is None:
                extra += 1
            else:
                split[row], decider[row], deferred[row] = sp, p, de
            b, rest = divmod(key, n)
            if b > 1:
                y, x = divmod(rest, w)
                for c in self.corners(b, x, y):
                    if self.tracer_of[c] != p:
                        shared[c] = True
                        uses += 1
        problems = []
        if extra:
            problems.append(f"{extra} regions examined that the serial run did not examine")
        if (decider < 0).any():
            problems.append(f"{int((decider < 0).sum())} of the serial run's regions never examined")
        if not np.array_equal(split, work.region_split):
            problems.append(f"{int((split != work.region_split).sum())} decisions differ from the serial run")
        if not np.array_equal(traced.reshape(h, w), work.traced):
            problems.append("traced set differs from the serial run's")
        if count.max(initial=0) > 1:
            problems.append(f"{int((count > 1).sum())} pixels traced more than once")
        colour = np.where(traced.reshape(h, w, 1), work.colour, 0).astype(np.float32)
        arr = lambda v: np.array(v, np.int64)  # noqa: E731
        return AdaptiveResult(
            rule=work.rule, wmax=work.wmax, wait_entries=arr(self.wait_entries),
            busy_waits=arr(self.busy_waits), busy_wait_cycles=arr(self.busy_wait_cycles),
            early_splits=arr(self.early_splits), rays=arr(self.rays), regions=arr(self.regions),
            pixel_owner=owner.reshape(h, w), trace_count=count.reshape(h, w), colour=colour,
            region_split=split, region_decider=decider, region_deferred=deferred,
            shared_corners=int(shared.sum()), shared_uses=uses, problems=problems)


@dataclass(eq=False)
class AdaptiveResult:
    """What the corner-pixel protocol did in one frame; see the module docstring."""

    rule: AdaptiveRule
    wmax: int
    wait_entries: np.ndarray  # (P,) regions put into the wait queue
    busy_waits: np.ndarray  # (P,) pixels busy-waited for
    busy_wait_cycles: np.ndarray  # (P,) cycles spent busy waiting (part of sync)
    early_splits: np.ndarray  # (P,) splits decided with some corner still in progress
    rays: np.ndarray  # (P,) rays traced
    regions: np.ndarray  # (P,) regions decided
    pixel_owner: np.ndarray  # (h, w) processor that traced the pixel; -1 untraced
    trace_count: np.ndarray  # (h, w) times traced (0 or 1)
    colour: np.ndarray  # (h, w, 4) float32 traced pixels' colours, 0 elsewhere
    region_split: np.ndarray  # (R,) recomputed decisions, in the record's region order
    region_decider: np.ndarray  # (R,) processor that decided the region (-1: never examined)
    region_deferred: np.ndarray  # (R,) decided from the wait queue
    shared_corners: int  # pixels traced by one processor, used in a decision of another
    shared_uses: int  # (region, corner) uses of such pixels
    problems: list = field(default_factory=list)  # differences from the serial run (empty: equal)

    @property
    def traced(self) -> np.ndarray:
        """(h, w) bool: pixels the simulated processors traced."""
        return self.pixel_owner >= 0

    @property
    def matches_serial(self) -> bool:
        return not self.problems

    def summary(self) -> dict:
        return {"rays_traced": int(self.rays.sum()), "wait_queue_entries": int(self.wait_entries.sum()),
                "busy_waits": int(self.busy_waits.sum()), "busy_wait_cycles": int(self.busy_wait_cycles.sum()),
                "early_splits": int(self.early_splits.sum()), "shared_corners": self.shared_corners,
                "shared_corner_uses": self.shared_uses, "regions_deferred": int(self.region_deferred.sum()),
                "matches_serial": self.matches_serial, "rule": str(self.rule)}

    def plot_pixel_owners(self, ax=None):
        """Which processor traced each pixel (untraced pixels white)."""
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots(figsize=(5, 5))
        cmap = plt.get_cmap("tab20", 20)
        rgb = np.ones(self.pixel_owner.shape + (4,))
        t = self.traced
        rgb[t] = cmap(self.pixel_owner[t] % 20)
        ax.imshow(rgb, interpolation="nearest")
        ax.set_title("traced pixels by processor")
        return ax


def sequential_cycles(work: AdaptiveWork, costs, memory, machine) -> int:
    """The baseline for an adaptive frame: shading, every traced ray once, stalls, interpolation."""
    fw = work.framework()
    memory.start_frame(machine, fw)
    total = int(round(work.shading_entries * costs.entry))
    total += memory.phase_stall(0, "shade", work.shading_entries)
    total += int(work.ray_cycles(costs).sum())
    total += sum(memory.tile_stall(0, t) for t in range(fw.ntiles))
    npix = work.pixels_interpolated
    if npix:
        total += int(round(npix * costs.pixel)) + memory.phase_stall(0, "interp", npix)
    return total
