"""The occupied octree blocks projected into the image: per tile, the sample range that
can meet one (tiles that see none are never traced).

:func:`project_blocks` is written once over an array module: jax.numpy in the kernel,
NumPy float32 in the host replay of the march (:mod:`volren.replay`), whose tiles and
sample ranges must be the kernel's bit for bit (its dot products as XLA:CPU computes
them: :func:`volren.kernels.exact.exact_matmul`)."""

from __future__ import annotations

from collections.abc import Mapping
from types import ModuleType
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .exact import exact_matmul
from .sampling import CORNERS
from .types import f32


def block_footprint(block_size: int, pixel_spacing: float, tile: int) -> int:
    """Tiles a side that the projection of one occupied block can touch (static)."""
    extent = block_size * np.sqrt(3.0) / pixel_spacing  # widest projection, pixels
    return int(np.ceil(extent / tile)) + 1


BLOCK_CHUNK = 512  # occupied blocks projected per step of the loop in project_blocks
# ... at most this many (block, tile) pairs a step: a step's arrays are chunk x footprint^2,
# and the footprint grows with the image side over the tile (a 64^3 volume at 8,192 pixels
# and tile 1: 512 x 1,000^2 pairs, about 13 GB); fewer blocks a step give the same min / max
PROJECT_PAIRS = 1 << 22
DUMMY_LIMIT = -(1 << 19)  # block corners below this are padding (volren.scene.DUMMY_BLOCK)


