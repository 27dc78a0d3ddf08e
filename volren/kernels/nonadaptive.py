"""The nonadaptive frame: :func:`render_frame`, every wanted ray of the frame in one pass
of the pool, each device on its own tiles."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jax import lax
from jax.typing import ArrayLike

from .layout import _on_devices
from .march import Rays, frame_rays, make_queue, march_constants, run_pool
from .types import ROW_COLOUR, ROW_COUNTERS, ROW_OPACITY, Config, FrameOutput, March, SceneArrays, View, f32


@partial(jax.jit, static_argnames=("cfg",))
def render_frame(scene: SceneArrays, view: View, pixel_mask: ArrayLike, cfg: Config) -> FrameOutput:
    """Render one frame: the rays of ``pixel_mask`` (bool (height * width,)) in the tiles
    of ``view.tile_mask``.

    With ``cfg.n_dev > 1`` the frame runs on the first ``n_dev`` devices at once
    (``shard_map``; inputs replicated, e.g. committed with a replicated ``NamedSharding``):
    device ``d`` sets up, traces and sums the tiles ``t % n_dev == d`` with its own pool of
    ``cfg.slots``, in its own layout (:func:`local_layout`); no rows cross devices.

    Returns a :class:`~volren.kernels.types.FrameOutput` (per-pixel rows in the devices'
    layouts concatenated; :func:`to_image` puts them in image order).
    """
    return _on_devices(_frame, (scene, view, pixel_mask), cfg, FRAME_LOCAL)


# outputs of the kernels that are per-pixel (or per-tile) rows of each device's layout
FRAME_LOCAL = ("rgba", "counters", "hit", "traced", "tile_sums")


def _trace(
    rays: Rays, view: View, m: March, cfg: Config, part: int | None, pixel_mask: jax.Array, out: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Trace the rays of ``pixel_mask`` (this device's layout) in this device's tiles of
    ``view.tile_mask``; their rows land in ``out``.  Returns ``(out, iterations)``."""
    queue = make_queue(rays, view, cfg, jnp.asarray(view.tile_mask), pixel_mask, part)
    return run_pool(rays, queue, m, cfg, out, cfg.slots)


def _local_mask(mask: jax.Array, rays: Rays, cfg: Config) -> jax.Array:
    """A bool (npix,) image-order mask in this device's layout (False past the image edge)."""
    return mask[jnp.minimum(rays.pixel, cfg.npix - 1)] & (rays.pixel < cfg.npix)


def _frame(scene: SceneArrays, view: View, pixel_mask: ArrayLike, *, cfg: Config, part: int | None) -> FrameOutput:
    """The body of :func:`render_frame` (``part``: devices sharing it, or None)."""
    rays = frame_rays(scene, view, cfg, part)
    m = march_constants(scene, view)
    mask = _local_mask(jnp.asarray(pixel_mask, bool), rays, cfg)
    out, iters = _trace(rays, view, m, cfg, part, mask, jnp.zeros((cfg.n_local, 8), f32))
    iters = iters if part is None else lax.pmax(iters, "d")
    in_tiles = view.tile_mask[rays.pix_tile]
    traced = rays.candidate & in_tiles & mask  # every wanted ray was traced
    hit = rays.hit & mask & in_tiles
    counters = out[:, ROW_COUNTERS].astype(jnp.int32)
    return FrameOutput(
        rgba=_rgba(out, view),
        counters=counters,
        hit=hit,
        traced=traced,
        tile_sums=_tile_sums(cfg, counters, hit),
        iterations=iters,
        tiles_seen=rays.tiles_seen,
        block_overflow=rays.overflow,
    )


def _tile_sums(cfg: Config, counters: jax.Array, *flags: jax.Array) -> jax.Array:
    """int32 (local_tiles, 4 + len(flags)): the device's counters (n_local, 4) and bool
    flags (n_local,) summed per tile (the sums concatenated, not the (n_local, .) rows:
    that copy costs more than the sums on XLA:CPU)."""
    nt, t2 = cfg.local_tiles, cfg.tile * cfg.tile
    sums = [counters.reshape(nt, t2, 4).sum(axis=1)]
    sums += [f.astype(jnp.int32).reshape(nt, t2).sum(axis=1)[:, None] for f in flags]
    return jnp.concatenate(sums, axis=1)


def _rgba(out: jax.Array, view: View) -> jax.Array:
    """(npix, 4) colour on 0-1 and opacity from the rows of ``out``; ``view.round8``:
    colour rounded to 8 bits as the C reference stores round(c_ray)."""
    c = out[:, ROW_COLOUR]
    c = jnp.where(jnp.asarray(view.round8, bool), jnp.floor(c + 0.5), c)
    return jnp.concatenate([c / 255.0, out[:, ROW_OPACITY, None]], axis=1)
