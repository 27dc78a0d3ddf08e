"""The simulator's input: per-tile work of one frame, as plain NumPy arrays.

:class:`FrameWork` is dashsim's own copy of the renderer's ``TileWork`` record (the
renderer's ``volren/tilework.py`` defines the counters).  It is built from

* any object with TileWork's attributes (duck typing: ``tile``, ``image_shape``, the six
  counters, ``shading_entries``, optional ``extra`` dict) -- :meth:`FrameWork.from_tilework`;
* the ``.npz`` that ``TileWork.save`` writes (its keys: :mod:`dashsim.schema`) --
  :meth:`FrameWork.load`;
* synthetic data: per-tile cycles (:meth:`FrameWork.from_cycles`), per-pixel counts
  (:meth:`FrameWork.from_pixels`), or a head-like frame (:func:`synthetic_head`).

dashsim never imports volren (which imports jax): the two meet only in this data.

Shapes: every per-tile array is int64 of shape ``grid = (tiles_y, tiles_x)`` with
``grid == (ceil(h / tile), ceil(w / tile))`` for ``image_shape = (h, w)``.  Tiles are in
scan-line order: flat index ``ty * tiles_x + tx``.  ``counts`` holds the counters the cost
model charges (the six TileWork counters, plus any extras such as ``pixels_interpolated``);
``cycles`` holds per-tile cycles charged directly, on top of the cost model (zero for
rendered frames; synthetic scenarios put their tile costs there).  ``accesses`` is the
frame's access trace (:class:`dashsim.accesses.AccessTrace`) when its record has one
(``volren render --work FRAME.npz --accesses``): the memory model's input.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .accesses import AccessTrace
from .errors import OptionsError, RecordError, RecordTypeError, reading_record
from .schema import COUNTERS, MAX_IMAGE_SIDE, OPTIONAL, check_npz, int_array, scalar_int, tile_grid

# synthetic:SIZE frames at most this many pixels a side (the paper's images are at most
# 432; the frame's per-pixel arrays are a few float64 copies of SIZE x SIZE)
MAX_SYNTHETIC_SIZE = 2048


@dataclass(frozen=True, eq=False)
class FrameWork:
    """Per-tile counters of one frame; see the module docstring."""

    tile: int
    image_shape: tuple[int, ...]  # any two sides; __post_init__ stores (height, width) as ints
    counts: dict = field(default_factory=dict)  # name -> (tiles_y, tiles_x) int64
    shading_entries: int = 0
    cycles: np.ndarray | None = None  # (tiles_y, tiles_x) int64, charged directly
    name: str = ""
    accesses: object = None  # dashsim.accesses.AccessTrace of the frame's rays, if the record has one

    def __post_init__(self):
        tile = scalar_int(self.tile, "tile", 1, MAX_IMAGE_SIDE)
        # (height, width), each at most MAX_IMAGE_SIDE: the grid below sizes the frame's arrays
        h, w = (int(v) for v in int_array(self.image_shape, "image_shape", (2,), 1, MAX_IMAGE_SIDE))
        grid = tile_grid((h, w), tile)
        counts = {}
        for k, a in self.counts.items():
            counts[k] = _per_tile(a, grid, k, f" (image_shape {(h, w)} at tile {tile})")
            total = float(counts[k].sum(dtype=np.float64)) if counts[k].size else 0.0
            if total > MAX_FRAME_COUNT:
                raise RecordError(
                    f"{k}: {total:.3g} in the frame exceeds the "
                    f"simulator's limit of {MAX_FRAME_COUNT} (2^44) per counter: the cycle "
                    f"counts would overflow int64"
                )
        cycles = np.zeros(grid, np.int64) if self.cycles is None else _per_tile(self.cycles, grid, "cycles")
        if int(cycles.sum(dtype=np.float64)) > MAX_FRAME_COUNT:
            raise RecordError(f"cycles: more than the simulator's limit of {MAX_FRAME_COUNT} (2^44) in the frame")
        entries = scalar_int(self.shading_entries, "shading_entries", 0, MAX_FRAME_COUNT)
        object.__setattr__(self, "tile", tile)
        object.__setattr__(self, "image_shape", (h, w))
        object.__setattr__(self, "counts", counts)
        object.__setattr__(self, "cycles", cycles)
        object.__setattr__(self, "shading_entries", entries)

    # -- shape ---------------------------------------------------------------------------
    @property
    def grid(self) -> tuple[int, int]:
        return tile_grid(self.image_shape, self.tile)

    @property
    def ntiles(self) -> int:
        ty, tx = self.grid
        return ty * tx

    def count(self, name) -> np.ndarray:
        """Counter ``name`` per tile; zeros if this frame does not have it."""
        a = self.counts.get(name)
        return np.zeros(self.grid, np.int64) if a is None else a

    @property
    def rays(self) -> np.ndarray:
        """Rays traced per tile: ``rays_traced`` where the record has it, else ``rays_cast``.

        (volren's TileWork has both: ``rays_cast`` counts every pixel, ``rays_traced`` the
        rays an adaptive frame actually traced, which is what a ray costs; synthetic frames
        may have only ``rays_cast``.)
        """
        a = self.counts.get("rays_traced")
        return self.count("rays_cast") if a is None else a

    def totals(self) -> dict:
        out = {k: int(v.sum()) for k, v in self.counts.items()}
        out["rays"] = int(self.rays.sum())
        out["shading_entries"] = self.shading_entries
        assert self.cycles is not None  # __post_init__ made it (zeros when not given)
        out["cycles"] = int(self.cycles.sum())
        out["tiles"] = self.ntiles
        return out

    @property
    def adaptive(self) -> bool:
        """True when the frame has pixels to interpolate (an adaptive render)."""
        return int(self.count("pixels_interpolated").sum()) > 0

    def coarsen(self, factor: int) -> FrameWork:
        """Merge ``factor x factor`` tiles into one (tile size ``tile * factor``); counts add."""
        factor = int(factor)
        if factor < 1:
            raise RecordError("factor must be >= 1")
        if factor == 1:
            return self
        grid = tile_grid(self.image_shape, self.tile * factor)
        return FrameWork(
            self.tile * factor,
            self.image_shape,
            {k: _block_sum(v, factor, grid) for k, v in self.counts.items()},
            self.shading_entries,
            _block_sum(self.cycles, factor, grid),
            self.name,
            self.accesses,
        )

    def at_tile(self, tile: int | None) -> FrameWork:
        """This frame scheduled with tiles of ``tile`` pixels (a multiple of ``self.tile``)."""
        if tile is None or tile == self.tile:
            return self
        if tile % self.tile:
            raise RecordError(
                f"tile {tile} is not a multiple of the record's tile {self.tile}: "
                "render (or synthesize) the frame with a smaller tile"
            )
        return self.coarsen(tile // self.tile)

    # -- constructors --------------------------------------------------------------------
    @classmethod
    def from_tilework(cls, tw, name: str = "") -> FrameWork:
        """From any object with TileWork's attributes (duck typing)."""
        counts = {}
        for k in COUNTERS:
            if not hasattr(tw, k):
                raise RecordTypeError(f"{type(tw).__name__} has no counter {k!r}: not a TileWork-like record")
            counts[k] = np.asarray(getattr(tw, k))
        for k in OPTIONAL:
            if getattr(tw, k, None) is not None:
                counts[k] = np.asarray(getattr(tw, k))
        for k, v in (getattr(tw, "extra", None) or {}).items():
            counts.setdefault(k, np.asarray(v))
        return cls(
            int(tw.tile),
            tuple(int(v) for v in tw.image_shape),
            counts,
            int(getattr(tw, "shading_entries", 0)),
            name=name,
        )

    @classmethod
    def load(cls, src, name: str | None = None) -> FrameWork:
        """From a FrameWork (returned as is), a TileWork-like object, or an ``.npz`` path."""
        if isinstance(src, FrameWork):
            return src
        if isinstance(src, (str, Path)):
            path = Path(src)
            if not path.exists():
                raise FileNotFoundError(f"no TileWork record at {path}")
            check_npz(path)
            with reading_record(path, "TileWork"), np.load(path) as z:  # fields checked by __init__
                missing = [k for k in ("tile", "image_shape", *COUNTERS) if k not in z.files]
                if missing:
                    raise RecordError(f"{path}: not a TileWork .npz, missing keys {missing}")
                counts = {k: z[k] for k in COUNTERS}
                counts.update({k: z[k] for k in OPTIONAL if k in z.files})
                direct = z["extra_cycles_direct"] if "extra_cycles_direct" in z.files else None
                tile = scalar_int(z["tile"], "tile", 1, MAX_IMAGE_SIDE)
                shape = int_array(z["image_shape"], "image_shape", (2,), 1, MAX_IMAGE_SIDE)
                # extras never override a real counter (as in from_tilework)
                for k in z.files:
                    if k.startswith("extra_") and k != "extra_cycles_direct":
                        counts.setdefault(k[6:], z[k])
                entries = z["shading_entries"] if "shading_entries" in z.files else 0
                acc = AccessTrace.from_arrays(z) if "acc_addresses" in z.files else None
                fw = cls(
                    tile,
                    tuple(int(v) for v in shape),
                    counts,
                    entries,
                    direct,
                    name=path.stem if name is None else name,
                    accesses=acc,
                )
            if acc is not None:
                acc.check_covers(fw.image_shape, fw.rays, fw.tile, shading_entries=fw.shading_entries)
            return fw
        return cls.from_tilework(src, name or "")

    @classmethod
    def from_cycles(
        cls, cycles, tile: int = 8, image_shape=None, shading_entries: int = 0, name: str = "synthetic"
    ) -> FrameWork:
        """Synthetic frame whose tile ``(ty, tx)`` costs ``cycles[ty, tx]`` compute cycles.

        ``image_shape`` defaults to full tiles: ``(tiles_y * tile, tiles_x * tile)``.
        """
        cycles = np.asarray(cycles)
        if cycles.ndim != 2:
            raise RecordError(f"cycles must be 2-D (tiles_y, tiles_x), got shape {cycles.shape}")
        if image_shape is None:
            image_shape = (cycles.shape[0] * tile, cycles.shape[1] * tile)
        return cls(tile, image_shape, {}, shading_entries, cycles, name)

    @classmethod
    def from_pixels(cls, pixel_counts: dict, tile: int = 8, shading_entries: int = 0, name: str = "") -> FrameWork:
        """From per-pixel counts (each ``(h, w)``), summed over ``tile x tile`` squares."""
        shapes = {np.shape(v) for v in pixel_counts.values()}
        if len(shapes) != 1:
            raise RecordError(f"per-pixel arrays differ in shape: {shapes}")
        (shape,) = shapes
        grid = tile_grid(shape, tile)
        return cls(
            tile,
            shape,
            {k: _block_sum(np.asarray(v), tile, grid) for k, v in pixel_counts.items()},
            shading_entries,
            name=name,
        )

    def save(self, path) -> None:
        """Write in TileWork's ``.npz`` layout (non-TileWork counters as ``extra_*``),
        atomically (:mod:`dashsim.files`)."""
        arrays = {k: self.count(k) for k in COUNTERS}
        arrays.update({"extra_" + k: v for k, v in self.counts.items() if k not in COUNTERS})
        assert self.cycles is not None  # __post_init__ made it (zeros when not given)
        if self.cycles.any():
            arrays["extra_cycles_direct"] = self.cycles
        from .files import atomic_target

        path = str(path) if str(path).endswith(".npz") else f"{path}.npz"  # as np.savez names it
        with atomic_target(path, "record") as tmp, open(tmp, "xb") as fh:
            # mypy matches **arrays against savez's allow_pickle: bool as well; no key here is that name
            np.savez(
                fh,
                tile=self.tile,
                image_shape=np.asarray(self.image_shape),
                shading_entries=self.shading_entries,
                **arrays,  # type: ignore[arg-type]
            )