def block_rows(cells: int) -> int:
    """Rows of the block list for a volume whose block level has ``cells`` cells: one per
    cell, rounded up to a multiple of :data:`BLOCK_CHUNK` (fixed per volume shape)."""
    cells = max(int(cells), 1)
    return cells if cells <= BLOCK_CHUNK else -(-cells // BLOCK_CHUNK) * BLOCK_CHUNK


def project_blocks(
    blocks: Any,
    block_size: int,
    cam: Mapping[str, Any],
    vol_shape: tuple[int, int, int],
    width: int,
    height: int,
    tile: int,
    footprint: int,
    xp: ModuleType = jnp,
) -> tuple[Any, Any, Any]:
    """Per tile, the sample range ``[kmin, kmax]`` that can meet an occupied block.

    Orthographic views only (the caller ignores the result for perspective ones).  Each
    occupied block (its box ``[lo, lo + block_size]`` clipped to the volume) is projected
    through its 8 corners; the tiles its pixel bounding box touches take the min / max of
    the corners' sample depths.  Tiles no block touches get ``kmin = +inf``.  ``cam``: the
    camera's float32 parameters (:meth:`volren.camera.Camera.params`); returns ``(kmin,
    kmax)`` float32 (tiles,) and ``overflow`` bool (): a block's projection was wider than
    ``footprint`` tiles (:func:`block_footprint`; the caller then traces every tile).

    ``blocks`` holds the occupied blocks first, then far-away dummies (volren.scene), in
    a fixed number of rows per volume shape (a multiple of :data:`BLOCK_CHUNK`), so a new
    transfer function never changes the kernel's shapes.  Only the chunks that hold
    occupied blocks are projected (a loop with a data-dependent trip count), so the
    padding costs nothing per frame; min and max do not depend on the order, so the
    result is the same as projecting every row at once (chunks of fewer blocks where the
    footprint is wide: :data:`PROJECT_PAIRS`).  ``xp=np`` (the host replay) projects the
    rows it is given all at once.
    """
    ty, tx = -(-height // tile), -(-width // tile)
    hi = xp.asarray([s - 1 for s in vol_shape], f32)
    cs = xp.asarray(CORNERS, f32)[:, ::-1] * block_size  # (8, 3) as (dx, dy, dz)
    origin, u, v, w = (xp.asarray(cam[k], f32) for k in ("origin", "u", "v", "w"))
    a = xp.arange(footprint, dtype=xp.int32)

    def project(blk: Any, acc: tuple[Any, Any, Any]) -> tuple[Any, Any, Any]:
        lo, hi_k, overflow = acc
        corners = xp.minimum(blk.astype(f32)[:, None, :] + cs[None], hi)  # (chunk, 8, 3)
        rel = corners - origin
        # float32 products, not TF32 (JAX's default on recent GPUs): its 10-bit mantissa
        # moves a corner by up to ~0.05 pixel or sample, far past the 1e-3 margins that
        # decide the tiles it touches and the rays' first and last samples
        ci = exact_matmul(rel, u, xp) / exact_matmul(u, u, xp)
        cj = exact_matmul(rel, v, xp) / exact_matmul(v, v, xp)
        ck = exact_matmul(rel, w, xp) / xp.asarray(cam["step"], f32)
        tx0 = xp.floor(xp.ceil(xp.min(ci, 1) - 1e-3) / tile).astype(xp.int32)
        tx1 = xp.floor(xp.floor(xp.max(ci, 1) + 1e-3) / tile).astype(xp.int32)
        ty0 = xp.floor(xp.ceil(xp.min(cj, 1) - 1e-3) / tile).astype(xp.int32)
        ty1 = xp.floor(xp.floor(xp.max(cj, 1) + 1e-3) / tile).astype(xp.int32)
        kmin, kmax = xp.min(ck, 1), xp.max(ck, 1)
        yy = ty0[:, None, None] + a[None, :, None]
        xx = tx0[:, None, None] + a[None, None, :]
        ok = (yy <= ty1[:, None, None]) & (xx <= tx1[:, None, None]) & (yy >= 0) & (xx >= 0) & (yy < ty) & (xx < tx)
        idx = xp.where(ok, yy * tx + xx, ty * tx).reshape(-1)  # (ty * tx: no tile, dropped)
        shape = (blk.shape[0], footprint, footprint)
        lo = _scatter(lo, idx, xp.broadcast_to(kmin[:, None, None], shape).reshape(-1), "min", xp)
        hi_k = _scatter(hi_k, idx, xp.broadcast_to(kmax[:, None, None], shape).reshape(-1), "max", xp)
        # a block wider than the static footprint would be cut off: report it, trace all
        overflow = overflow | xp.any((ty1 - ty0 >= footprint) | (tx1 - tx0 >= footprint))
        return lo, hi_k, overflow

    if xp is np:
        empty = (np.full(ty * tx, np.inf, f32), np.full(ty * tx, -np.inf, f32), np.asarray(False))
        return project(np.asarray(blocks), empty)
    rows = blocks.shape[0]
    chunk = max(1, min(BLOCK_CHUNK, rows, PROJECT_PAIRS // footprint**2))
    n_real = jnp.sum(blocks[:, 0] > DUMMY_LIMIT)
    n_chunks = jnp.maximum((n_real + chunk - 1) // chunk, 1)

    def step(i: jax.Array, acc: tuple[jax.Array, jax.Array, jax.Array]) -> tuple[jax.Array, jax.Array, jax.Array]:
        # (a last chunk past the end starts earlier: its rows again, which min / max ignore)
        return project(lax.dynamic_slice_in_dim(blocks, i * chunk, chunk, 0), acc)

    init = (jnp.full(ty * tx, jnp.inf, f32), jnp.full(ty * tx, -jnp.inf, f32), jnp.asarray(False))
    return lax.fori_loop(0, n_chunks, step, init)


def _scatter(acc: Any, idx: Any, values: Any, op: str, xp: ModuleType) -> Any:
    """``acc`` with ``acc[idx] = op(acc[idx], values)`` (``op``: "min" or "max") for every
    entry in order; indices past the end are dropped."""
    if xp is np:
        out = np.append(acc, acc.dtype.type(0))  # the last entry takes the dropped ones
        (np.minimum if op == "min" else np.maximum).at(out, idx, values)
        return out[:-1]
    at = acc.at[idx]
    return at.min(values, mode="drop") if op == "min" else at.max(values, mode="drop")
