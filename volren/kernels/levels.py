"""The adaptive frame level by level on the device (one pass of the pool per refinement
level, corner values exchanged between devices after each): the previous design, kept
while the one-queue kernel is compared with it."""

from __future__ import annotations

from functools import lru_cache, partial
from functools import reduce as functools_reduce

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .layout import _device, _on_devices, compact, local_layout, tile_order_pixels
from .march import Queue, frame_rays, march_constants, run_pool
from .nonadaptive import _rgba, _tile_sums
from .types import AdaptiveRule, Config, SceneArrays, View, f32

ADAPTIVE_LOCAL = ("counters", "rgba", "traced", "level", "hit", "tile_sums")


def _region_grid(height: int, width: int, b: int) -> tuple[int, int]:
    """Regions of side ``b`` that start inside the image: (rows, columns)."""
    return -(-height // b), -(-width // b)


@lru_cache(maxsize=64)
def level_pattern(tile: int, b: int, first: bool) -> np.ndarray:
    """int32 scan-line offsets within a tile of the pixels an adaptive level of region side
    ``b`` can trace: those on the ``b``-grid, less (unless ``first``) those on the
    ``2b``-grid, which are corners of the parent regions and were traced before.  (``b``
    divides the tile, so every tile has the same ones.)"""
    y, x = np.divmod(np.arange(tile * tile), tile)
    on = (x % b == 0) & (y % b == 0)
    if not first:
        on &= (x % (2 * b) != 0) | (y % (2 * b) != 0)
    return np.flatnonzero(on).astype(np.int32)


@lru_cache(maxsize=64)
def grid_rows(width: int, height: int, tile: int, n_dev: int, b: int) -> np.ndarray:
    """int32 (2, n_dev, G): per device, the local index of each of its pixels on the
    ``b``-grid and that pixel's index in the (rows, columns) grid of regions of side ``b``
    (padding: ``n_local`` and the grid's size)."""
    layout = local_layout(width, height, tile, n_dev)
    nt, t2 = layout.shape[1] // (tile * tile), tile * tile
    local = (np.arange(nt)[:, None] * t2 + level_pattern(tile, b, True)[None, :]).reshape(-1)
    ry, rx = _region_grid(height, width, b)
    out = np.empty((2, n_dev, local.size), np.int32)
    for d in range(n_dev):
        pix = layout[d][local]
        py, px = np.divmod(pix, width)
        ok = pix < width * height
        out[0, d] = np.where(ok, local, layout.shape[1])
        out[1, d] = np.where(ok, (py // b) * rx + px // b, ry * rx)
    return out


@partial(jax.jit, static_argnames=("cfg",))
def render_adaptive_frame(scene: SceneArrays, view: View, rule: AdaptiveRule, cfg: Config) -> dict:
    """Adaptive image sampling in one call: every refinement level on the device.

    Level by level (region side ``b = cfg.wmax ... 1``) it traces, in one pass of the ray
    pool, the corners of the level's regions not traced yet (looking only at the pixels a
    level of side ``b`` can trace, :func:`level_pattern`), then decides on the device
    which regions split (colour difference of their in-image corners, max over channels
    of max - min on the 0-255 scale, against ``rule.threshold``; ``rule.ge`` for ``>=``;
    ``rule.round8`` compares 8-bit values; threshold <= 0 splits all).  The same rules as
    :func:`volren.adaptive.render_adaptive_levels`, which drives :func:`render_frame` from
    the host one level at a time and is its reference.

    With ``cfg.n_dev > 1`` device ``d`` traces the wanted pixels of tiles
    ``t % n_dev == d`` in its own layout (:func:`local_layout`); after each level the
    devices sum the level's corner values (each pixel was traced by one of them), so every
    device takes the same split decisions.

    Returns dict: per pixel, in the devices' layouts concatenated (:func:`to_image`):
    ``counters`` int32 (., 4) of traced pixels (as :func:`render_frame`'s), ``rgba``,
    ``traced`` bool, ``level`` int8 the level that traced each pixel (-1 none), ``hit``
    bool (the ray meets the box); per tile (:func:`tiles_to_grid`) ``tile_sums`` int32
    (., 6): the counters, traced rays that hit, traced rays; and ``regions`` and
    ``splits``: per level, bool grids of the regions examined and of those that split,
    ``iterations`` per level.
    """
    return _on_devices(_adaptive_levels, (scene, view, rule), cfg, ADAPTIVE_LOCAL)


def _adaptive_levels(scene, view, rule, *, cfg, part):
    """The body of :func:`render_adaptive_frame` (``part``: devices sharing it, or None)."""
    width, height, n_local = cfg.width, cfg.height, cfg.n_local
    rays = frame_rays(scene, view, cfg, part)
    m = march_constants(scene, view)
    out = jnp.zeros((n_local, 8), f32)
    traced = jnp.zeros(n_local, bool)
    level_of = jnp.full(n_local, -1, jnp.int8)
    thr = jnp.asarray(rule.threshold, f32)
    ge = jnp.asarray(rule.ge, bool)
    round8 = jnp.asarray(rule.round8, bool)
    b, level = cfg.wmax, 0
    regions = jnp.ones(_region_grid(height, width, b), bool)
    region_list, split_list, iters = [], [], []
    while True:
        ry, rx = regions.shape
        # corners (ry + 1, rx + 1): those of any examined region around them
        pad = jnp.pad(regions, 1)
        corner = (pad[:-1, :-1] | pad[:-1, 1:] | pad[1:, :-1] | pad[1:, 1:]).reshape(-1)
        # the level's pixels: the corners not traced yet, looked at only where a level of
        # this side can have any (level_pattern), tile by tile in the frame's order
        local = tile_order_pixels(view, cfg, level_pattern(cfg.tile, b, level == 0), part)
        at = jnp.minimum(local, n_local - 1)
        pix = rays.pixel[at]
        py, px = jnp.divmod(pix, width)
        inside = (local < n_local) & (pix < cfg.npix)
        new = inside & corner[jnp.where(inside, (py // b) * (rx + 1) + px // b, 0)] & ~traced[at]
        queue = Queue(*compact(new & rays.candidate[at] & view.tile_mask[rays.pix_tile[at]], local, 0))
        out, it = run_pool(rays, queue, m, cfg, out, cfg.slots)  # this device's rows only
        it = it if part is None else lax.pmax(it, "d")
        put = jnp.where(new, local, n_local)
        traced = traced.at[put].set(True, mode="drop")
        level_of = level_of.at[put].set(jnp.int8(level), mode="drop")
        iters.append(it)
        region_list.append(regions)
        if b == 1:
            split_list.append(jnp.zeros_like(regions))
            break
        # (ry, rx, channels): corner values, 0-255, of every device (each pixel was traced by
        # one; a grey scene's three channels are equal: one is compared)
        src, dst = jnp.asarray(grid_rows(width, height, cfg.tile, cfg.n_dev, b))[:, _device(part)]
        nc = cfg.channels
        v = jnp.zeros((ry * rx, nc), f32).at[dst].set(out[jnp.minimum(src, n_local - 1), :nc], mode="drop")
        v = v.reshape(ry, rx, nc)
        v = v if part is None else lax.psum(v, "d")
        v = jnp.where(round8, jnp.floor(v + 0.5), v)
        # corners past the image edge are left out: pad with +-inf for the max and the min
        lo_pad = jnp.pad(v, ((0, 1), (0, 1), (0, 0)), constant_values=jnp.inf)
        hi_pad = jnp.pad(v, ((0, 1), (0, 1), (0, 0)), constant_values=-jnp.inf)
        quad = lambda a: (a[:-1, :-1], a[:-1, 1:], a[1:, :-1], a[1:, 1:])  # noqa: E731
        hi = functools_reduce(jnp.maximum, quad(hi_pad))
        lo = functools_reduce(jnp.minimum, quad(lo_pad))
        # (element-wise over the channels: a reduction over a last axis of 3 costs far more on XLA:CPU)
        diff = functools_reduce(jnp.maximum, [hi[..., c] - lo[..., c] for c in range(nc)])
        split = regions & ((thr <= 0) | jnp.where(ge, diff >= thr, diff > thr))
        split_list.append(split)
        b //= 2
        level += 1
        nry, nrx = _region_grid(height, width, b)
        regions = jnp.repeat(jnp.repeat(split, 2, axis=0), 2, axis=1)[:nry, :nrx]
    counters = out[:, 4:8].astype(jnp.int32)
    return dict(counters=counters, rgba=_rgba(out, view), traced=traced, level=level_of, hit=rays.hit,
                tile_sums=_tile_sums(cfg, counters, rays.hit & traced, traced),
                regions=tuple(region_list), splits=tuple(split_list), iterations=jnp.stack(iters))