# A frame's counter (summed over its tiles) at most this: times its cost in cycles, summed
# over the counters, the frame's cycles stay far inside int64.
MAX_FRAME_COUNT = 1 << 44


def _per_tile(a, grid, what, source: str = "") -> np.ndarray:
    a = np.asarray(a)
    if a.dtype.kind not in "biuf":
        raise RecordError(f"{what}: counts must be numbers, got dtype {a.dtype}")
    if a.shape != tuple(grid):
        raise RecordError(f"{what}: shape {a.shape} does not match the tile grid {tuple(grid)}{source}")
    if a.dtype.kind == "u" and a.size and int(a.max()) > MAX_FRAME_COUNT:  # before int64 could wrap it
        raise RecordError(f"{what}: counts above the simulator's limit of {MAX_FRAME_COUNT} (2^44) per frame")
    if a.size and not np.issubdtype(a.dtype, np.integer) and not np.all(np.equal(np.mod(a, 1), 0)):
        raise RecordError(f"{what}: counts must be integers")
    if a.size and np.issubdtype(a.dtype, np.floating) and not np.all(np.abs(a) <= MAX_FRAME_COUNT):
        raise RecordError(f"{what}: counts above the simulator's limit of {MAX_FRAME_COUNT} (2^44) per frame")
    a = a.astype(np.int64)
    if a.size and a.min() < 0:
        raise RecordError(f"{what}: counts must be >= 0")
    return a


