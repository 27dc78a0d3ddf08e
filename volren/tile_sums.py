"""A frame's TileWork from its per-pixel or per-tile counts (the kernels' outputs).

:func:`tilework_from_sums` takes the kernel's per-tile sums (a nonadaptive frame, or an
adaptive one summed on the devices); :func:`make_tilework` sums per-pixel counters (the
adaptive reference path).  Both give :class:`volren.tilework.TileWork`, the record dashsim
schedules.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np

from . import shading
from .kernels.types import PIXEL_COUNTERS, SUM_HIT
from .tilework import TileWork, tile_grid


def _per_tile(a: np.ndarray, tile: int) -> np.ndarray:
    """Sum an (h, w) array over tiles -> (tiles_y, tiles_x) int64."""
    h, w = a.shape
    ty, tx = tile_grid((h, w), tile)
    p = np.zeros((ty * tile, tx * tile), np.int64)
    p[:h, :w] = a
    return p.reshape(ty, tile, tx, tile).sum(axis=(1, 3))


def tilework_from_sums(tile: int, shape, sums: np.ndarray, traced=None) -> TileWork:
    """A frame's TileWork from the kernel's per-tile sums ``(tiles_y, tiles_x, >= 5)`` int64:
    samples, cells visited, cells skipped, stopped early, rays that hit; ``traced``: rays
    traced per tile (default: every pixel, a nonadaptive frame)."""
    cast = _per_tile_count(shape[0], shape[1], tile)
    traced = cast if traced is None else traced
    counters: dict[str, Any] = {name: sums[..., i] for i, name in enumerate(PIXEL_COUNTERS)}
    return TileWork(
        tile=tile,
        image_shape=tuple(shape),
        rays_cast=cast,
        rays_traced=traced,
        pixels_interpolated=cast - traced,
        rays_hit=sums[..., SUM_HIT],
        **counters,
        shading_entries=shading.N_CODES,
    )


@lru_cache(maxsize=16)
def _tile_counts(h: int, w: int, tile: int) -> np.ndarray:
    return _per_tile(np.ones((h, w), np.int64), tile)


def _per_tile_count(h: int, w: int, tile: int) -> np.ndarray:
    """(tiles_y, tiles_x) int64: pixels of each tile inside the image (a fresh copy)."""
    return _tile_counts(h, w, tile).copy()


def make_tilework(
    tile: int, counters: np.ndarray, hit: np.ndarray, traced: np.ndarray, interpolated: np.ndarray
) -> TileWork:
    """Per-tile sums of per-pixel work (all (h, w) arrays; counters (h, w, 4))."""
    h, w = hit.shape
    sums: dict[str, Any] = {name: _per_tile(counters[..., i], tile) for i, name in enumerate(PIXEL_COUNTERS)}
    return TileWork(
        tile=tile,
        image_shape=(h, w),
        rays_cast=_per_tile_count(h, w, tile),
        rays_traced=_per_tile(traced, tile),
        pixels_interpolated=_per_tile(interpolated, tile),
        rays_hit=_per_tile(hit, tile),
        **sums,
        shading_entries=shading.N_CODES,
    )
