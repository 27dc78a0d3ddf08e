"""An adaptive frame to replay: the renderer's ``AdaptiveTrace`` record and its rule.

:class:`AdaptiveWork` is dashsim's own copy of an adaptive frame's record (the renderer's ``AdaptiveTrace``, or the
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

The corner-pixel protocol that replays it across processors is :mod:`dashsim.protocol`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path

import numpy as np

from .accesses import AccessTrace
from .errors import RecordError, RecordTypeError, reading_record
from .schema import (
    DEFAULT_SHADING_ENTRIES,
    MAX_IMAGE_SIDE,
    RULE_KEYS,
    TRACE_KEYS,
    bool_array,
    check_npz,
    int_array,
    scalar,
    scalar_float,
    scalar_int,
    scalar_str,
    tile_grid,
)
from .work import MAX_FRAME_COUNT, FrameWork

COMPARES = (">", ">=")


# -- the rule ----------------------------------------------------------------------------
@dataclass(frozen=True)
class AdaptiveRule:
    """When a region splits; see the module docstring."""

    threshold: float = 16.0
    compare: str = ">"
    c_reference: bool = False  # corner values rounded to integers (the C reference's pixels)

    def __post_init__(self):
        t = scalar_float(self.threshold, "threshold")
        if not isinstance(self.compare, str) or self.compare not in COMPARES:
            raise RecordError(f"compare must be one of {COMPARES}, got {self.compare!r}")
        object.__setattr__(self, "threshold", t)
        object.__setattr__(self, "c_reference", bool(scalar(self.c_reference, "c_reference")))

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
    accesses: object = None  # dashsim.accesses.AccessTrace of the traced rays, if the record has one

    def __post_init__(self):
        wmax = scalar_int(self.wmax, "wmax", 1, MAX_IMAGE_SIDE)
        tile = scalar_int(self.tile, "tile", 1, MAX_IMAGE_SIDE)
        if wmax & (wmax - 1):
            raise RecordError(f"wmax must be a power of two >= 1, got {self.wmax}")
        if tile < 1 or tile % wmax:
            raise RecordError(f"tile {tile} is not a multiple of wmax {wmax}: regions must lie in one tile")
        w = scalar_int(self.width, "width", 1, MAX_IMAGE_SIDE)
        h = scalar_int(self.height, "height", 1, MAX_IMAGE_SIDE)
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731  (frozen dataclass)
        for k, v in _pixel_fields(vars(self), h, w).items():
            set_(k, v)
        for k, v in _region_fields(vars(self), wmax, h, w).items():
            set_(k, v)
        set_("wmax", wmax), set_("tile", tile), set_("width", w), set_("height", h)
        set_("record_tile", scalar_int(self.record_tile or tile, "record_tile", 1, MAX_IMAGE_SIDE))
        set_("shading_entries", scalar_int(self.shading_entries, "shading_entries", 0, MAX_FRAME_COUNT))

    # -- construction ------------------------------------------------------------------
    @classmethod
    def load(
        cls,
        src,
        threshold: float | None = None,
        compare: str | None = None,
        c_reference: bool | None = None,
        *,
        rule: AdaptiveRule | None = None,
        shading_entries: int | None = None,
        tilework=None,
        name: str | None = None,
        verify: bool = True,
    ) -> AdaptiveWork:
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
            check_npz(path)
            with reading_record(path, "AdaptiveTrace"), np.load(path) as z:
                missing = [k for k in TRACE_KEYS if k not in z.files]
                if missing:
                    raise RecordError(f"{path}: not an AdaptiveTrace .npz, missing keys {missing}")
                d = {k: z[k] for k in TRACE_KEYS}
                stored = {k: z[k] for k in RULE_KEYS if k in z.files}
                acc = AccessTrace.from_arrays(z) if "acc_addresses" in z.files else None
            name = path.stem if name is None else name
        else:
            missing = [k for k in TRACE_KEYS if not hasattr(src, k)]
            if missing:
                raise RecordTypeError(f"{type(src).__name__} is not an AdaptiveTrace-like record: no {missing}")
            d = {k: getattr(src, k) for k in TRACE_KEYS}
            stored = {k: getattr(src, k) for k in RULE_KEYS if hasattr(src, k)}
            acc = AccessTrace.load(getattr(src, "accesses", None))
        metric = scalar_str(stored["metric"], "metric") if "metric" in stored else "maxdiff"
        if metric != "maxdiff":
            raise RecordError(f"the trace was decided by {metric}: only the max-difference rule is replayed")
        rule = rule or AdaptiveRule(
            pick(threshold, "threshold", 16.0, lambda v: scalar_float(v, "threshold"), stored),
            pick(compare, "compare", ">", lambda v: scalar_str(v, "compare"), stored),
            pick(c_reference, "c_reference", False, lambda v: bool(scalar(v, "c_reference")), stored),
        )
        fw = None
        if tilework is not None:
            fw = FrameWork.load(tilework)
            if shading_entries is None:
                shading_entries = fw.shading_entries
        # the per-pixel fields are checked before they are masked with the traced set
        h = scalar_int(d["height"], "height", 1, MAX_IMAGE_SIDE)
        w = scalar_int(d["width"], "width", 1, MAX_IMAGE_SIDE)
        d.update(_pixel_fields(d, h, w))
        traced = d["traced"]
        aw = cls(
            wmax=d["wmax"],
            tile=d["tile"],
            width=w,
            height=h,
            rule=rule,
            traced=traced,
            colour=np.where(traced[..., None], np.asarray(d["colour"], np.float32), 0),
            samples=np.where(traced, d["samples"], 0),
            cells_visited=np.where(traced, d["cells_visited"], 0),
            cells_skipped=np.where(traced, d["cells_skipped"], 0),
            region_size=d["region_size"],
            region_xy=d["region_xy"],
            region_split=d["region_split"],
            region_parent=d["region_parent"],
            record_tile=d["tile"],
            shading_entries=DEFAULT_SHADING_ENTRIES if shading_entries is None else shading_entries,
            name=name or "",
            accesses=acc,
        )
        if fw is not None:
            aw._check_tilework(fw)
        if acc is not None:
            acc.check_covers(aw.image_shape, traced=aw.traced, shading_entries=aw.shading_entries)
        if verify:
            aw.verify()
        return aw

    def _check_tilework(self, fw: FrameWork) -> None:
        if fw.image_shape != self.image_shape:
            raise RecordError(f"tilework image {fw.image_shape} != trace image {self.image_shape}")
        mine = self.framework().at_tile(fw.tile) if fw.tile % self.tile == 0 else None
        if mine is None:
            return
        for k in ("rays_traced", "samples"):
            if k in fw.counts and not np.array_equal(fw.count(k), mine.count(k)):
                raise RecordError(f"tilework's {k} per tile differ from the trace's: not the same frame")

    def renamed(self, name: str) -> AdaptiveWork:
        other = replace(self, name=name)
        other.__dict__["_cache"] = {
            k: v for k, v in self._cache.items() if not (isinstance(k, tuple) and k[0] == "framework")
        }
        return other

    def at_tile(self, tile: int | None) -> AdaptiveWork:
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

    @property
    def marched(self) -> np.ndarray:
        """(h, w) bool: traced rays the kernel marched (a sample, an octree visit or a leap);
        the others missed the box or lie in a tile that sees no occupied block, and are
        charged as rays that miss (:class:`dashsim.costs.Costs`)."""
        return self.traced & ((self.samples + self.cells_visited + self.cells_skipped) > 0)

    def _make_framework(self) -> FrameWork:
        t = self.traced.astype(np.int64)
        counts = {
            "rays_cast": np.ones_like(t),
            "rays_traced": t,
            "pixels_interpolated": 1 - t,
            "rays_hit": self.marched.astype(np.int64),
            "samples": self.samples,
            "cells_visited": self.cells_visited,
            "cells_skipped": self.cells_skipped,
        }
        fw = FrameWork.from_pixels(counts, tile=self.tile, shading_entries=self.shading_entries, name=self.name)
        return replace(fw, accesses=self.accesses)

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
            got = np.where(self.traced, costs.ray_cycles(self.samples, self.cells_visited, self.marched), 0)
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
        return SerialReplay(
            np.concatenate(sizes), np.concatenate(xys), np.concatenate(splits), need.reshape(h, w), unknown
        )

    def verify(self) -> SerialReplay:
        """Raise ValueError unless the rule reproduces the record; returns the replay."""
        s = self.serial()
        hint = (
            f"the rule ({self.rule}) does not reproduce this record: give the threshold, "
            "compare ('>' paper, '>=' C reference) and c_reference it was rendered with"
        )
        if s.split_with_unknown:
            raise RecordError(f"{hint} ({s.split_with_unknown} regions need pixels the record did not trace)")
        mine = self.region_key(s.size, s.xy[:, 0], s.xy[:, 1])
        rec = self.region_key(self.region_size, self.region_xy[:, 0], self.region_xy[:, 1])
        if len(np.unique(rec)) != len(rec):
            raise RecordError("the record lists a region twice")
        if len(mine) != len(rec) or not np.array_equal(np.sort(mine), np.sort(rec)):
            raise RecordError(f"{hint} (regions examined: {len(mine)} recomputed, {len(rec)} recorded)")
        order = np.argsort(mine)[np.argsort(np.argsort(rec))]  # recomputed row of each record row
        bad = int((s.split[order] != self.region_split).sum())
        if bad:
            raise RecordError(f"{hint} ({bad} of {len(rec)} split decisions differ)")
        if not np.array_equal(s.traced, self.traced):
            raise RecordError("the record's traced set is not the union of its regions' corners")
        return s

    @property
    def record_index(self) -> dict:
        """Region key -> row of the record."""
        got = self._cache.get("index")
        if got is None:
            keys = self.region_key(self.region_size, self.region_xy[:, 0], self.region_xy[:, 1])
            got = self._cache["index"] = {int(k): i for i, k in enumerate(keys.tolist())}
        return got


def _pixel_fields(d, h: int, w: int) -> dict:
    """The per-pixel fields of ``d`` checked: ``traced`` bool, the counts int64 >= 0 (each
    frame's total bounded as a TileWork's), ``colour`` float32 RGBA, finite where traced."""
    out = {"traced": bool_array(d["traced"], "traced", (h, w))}
    for k in ("samples", "cells_visited", "cells_skipped"):
        a = int_array(d[k], k, (h, w), 0, MAX_FRAME_COUNT)
        if float(a.sum(dtype=np.float64)) > MAX_FRAME_COUNT:
            raise RecordError(f"{k}: more than the simulator's limit of {MAX_FRAME_COUNT} (2^44) in the frame")
        out[k] = a
    colour = np.asarray(d["colour"])
    if colour.dtype.kind not in "biuf" or colour.shape != (h, w, 4):
        raise RecordError(f"colour: {colour.dtype} of shape {colour.shape}, expected numbers of shape {(h, w, 4)}")
    colour = colour.astype(np.float32)
    if not np.isfinite(colour[out["traced"]]).all():
        raise RecordError("colour: a traced pixel's colour is NaN or infinite")
    out["colour"] = colour
    return out


def _region_fields(d, wmax: int, h: int, w: int) -> dict:
    """The record's regions checked: one row each in every region array, sides from 1 to
    ``wmax``, corners in the image, parents -1 or a row."""
    size = int_array(d["region_size"], "region_size", (None,), 1, wmax)
    R = len(size)
    xy = int_array(d["region_xy"], "region_xy", (R, 2), 0)
    if R and (int(xy[:, 0].max()) >= w or int(xy[:, 1].max()) >= h):
        raise RecordError(f"region_xy: a region starts outside the {w} x {h} image")
    return {
        "region_size": size,
        "region_xy": xy,
        "region_split": bool_array(d["region_split"], "region_split", (R,)),
        "region_parent": int_array(d["region_parent"], "region_parent", (R,), -1, R - 1),
    }


def load_work(src, threshold: float | None = None, compare: str | None = None, c_reference: bool | None = None, **kw):
    """A FrameWork (TileWork record) or an AdaptiveWork (AdaptiveTrace record), by content.

    ``.npz`` files with ``region_size`` are adaptive traces; objects with
    ``region_size`` likewise; anything else goes to :meth:`FrameWork.load`.
    """
    if isinstance(src, (FrameWork, AdaptiveWork)):
        return src
    if isinstance(src, (str, Path)):
        path = Path(src)
        if path.exists() and path.suffix == ".npz":
            check_npz(path)
            with reading_record(path, "work record"), np.load(path) as z:
                is_trace = "region_size" in z.files
            if is_trace:
                return AdaptiveWork.load(path, threshold, compare, c_reference, **kw)
        return FrameWork.load(path)
    if hasattr(src, "region_size"):
        return AdaptiveWork.load(src, threshold, compare, c_reference, **kw)
    return FrameWork.load(src)