def _block_sum(a, f, grid) -> np.ndarray:
    """Sum ``f x f`` blocks of ``a`` (zero padded at the far edges) into ``grid``."""
    gy, gx = grid
    pad = np.zeros((gy * f, gx * f), np.int64)
    pad[: a.shape[0], : a.shape[1]] = a
    return pad.reshape(gy, f, gx, f).sum(axis=(1, 3))


def synthetic_head(
    size: int = 423,
    tile: int = 8,
    seed: int = 0,
    samples: int = 729_333,
    shading_entries: int = 7_938,
    adaptive_rays: int | None = None,
    wmax: int = 4,
) -> FrameWork:
    """A head-like frame of ``size x size`` pixels (1 to :data:`MAX_SYNTHETIC_SIZE`).

    Samples are zero outside a disc of radius ``0.42 size`` (rays that see only empty
    space) and concentrated at its rim (the skull, where rays graze bone and composite
    many samples before terminating) on top of a smaller uniform interior; a fixed-seed
    noise makes tiles differ.  The total is scaled to ``samples`` (default: the C
    reference's 729,333 for the head at 423 x 423, docs/c-reference.md, "Counts").  ``rays_hit`` marks the
    traced pixels inside the disc.  Octree cells are not synthesized (zero), matching the
    cost fit, which folds traversal into the per-ray cost.

    Nonadaptive (default): one ray per pixel.  With ``adaptive_rays = N``: an
    adaptive-*shaped* frame for timing the adaptive phases -- rays on the ``wmax``
    corner lattice plus random extra rays near the rim up to about N in all, the other
    pixels counted in ``pixels_interpolated``.  It has no regions or corner states, so
    it cannot drive the corner-pixel protocol.
    """
    if not isinstance(size, (int, np.integer)) or not 1 <= size <= MAX_SYNTHETIC_SIZE:
        raise OptionsError(f"synthetic frame size {size!r}: an integer from 1 to {MAX_SYNTHETIC_SIZE} pixels a side")
    size = int(size)
    tile = scalar_int(tile, "tile", 1, MAX_IMAGE_SIDE)
    samples = scalar_int(samples, "samples", 0, MAX_FRAME_COUNT)
    wmax = scalar_int(wmax, "wmax", 1, MAX_IMAGE_SIDE)
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size]
    c = (size - 1) / 2
    r = np.hypot(yy - c, xx - c) / (0.42 * size)
    inside = r < 1
    rim = np.exp(-(((r - 0.9) / 0.07) ** 2))
    dens = np.where(inside, 0.35 + 2.5 * rim, 0.0) * rng.gamma(4.0, 0.25, (size, size))
    traced = np.ones((size, size), bool)
    if adaptive_rays is not None:
        traced = (yy % wmax == 0) & (xx % wmax == 0)
        near = (rim > 0.3) & ~traced
        p = min(1.0, max(0, adaptive_rays - int(traced.sum())) / max(1, int(near.sum())))
        traced |= near & (rng.random((size, size)) < p)
        dens = dens * traced
    dens *= samples / dens.sum()
    # Integer per-pixel samples with the exact total: floor, then give the remainder to
    # the pixels with the largest fractional parts (deterministic).
    base = np.floor(dens).astype(np.int64)
    rem = samples - int(base.sum())
    if rem > 0:
        order = np.argsort(-(dens - base), axis=None, kind="stable")[:rem]
        base.flat[order] += 1
    zeros = np.zeros((size, size), np.int64)
    counts = {
        "rays_cast": traced.astype(np.int64),
        "rays_hit": (inside & traced).astype(np.int64),
        "samples": base,
        "cells_visited": zeros,
        "cells_skipped": zeros,
        "rays_early": zeros,
    }
    if adaptive_rays is not None:
        counts["pixels_interpolated"] = (~traced).astype(np.int64)
    kind = "adaptive" if adaptive_rays is not None else "nonadaptive"
    return FrameWork.from_pixels(
        counts, tile=tile, shading_entries=shading_entries, name=f"synthetic-head-{size}-{kind}"
    )
