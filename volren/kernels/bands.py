"""The adaptive frame's layout: each device owns bands of whole tile rows, with a halo row.

Adaptive regions (side ``b = wmax, wmax/2, ..., 1``, corners ``b`` apart, aligned to the
tile grid) need their four corner rays before they can split.  A region's right and
bottom corners lie in the next tile; to decide every split of its own regions without
waiting on another device, a device owns *bands* of ``band_tiles`` whole tile rows (band
``g`` on device ``g % n_dev``) and holds one more pixel row below each band: the halo, the
first row of the band below.  A region's corners then always lie in its own band's rows,
so each device refines its own bands alone; a halo pixel may be traced twice, by the band
above (as a corner of its bottom regions) and by its own band (a ray's value does not
depend on who traces it).  The host keeps each logical ray once (:func:`merge_halo`).

Static (numpy, cached per image shape, tile, devices, band height): everything here.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np


@dataclass(frozen=True, eq=False)
class BandLevel:
    """One refinement level (region side ``b``) in the devices' band layouts.

    ``regions`` bool (n_dev, NB, RY, RX): the regions that start inside the image (RY =
    band height / b rows of them per band, RX = ceil(width / b) columns).  ``corners`` int32
    (n_dev, NB, RY + 1, RX + 1): the local index of each region corner (the b-grid of the
    band and its halo row), ``n_local`` where the corner lies outside the image.  The new
    corners of a region's children (``b > 1``), local indices likewise: ``mid_v`` (n_dev,
    NB, RY, RX + 1) the midpoints of the regions' vertical edges (shared by the regions
    left and right of them), ``mid_h`` (n_dev, NB, RY + 1, RX) of their horizontal edges
    (shared by the regions above and below), ``centre`` (n_dev, NB, RY, RX).
    """

    b: int
    regions: np.ndarray
    corners: np.ndarray
    mid_v: np.ndarray | None
    mid_h: np.ndarray | None
    centre: np.ndarray | None


@dataclass(frozen=True, eq=False)
class Bands:
    """Every device's band layout for one image shape (see the module docstring).

    ``pixel`` int32 (n_dev, n_local): the image index of each local pixel (band by band,
    ``band_h + 1`` rows of ``row`` pixels each, the last row the halo), ``width * height``
    outside the image.  ``levels``: a :class:`BandLevel` per refinement level.
    ``tile_rows``: tile rows per band (``band_tiles``).  ``n_bands``: bands in the image.
    """

    width: int
    height: int
    tile: int
    n_dev: int
    band_tiles: int
    n_bands: int
    nb: int  # bands per device
    row: int  # pixels per band row (the tile columns' width, >= width)
    pixel: np.ndarray
    levels: tuple[BandLevel, ...]

    @property
    def band_h(self) -> int:
        return self.band_tiles * self.tile

    @property
    def n_local(self) -> int:
        return self.nb * (self.band_h + 1) * self.row

    @property
    def tiles_x(self) -> int:
        return self.row // self.tile

    def owner_index(self) -> np.ndarray:
        """int64 (height * width,): the row, in the devices' layouts concatenated
        (``n_dev * n_local``), of each image pixel in its own band (not a halo)."""
        return _owner_index(self)

    def own_rows(self, rows: np.ndarray) -> np.ndarray:
        """``np.take(rows, self.owner_index(), axis=0)`` as strided copies: the devices'
        rows (``n_dev * n_local``, ...) -> image order (height * width, ...), each pixel from
        its own band (a band's rows, less the halo, are whole image rows: a view, then one
        copy; the gather took 1.5-10 times as long)."""
        a = np.asarray(rows)
        tail = a.shape[1:]
        a = a.reshape((self.n_dev, self.nb, self.band_h + 1, self.row) + tail)[:, :, : self.band_h, : self.width]
        img = np.swapaxes(a, 0, 1).reshape((self.nb * self.n_dev * self.band_h, self.width) + tail)[: self.height]
        img = img.reshape((self.width * self.height,) + tail)
        return img.copy() if np.may_share_memory(img, a) else img  # (a copy always: callers write to it)

    def halo_index(self) -> tuple[np.ndarray, np.ndarray]:
        """(rows, pixels): the halo rows (devices' layouts concatenated) that hold an image
        pixel, and that pixel's image index (row 0 of the band below)."""
        return _halo_index(self)


def default_band_tiles(height: int, tile: int, n_dev: int) -> int:
    """Tile rows per band: one band per device (contiguous bands: a halo row per device
    boundary only), measured faster than narrower interleaved bands (bench/README.md)."""
    tiles_y = -(-height // tile)
    return max(1, -(-tiles_y // n_dev))


@lru_cache(maxsize=32)
def bands(width: int, height: int, tile: int, n_dev: int, band_tiles: int, wmax: int) -> Bands:
    """The band layout of a ``width`` x ``height`` image (see :class:`Bands`)."""
    tiles_y, tiles_x = -(-height // tile), -(-width // tile)
    n_bands = -(-tiles_y // band_tiles)
    nb = -(-n_bands // n_dev)
    row, bh = tiles_x * tile, band_tiles * tile
    npix = width * height
    # local pixel (device, band j, r, c) -> image pixel; band g = j * n_dev + d
    d, j, r, c = np.meshgrid(np.arange(n_dev), np.arange(nb), np.arange(bh + 1), np.arange(row), indexing="ij")
    g = j * n_dev + d
    y = g * bh + r
    inside = (y < height) & (c < width) & (g < n_bands)
    pixel = np.where(inside, y * width + c, npix).reshape(n_dev, -1).astype(np.int32)
    n_local = nb * (bh + 1) * row

    def points(rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Local indices (n_dev, nb, len(rows), len(cols)) of band pixels (rows, cols)."""
        pd, pj, pr, pc = np.meshgrid(np.arange(n_dev), np.arange(nb), np.asarray(rows), np.asarray(cols), indexing="ij")
        pg = pj * n_dev + pd
        ok = (pg < n_bands) & (pg * bh + pr < height) & (pc < width)
        return np.where(ok, (pj * (bh + 1) + pr) * row + pc, n_local).astype(np.int32)

    levels, b = [], wmax
    while b >= 1:
        ry, rx = bh // b, -(-width // b)
        # regions: (device, band, ry, rx), inside when their top-left pixel is
        gd, gj, gr, gc = np.meshgrid(np.arange(n_dev), np.arange(nb), np.arange(ry), np.arange(rx), indexing="ij")
        gg = gj * n_dev + gd
        regions = (gg < n_bands) & (gg * bh + gr * b < height) & (gc * b < width)
        # corners: the b-grid of each band, halo row included
        corners = points(np.arange(ry + 1) * b, np.arange(rx + 1) * b)
        kids: dict[str, np.ndarray] = {}
        if b > 1:
            s = b // 2
            kids = dict(
                mid_v=points(np.arange(ry) * b + s, np.arange(rx + 1) * b),
                mid_h=points(np.arange(ry + 1) * b, np.arange(rx) * b + s),
                centre=points(np.arange(ry) * b + s, np.arange(rx) * b + s),
            )
        levels.append(
            BandLevel(
                b=b,
                regions=regions,
                corners=corners,
                mid_v=kids.get("mid_v"),
                mid_h=kids.get("mid_h"),
                centre=kids.get("centre"),
            )
        )
        b //= 2
    return Bands(
        width=width,
        height=height,
        tile=tile,
        n_dev=n_dev,
        band_tiles=band_tiles,
        n_bands=n_bands,
        nb=nb,
        row=row,
        pixel=pixel,
        levels=tuple(levels),
    )


@lru_cache(maxsize=32)
def _owner_index(bd: Bands) -> np.ndarray:
    flat = bd.pixel.reshape(-1)
    rows = np.arange(flat.size).reshape(bd.n_dev, bd.nb, bd.band_h + 1, bd.row)
    own = rows[:, :, : bd.band_h].reshape(-1)
    pix = flat[own]
    ok = pix < bd.width * bd.height
    inv = np.empty(bd.width * bd.height, np.int64)
    inv[pix[ok]] = own[ok]
    return inv


@lru_cache(maxsize=32)
def _halo_index(bd: Bands) -> tuple[np.ndarray, np.ndarray]:
    flat = bd.pixel.reshape(-1)
    rows = np.arange(flat.size).reshape(bd.n_dev, bd.nb, bd.band_h + 1, bd.row)
    halo = rows[:, :, bd.band_h].reshape(-1)
    pix = flat[halo]
    ok = pix < bd.width * bd.height
    return halo[ok].astype(np.int64), pix[ok].astype(np.int64)


def tile_rows_to_grid(sums: np.ndarray, bd: Bands) -> np.ndarray:
    """Per-tile rows of the devices (``(n_dev * nb * band_tiles * tiles_x, ...)``, each
    device's bands in order) -> ``(tiles_y, tiles_x, ...)``."""
    a = np.asarray(sums)
    tail = a.shape[1:]
    a = a.reshape((bd.n_dev, bd.nb, bd.band_tiles, bd.tiles_x) + tail)
    a = np.swapaxes(a, 0, 1).reshape((bd.nb * bd.n_dev * bd.band_tiles, bd.tiles_x) + tail)
    return a[: -(-bd.height // bd.tile)]


def region_grid(grids: np.ndarray, bd: Bands, level: int) -> np.ndarray:
    """A level's per-device region grids (n_dev, NB, RY, RX) -> the image's (rows, columns)."""
    lv = bd.levels[level]
    a = np.asarray(grids)
    n_dev, nb, ry, rx = a.shape
    a = np.swapaxes(a, 0, 1).reshape(nb * n_dev * ry, rx)
    return a[: -(-bd.height // lv.b)]


@lru_cache(maxsize=32)
def pixel_levels(width: int, height: int, wmax: int) -> np.ndarray:
    """int8 (height * width,): the level whose grid a pixel lies on first (0: the
    ``wmax``-grid), -1 for pixels on no level's grid (none when ``wmax`` >= 1)."""
    y, x = np.divmod(np.arange(width * height), width)
    lv = np.full(width * height, -1, np.int8)
    b, level = wmax, 0
    while b >= 1:
        on = (x % b == 0) & (y % b == 0) & (lv < 0)
        lv[on] = level
        b //= 2
        level += 1
    return lv
