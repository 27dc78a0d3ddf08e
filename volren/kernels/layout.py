"""Where a frame's pixels live: tiles, each device's tile-major layout, image order on
the host, running counts and compaction (static shapes, no data-dependent sizes)."""

from __future__ import annotations

from collections.abc import Callable, Collection
from functools import lru_cache
from typing import Any, NamedTuple, TypeVar

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.sharding import PartitionSpec as P
from jax.typing import ArrayLike

from . import placement
from .exact import exact_matmul
from .types import Config, View, f32

Out = TypeVar("Out", bound=NamedTuple)  # a kernel body's output


# -- geometry helpers ------------------------------------------------------------------------
def tile_pixels(width: int, height: int, tile: int) -> np.ndarray:
    """(tiles, tile*tile) int32 pixel indices of each tile in scan-line order.

    Pixels of edge tiles that fall outside the image hold ``width * height``.
    """
    ty, tx = -(-height // tile), -(-width // tile)
    r = np.arange(tile)
    rows = np.arange(ty)[:, None, None, None] * tile + r[None, None, :, None]  # ty,1,t,1
    cols = np.arange(tx)[None, :, None, None] * tile + r[None, None, None, :]  # 1,tx,1,t
    rows, cols = np.broadcast_arrays(rows, cols)
    pix = np.where((rows < height) & (cols < width), rows * width + cols, width * height)
    return pix.reshape(ty * tx, tile * tile).astype(np.int32)


@lru_cache(maxsize=32)
def local_layout(width: int, height: int, tile: int, n_dev: int) -> np.ndarray:
    """int32 (n_dev, n_local): the pixel index of each of a device's pixels.

    Device ``d`` holds the tiles ``t = j * n_dev + d`` (``j = 0 ... local_tiles - 1``); its
    pixel ``j * tile**2 + q`` is pixel ``q`` (scan-line order) of its ``j``-th tile.  Every
    per-pixel array of a frame lives on its device in this layout, so each device sets up,
    traces and reduces only its own tiles, and no rows cross between devices.  Pixels past
    the image edge (and of tiles past the last) hold ``width * height``.
    """
    pix = tile_pixels(width, height, tile)  # (tiles, tile**2)
    nt = -(-pix.shape[0] // n_dev)
    pad = np.full((nt * n_dev - pix.shape[0], tile * tile), width * height, np.int32)
    pix = np.concatenate([pix, pad]).reshape(nt, n_dev, tile * tile)
    return np.ascontiguousarray(pix.transpose(1, 0, 2).reshape(n_dev, nt * tile * tile))


@lru_cache(maxsize=32)
def image_index(width: int, height: int, tile: int, n_dev: int) -> np.ndarray:
    """int64 (height * width,): where each pixel sits in the devices' layouts concatenated
    (``n_dev * n_local`` rows, :func:`local_layout`), to put a frame's rows in image order."""
    flat = local_layout(width, height, tile, n_dev).reshape(-1)
    inv = np.empty(width * height, np.int64)
    ok = flat < width * height
    inv[flat[ok]] = np.flatnonzero(ok)
    return inv


def to_image(rows: ArrayLike, cfg: Config) -> np.ndarray:
    """Rows of the devices' layouts concatenated (``(n_dev * n_local, ...)``, as the kernels
    return them) -> host array ``(height, width, ...)`` in image order."""
    a = np.asarray(rows)
    idx = image_index(cfg.width, cfg.height, cfg.tile, cfg.n_dev)
    # np.take: several times faster than fancy indexing on rows
    return np.take(a, idx, axis=0).reshape((cfg.height, cfg.width) + a.shape[1:])


def tiles_to_grid(rows: ArrayLike, cfg: Config) -> np.ndarray:
    """Per-tile rows of the devices (``(n_dev * local_tiles, ...)``) -> ``(tiles_y, tiles_x, ...)``."""
    a = np.asarray(rows)
    t = np.arange(cfg.n_tiles)
    a = np.take(a, (t % cfg.n_dev) * cfg.local_tiles + t // cfg.n_dev, axis=0)
    return a.reshape((-(-cfg.height // cfg.tile), -(-cfg.width // cfg.tile)) + a.shape[1:])


def prefix_count(mask: jax.Array) -> jax.Array:
    """Inclusive running count of a bool vector (int32, same length), by small matrix
    products on blocks of 64 (exact in float32 below 2**24; XLA:CPU's cumsum is a
    reduce-window, 3-4x slower on a pool's 2,048 slots).  The products ask for float32
    precision (:func:`~volren.kernels.exact.exact_matmul`): at JAX's default a GPU may
    use TF32, whose 10-bit mantissa miscounts from 8,192 elements on."""
    return _running_sum(mask.astype(f32)).astype(jnp.int32)


def _running_sum(x: jax.Array) -> jax.Array:
    """Inclusive running sum of a float32 vector of small non-negative integers."""
    n, b = x.shape[0], 64
    if n <= b:
        return exact_matmul(jnp.tril(jnp.ones((n, n), f32)), x)
    rows = -(-n // b)
    within = exact_matmul(jnp.pad(x, (0, rows * b - n)).reshape(rows, b), jnp.triu(jnp.ones((b, b), f32)))
    totals = within[:, -1]
    within = within + (_running_sum(totals) - totals)[:, None]
    return within.reshape(-1)[:n]


def _device(part: int | None) -> int | jax.Array:
    """This device's index among those sharing the frame (0 on one device)."""
    return 0 if part is None else lax.axis_index("d")


def compact(valid: jax.Array, values: jax.Array, fill: ArrayLike) -> tuple[jax.Array, jax.Array]:
    """``values[valid]`` first, in order, then ``fill``: (same length,) and the count."""
    rank = prefix_count(valid) - 1
    n = valid.shape[0]
    out = jnp.full(n, fill, values.dtype).at[jnp.where(valid, rank, n)].set(values, mode="drop")
    return out, rank[-1] + 1


def tile_order_pixels(view: View, cfg: Config, pattern: ArrayLike, part: int | None = None) -> jax.Array:
    """This device's pixels at the within-tile offsets ``pattern`` (static int array, scan-line
    offsets in a tile), tile by tile in the order of ``view.tile_order``: local indices
    (local_tiles * len(pattern),), ``>= n_local`` where the device has no such tile."""
    nd, nt, t2 = cfg.n_dev, cfg.local_tiles, cfg.tile * cfg.tile
    order = jnp.asarray(view.tile_order, jnp.int32)
    # this device's tiles in the frame's tile order, as local tile indices (nt: none)
    mine, _ = compact(order % nd == _device(part), order // nd, nt)
    mine = mine[:nt]  # (the device holds at most nt tiles: the rest is fill)
    return (mine[:, None] * t2 + jnp.asarray(pattern, jnp.int32)[None, :]).reshape(-1)


def _on_devices(body: Callable[..., Out], args: tuple[Any, ...], cfg: Config, local: Collection[str]) -> Out:
    """``body(*args, cfg, part)`` on one device, or on the first ``cfg.n_dev`` at once.

    ``body`` returns a named tuple.  With several devices it runs under ``shard_map`` with
    every input replicated; ``part = n_dev`` tells it to set up and trace its share of the
    tiles.  The fields named in ``local`` are the device's rows (concatenated over devices),
    the others replicated.
    """
    if cfg.n_dev == 1:
        return body(*args, cfg=cfg, part=None)
    mesh = placement.mesh(tuple(placement.by_ids(cfg.devices) if cfg.devices else jax.devices()[: cfg.n_dev]))
    kind: list[Callable[..., Out]] = []  # the body's named tuple type (known once it is traced)

    # (the device's rows, the replicated rest): one spec covers each part
    def split(*a: Any) -> tuple[dict[str, Any], dict[str, Any]]:
        out = body(*a, cfg=cfg, part=cfg.n_dev)
        kind.append(type(out))
        fields = out._asdict()
        return ({k: v for k, v in fields.items() if k in local}, {k: v for k, v in fields.items() if k not in local})

    rows, rest = jax.shard_map(split, mesh=mesh, in_specs=P(), out_specs=(P("d"), P()), check_vma=False)(*args)
    return kind[0](**rows, **rest)
