"""JIT-compiled ray marching: octree leaps, trilinear resampling, compositing, in packets.

One call renders one frame (:func:`render_frame`; :func:`render_adaptive_frame` runs every
refinement level of adaptive sampling in the same call).  Its inputs are three named
structures: :class:`SceneArrays` (the prepared volume on the device), :class:`View` (the
camera, shading table, thresholds, switches and tile choice of this frame: traced, so a
new view never recompiles) and :class:`Config` (frozen and hashable: image size, tile,
pool, packet, volume shape ...: static, each new value compiles once).

Devices and layout.  With ``Config.n_dev`` devices (``shard_map``) device ``d`` owns the
tiles ``d, d + n_dev, ...`` and every per-pixel array of the frame lives on it in a
tile-major layout of its own (:func:`local_layout`: its ``j``-th tile's pixels in scan-line
order at ``j * tile**2 ...``): each device sets up the rays of its own pixels only, traces
them with its own pool and sums its own tiles' work, and no per-pixel rows cross devices
(adaptive frames exchange only each level's corner values).  The host puts the rows in
image order (:func:`to_image`, :func:`tiles_to_grid`).

The loop.  The rays of the device's tiles that can meet an occupied octree block (tiles
that see none are dropped before the kernel, and each ray starts and ends at the first
and last sample that can meet one) form a queue in tile order.  A pool of
``Config.slots`` ray slots marches them in one ``lax.while_loop``; one iteration is

1. :func:`refill`: slots whose ray has finished take the next rays of the queue;
2. :func:`pre_leap` (``Config.pre_leaps`` times): a slot whose sample lies in an empty
   octree cube leaps past it (one look-up in :attr:`volren.octree.Octree.empty_level`
   gives the largest empty cube around the cell: the result of the paper's descent);
3. :func:`locate_packet`: the next ``Config.packet`` (K) consecutive sample positions of
   every slot, their corner cells and the octree's verdict at each, in one gather;
4. :func:`resample`: the 8 packed voxels of all K positions (4 gathers of 2-voxel
   slices), opacity and shade (x colour) trilinearly interpolated and depth-cued, for
   every lane;
5. :func:`advance`: the ray's own chain through the packet, lane by lane: a lane the
   chain reaches either leaps (empty cell: to the first sample past its empty cube, which
   may lie beyond the packet) or is composited front to back; the chain stops at the
   packet's end, the ray's last sample, or once opacity passes the cutoff;
6. :func:`retire`: finished rays write their colour and counters; their slots are free.

Steps 3-5 do the work of up to K sequential steps with a fixed number of XLA operations,
each K times wider; lanes the chain does not reach (past a leap, past the ray's end) are
computed and discarded.  On XLA:CPU the per-lane work (gathers cost 3-5 ns an element)
grows with K about as fast as the per-operation overhead shrinks, so K = 2 is best for
the full pool and longer packets pay only in the small tail pool (bench/README.md).

Fusion.  XLA:CPU fuses a producer into each of its consumers and recomputes it there,
and ``lax.optimization_barrier`` does not stop it.  So the packet is loop-carried (step 3
runs at the end of the previous iteration and the gathers read materialised arrays), and
the chain's per-slot results pass through :func:`fence` before they feed both the loop
state and :func:`retire`'s output rows.  Every ray is computed by the same element-wise
operations, lane by lane in the order of its samples, whatever slot, packet boundary or
iteration it lands in, so the image and the counters do not depend on tile order, tile
size, pool size or packet size.  Once the queue is empty and at most ``1/TAIL_SHRINK`` of
the pool is live, the live rays move to a pool that much smaller, with ``TAIL_PACKET``
times longer packets, for the longest rays' tail.

Static (recompiles): everything in :class:`Config`.  Traced: everything in
:class:`View` and :class:`SceneArrays` (a new transfer function of the same volume shape
recompiles nothing unless its padded block list changes length: see
:func:`volren.scene.scene_from_classified`), the pixel mask and the adaptive rule.

Packed voxel layout (uint32, x fastest, index ``(z * my + y) * mx + x``): bits 0-7
opacity (0-255), bits 8-20 the 13-bit normal code, bits 21-28 the colour index
(:func:`volren.scene.pack_voxels`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache, partial
from functools import reduce as functools_reduce
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.sharding import Mesh, PartitionSpec as P

from .camera import pixel_ray_axes

# A leap lands on ceil(exit - LEAP_EPS): a sample this close before the cube's exit face
# is visited once more rather than risk skipping one just past it (float32 positions of
# a few hundred voxels carry ~1e-4 of error).
LEAP_EPS = 2e-3
# Once the queue is empty and at most 1/TAIL_SHRINK of the pool is live, the live rays
# move to a pool that much smaller.
TAIL_SHRINK = 8
# ... and take packets this many times longer.
TAIL_PACKET = 4
# Pools hold a multiple of this many slots: XLA:CPU compiles a pool of one slot (arrays of
# shape (1,)) with other contractions into fused multiply-adds than a vectorised one, which
# changed pixels by an ulp; at multiples of 8 every pool size gives the same bits (tested).
POOL_QUANTUM = 8


def pool_size(slots: int) -> int:
    """``slots`` rounded up to a positive multiple of :data:`POOL_QUANTUM`."""
    return max(POOL_QUANTUM, -(-int(slots) // POOL_QUANTUM) * POOL_QUANTUM)
f32 = jnp.float32


# -- the kernel's inputs ---------------------------------------------------------------------
class SceneArrays(NamedTuple):
    """The prepared volume on the device (:attr:`volren.scene.Scene.arrays`)."""

    packed: jax.Array  # uint32 (mx*my*mz,) packed voxels, x fastest
    empty_level: jax.Array  # int8 ((mx-1)*(my-1)*(mz-1),) largest empty octree level per cell, -1 occupied
    colour_lut: jax.Array  # float32 (256, 3) base colour per colour index
    blocks: jax.Array  # int32 (nb, 3) lower corners of the occupied blocks (Config.block_size voxels)
    values: jax.Array  # uint8 (mx*my*mz,) data on 0-255, x fastest: what Config.mip projects


class CameraParams(NamedTuple):
    """A camera as traced values (:meth:`volren.camera.Camera.params`, float32)."""

    origin: jax.Array  # (3,) plane point of pixel (0, 0)
    u: jax.Array  # (3,) per column
    v: jax.Array  # (3,) per row
    w: jax.Array  # (3,) unit view direction
    eye: jax.Array  # (3,) centre of projection (perspective)
    persp: jax.Array  # () > 0 for perspective
    step: jax.Array  # () sample spacing, voxels
    kmax: jax.Array  # () int32 last sample index


class View(NamedTuple):
    """Everything about one frame that is traced (no recompilation when it changes)."""

    cam: CameraParams
    table: jax.Array  # float32 (8192,) shade per normal code, 0-255 scale
    cutoff: jax.Array  # () stop once accumulated opacity exceeds it (> 1: never)
    octree: jax.Array  # () bool: leap over empty octree cubes
    clamp: jax.Array  # (3,) upper clamp of sample coordinates
    cue: jax.Array  # () depth-cue strength
    cue_depth: jax.Array  # () depth (voxels) at which the cue reaches 1 - cue
    skip_tiles: jax.Array  # () bool: drop tiles that see no occupied block, clip rays to blocks
    round8: jax.Array  # () bool: colour rounded to 8 bits (the C reference's pixels)
    tile_order: jax.Array  # int32 (tiles,) order in which tiles enter the queue
    tile_mask: jax.Array  # bool (tiles,) tiles to trace
    # Each ray's first and last sample inside the box, decided on the host in float64
    # (:func:`volren.camera.box_samples`, the reference's arithmetic): float32 clipping
    # took one sample outside the box on near-axis rays.  Used where ``host_clip``; the
    # C-reference mode keeps the C code's own float32 clipping (host_clip False).
    k_box: jax.Array  # int32 (2, npix)
    host_clip: jax.Array  # () bool


class AdaptiveRule(NamedTuple):
    """When an adaptive region splits (traced)."""

    threshold: jax.Array  # () colour difference, 0-255 scale; <= 0 splits every region
    ge: jax.Array  # () bool: split at >= (the C reference) instead of > (the paper)
    round8: jax.Array  # () bool: compare 8-bit corner values


@dataclass(frozen=True)
class Config:
    """The static configuration of a compiled kernel (hashable; each new value compiles)."""

    width: int
    height: int
    tile: int
    slots: int  # ray slots per device
    vol_shape: tuple[int, int, int]  # working volume (mx, my, mz)
    top: int  # octree root level
    coloured: bool  # three colour channels (else one grey channel)
    block_size: int  # side of the projected occupied blocks, voxels
    footprint: int  # tiles a side that one block's projection can touch
    pre_leaps: int = 1  # leap-only sub-steps per iteration
    packet: int = 4  # consecutive samples per slot per iteration
    n_dev: int = 1  # devices sharing the frame (shard_map over tile parity)
    wmax: int = 0  # adaptive region side (render_adaptive_frame only)
    mip: bool = False  # maximum-intensity projection of SceneArrays.values instead of compositing

    @property
    def npix(self) -> int:
        return self.width * self.height

    @property
    def channels(self) -> int:
        return 3 if self.coloured else 1

    @property
    def n_tiles(self) -> int:
        return -(-self.height // self.tile) * -(-self.width // self.tile)

    @property
    def local_tiles(self) -> int:
        """Tiles per device: device ``d`` holds tiles ``d, d + n_dev, ...`` (padded)."""
        return -(-self.n_tiles // self.n_dev)

    @property
    def n_local(self) -> int:
        """Pixels per device in its tile-major layout (:func:`local_layout`)."""
        return self.local_tiles * self.tile * self.tile


# -- geometry helpers ------------------------------------------------------------------------
def tile_pixels(width: int, height: int, tile: int) -> np.ndarray:
    """(tiles, tile*tile) int32 pixel indices of each tile in scan-line order.

    Pixels of edge tiles that fall outside the image hold ``width * height``.
    """
    ty, tx = -(-height // tile), -(-width // tile)
    r = np.arange(tile)
    rows = (np.arange(ty)[:, None, None, None] * tile + r[None, None, :, None])  # ty,1,t,1
    cols = (np.arange(tx)[None, :, None, None] * tile + r[None, None, None, :])  # 1,tx,1,t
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


def to_image(rows, cfg: "Config") -> np.ndarray:
    """Rows of the devices' layouts concatenated (``(n_dev * n_local, ...)``, as the kernels
    return them) -> host array ``(height, width, ...)`` in image order."""
    a = np.asarray(rows)
    idx = image_index(cfg.width, cfg.height, cfg.tile, cfg.n_dev)
    # np.take: several times faster than fancy indexing on rows
    return np.take(a, idx, axis=0).reshape((cfg.height, cfg.width) + a.shape[1:])


def tiles_to_grid(rows, cfg: "Config") -> np.ndarray:
    """Per-tile rows of the devices (``(n_dev * local_tiles, ...)``) -> ``(tiles_y, tiles_x, ...)``."""
    a = np.asarray(rows)
    t = np.arange(cfg.n_tiles)
    a = np.take(a, (t % cfg.n_dev) * cfg.local_tiles + t // cfg.n_dev, axis=0)
    return a.reshape((-(-cfg.height // cfg.tile), -(-cfg.width // cfg.tile)) + a.shape[1:])


def prefix_count(mask):
    """Inclusive running count of a bool vector (int32, same length), by small matrix
    products on blocks of 64 (exact in float32 below 2**24; XLA:CPU's cumsum is a
    reduce-window, 3-4x slower on a pool's 2,048 slots)."""
    return _running_sum(mask.astype(f32)).astype(jnp.int32)


def _running_sum(x):
    """Inclusive running sum of a float32 vector of small non-negative integers."""
    n, b = x.shape[0], 64
    if n <= b:
        return jnp.tril(jnp.ones((n, n), f32)) @ x
    rows = -(-n // b)
    within = jnp.pad(x, (0, rows * b - n)).reshape(rows, b) @ jnp.triu(jnp.ones((b, b), f32))
    totals = within[:, -1]
    within = within + (_running_sum(totals) - totals)[:, None]
    return within.reshape(-1)[:n]


# Trilinear corners (dz, dy, dx), in the order of _corner_offsets and _weights.
CORNERS = tuple((dz, dy, dx) for dz in (0, 1) for dy in (0, 1) for dx in (0, 1))


def _corner_offsets(mx: int, my: int) -> np.ndarray:
    return np.array([dz * mx * my + dy * mx + dx for dz, dy, dx in CORNERS], np.int32)


def corner_weights(fr):
    """Trilinear weights of the 8 corners, in CORNERS order, for fractions (fx, fy, fz)."""
    wx = (1.0 - fr[0], fr[0])
    wy = (1.0 - fr[1], fr[1])
    wz = (1.0 - fr[2], fr[2])
    return [wz[dz] * wy[dy] * wx[dx] for dz, dy, dx in CORNERS]


def corner_cell(points, clamp_hi, vol_shape):
    """Clamp sample points (per-axis arrays) and find their corner cell and fractions.

    Coordinates are clamped to ``[0, clamp_hi]``; the corner cell is ``min(floor, n - 2)``
    so a point on a far face interpolates exactly (fraction 1).  Returns the clamped
    points, the cell (per-axis int32) and the fractions.
    """
    pc = [jnp.clip(points[ax], 0.0, clamp_hi[ax]) for ax in range(3)]
    i0 = [jnp.minimum(jnp.floor(pc[ax]).astype(jnp.int32), vol_shape[ax] - 2) for ax in range(3)]
    fr = [pc[ax] - i0[ax].astype(pc[ax].dtype) for ax in range(3)]
    return pc, i0, fr


def trilinear(values, shape, points):
    """Trilinear interpolation of a flat (x fastest) float field at points (B, 3).

    The same clamp, corner and weight rules as the kernels (:func:`corner_cell`,
    :func:`corner_weights`), with the clamp at the box ``[0, n-1]``.
    """
    mx, my, mz = shape
    pts = [points[:, ax] for ax in range(3)]
    _, i0, fr = corner_cell(pts, [mx - 1.0, my - 1.0, mz - 1.0], shape)
    base = (i0[2] * my + i0[1]) * mx + i0[0]
    out = 0.0
    for w, off in zip(corner_weights(fr), _corner_offsets(mx, my)):
        out = out + w * values[base + int(off)]
    return out


def block_footprint(block_size: int, pixel_spacing: float, tile: int) -> int:
    """Tiles a side that the projection of one occupied block can touch (static)."""
    extent = block_size * np.sqrt(3.0) / pixel_spacing  # widest projection, pixels
    return int(np.ceil(extent / tile)) + 1


BLOCK_CHUNK = 512  # occupied blocks projected per step of the loop in _project_blocks
DUMMY_LIMIT = -(1 << 19)  # block corners below this are padding (volren.scene.DUMMY_BLOCK)


def block_rows(cells: int) -> int:
    """Rows of the block list for a volume whose block level has ``cells`` cells: one per
    cell, rounded up to a multiple of :data:`BLOCK_CHUNK` (fixed per volume shape)."""
    cells = max(int(cells), 1)
    return cells if cells <= BLOCK_CHUNK else -(-cells // BLOCK_CHUNK) * BLOCK_CHUNK


def _project_blocks(blocks, block_size, cam, vol_shape, width, height, tile, footprint):
    """Per tile, the sample range ``[kmin, kmax]`` that can meet an occupied block.

    Orthographic views only (the caller ignores the result for perspective ones).  Each
    occupied block (its box ``[lo, lo + block_size]`` clipped to the volume) is projected
    through its 8 corners; the tiles its pixel bounding box touches take the min / max of
    the corners' sample depths.  Tiles no block touches get ``kmin = +inf``.

    ``blocks`` holds the occupied blocks first, then far-away dummies (volren.scene), in
    a fixed number of rows per volume shape (a multiple of :data:`BLOCK_CHUNK`), so a new
    transfer function never changes the kernel's shapes.  Only the chunks that hold
    occupied blocks are projected (a loop with a data-dependent trip count), so the
    padding costs nothing per frame; min and max do not depend on the order, so the
    result is the same as projecting every row at once.
    """
    ty, tx = -(-height // tile), -(-width // tile)
    hi = jnp.asarray([s - 1 for s in vol_shape], f32)
    cs = jnp.asarray(CORNERS, f32)[:, ::-1] * block_size  # (8, 3) as (dx, dy, dz)
    origin, u, v, w = (jnp.asarray(getattr(cam, k), f32) for k in ("origin", "u", "v", "w"))
    a = jnp.arange(footprint, dtype=jnp.int32)
    rows = blocks.shape[0]
    chunk = min(BLOCK_CHUNK, rows)
    n_real = jnp.sum(blocks[:, 0] > DUMMY_LIMIT)
    n_chunks = jnp.maximum((n_real + chunk - 1) // chunk, 1)

    def project(i, acc):
        lo, hi_k, overflow = acc
        blk = lax.dynamic_slice_in_dim(blocks, i * chunk, chunk, 0)
        corners = jnp.minimum(blk.astype(f32)[:, None, :] + cs[None], hi)  # (chunk, 8, 3)
        rel = corners - origin
        ci = rel @ u / jnp.dot(u, u)
        cj = rel @ v / jnp.dot(v, v)
        ck = rel @ w / jnp.asarray(cam.step, f32)
        tx0 = jnp.floor(jnp.ceil(jnp.min(ci, 1) - 1e-3) / tile).astype(jnp.int32)
        tx1 = jnp.floor(jnp.floor(jnp.max(ci, 1) + 1e-3) / tile).astype(jnp.int32)
        ty0 = jnp.floor(jnp.ceil(jnp.min(cj, 1) - 1e-3) / tile).astype(jnp.int32)
        ty1 = jnp.floor(jnp.floor(jnp.max(cj, 1) + 1e-3) / tile).astype(jnp.int32)
        kmin, kmax = jnp.min(ck, 1), jnp.max(ck, 1)
        yy = ty0[:, None, None] + a[None, :, None]
        xx = tx0[:, None, None] + a[None, None, :]
        ok = (yy <= ty1[:, None, None]) & (xx <= tx1[:, None, None]) & (yy >= 0) & (xx >= 0) \
            & (yy < ty) & (xx < tx)
        idx = jnp.where(ok, yy * tx + xx, ty * tx).reshape(-1)
        shape = (chunk, footprint, footprint)
        lo = lo.at[idx].min(jnp.broadcast_to(kmin[:, None, None], shape).reshape(-1), mode="drop")
        hi_k = hi_k.at[idx].max(jnp.broadcast_to(kmax[:, None, None], shape).reshape(-1), mode="drop")
        # a block wider than the static footprint would be cut off: report it, trace all
        overflow = overflow | jnp.any((ty1 - ty0 >= footprint) | (tx1 - tx0 >= footprint))
        return lo, hi_k, overflow

    init = (jnp.full(ty * tx, jnp.inf, f32), jnp.full(ty * tx, -jnp.inf, f32), jnp.asarray(False))
    return lax.fori_loop(0, n_chunks, project, init)


# -- per-frame set-up -------------------------------------------------------------------------
class Rays(NamedTuple):
    """This device's pixels' rays, set up once per frame (NL = Config.n_local pixels in the
    device's tile-major layout, :func:`local_layout`)."""

    start: tuple  # 3 x float32 (NL,) ray start per axis (structure of arrays)
    direc: tuple  # 3 x float32 (NL,) unit direction
    k0: jax.Array  # int32 (NL,) first sample worth taking (box and blocks)
    k1: jax.Array  # int32 (NL,) last one
    hit: jax.Array  # bool (NL,) the ray meets the volume box (False past the image edge)
    candidate: jax.Array  # bool (NL,) worth tracing: meets the box and an occupied block
    pixel: jax.Array  # int32 (NL,) the pixel's index in the image (npix past its edge)
    pix_tile: jax.Array  # int32 (NL,) the pixel's tile (clamped to the last one past the end)
    tiles_seen: jax.Array  # bool (tiles,) tiles that see an occupied block (every device: all)
    overflow: jax.Array  # bool () a block's projection was wider than Config.footprint


def _device(part):
    """This device's index among those sharing the frame (0 on one device)."""
    return 0 if part is None else lax.axis_index("d")


def frame_rays(scene: SceneArrays, view: View, cfg: Config, part=None) -> Rays:
    """Rays of this device's pixels, clipped to the box and (orthographic views) to the blocks."""
    width, height, tile = cfg.width, cfg.height, cfg.tile
    layout = local_layout(width, height, tile, cfg.n_dev)
    pixel = jnp.asarray(layout)[_device(part)]
    inside = pixel < cfg.npix
    j, i = jnp.divmod(pixel, width)
    # always true at run time, unknown to the compiler: what fence needs
    known = jnp.asarray(view.cam.kmax, jnp.int32) > jnp.iinfo(jnp.int32).min
    # materialised once: XLA would otherwise recompute the whole clip (~180 operations a
    # pixel, divisions included) inside each of its consumers below
    start, direc, k0, k1 = fence(pixel_ray_axes(view.cam._asdict(), i, j, cfg.vol_shape, jnp, f32), known)
    host = jnp.asarray(view.host_clip, bool)
    pix = jnp.minimum(pixel, cfg.npix - 1)
    k0 = jnp.where(host, view.k_box[0][pix], k0)
    k1 = jnp.where(host, view.k_box[1][pix], k1)
    hit = inside & (k0 <= k1)
    tiles_x = -(-width // tile)
    pix_tile = jnp.minimum((j // tile) * tiles_x + i // tile, cfg.n_tiles - 1)
    kmin_t, kmax_t, overflow = _project_blocks(scene.blocks, cfg.block_size, view.cam, cfg.vol_shape,
                                               width, height, tile, cfg.footprint)
    use_blocks = jnp.asarray(view.skip_tiles, bool) & (jnp.asarray(view.cam.persp) == 0) & ~overflow
    sees = jnp.where(use_blocks, kmin_t <= kmax_t, True)
    k0 = jnp.where(use_blocks, jnp.maximum(k0, jnp.ceil(kmin_t[pix_tile] - LEAP_EPS).astype(jnp.int32)), k0)
    k1 = jnp.where(use_blocks, jnp.minimum(k1, jnp.floor(kmax_t[pix_tile] + LEAP_EPS).astype(jnp.int32)), k1)
    k0, k1, hit = fence((k0, k1, hit), known)
    return Rays(start=start, direc=direc, k0=k0, k1=k1, hit=hit,
                candidate=hit & sees[pix_tile] & (k0 <= k1), pixel=pixel, pix_tile=pix_tile,
                tiles_seen=sees, overflow=overflow)


class Queue(NamedTuple):
    """The rays to trace, in tile order: local pixel indices, the first ``n`` valid."""

    rays: jax.Array  # int32 (n_local,)
    n: jax.Array  # int32 ()


def compact(valid, values, fill):
    """``values[valid]`` first, in order, then ``fill``: (same length,) and the count."""
    rank = prefix_count(valid) - 1
    n = valid.shape[0]
    out = jnp.full(n, fill, values.dtype).at[jnp.where(valid, rank, n)].set(values, mode="drop")
    return out, rank[-1] + 1


def tile_order_pixels(view: View, cfg: Config, pattern, part=None):
    """This device's pixels at the within-tile offsets ``pattern`` (static int array, scan-line
    offsets in a tile), tile by tile in the order of ``view.tile_order``: local indices
    (local_tiles * len(pattern),), ``>= n_local`` where the device has no such tile."""
    nd, nt, t2 = cfg.n_dev, cfg.local_tiles, cfg.tile * cfg.tile
    order = jnp.asarray(view.tile_order, jnp.int32)
    # this device's tiles in the frame's tile order, as local tile indices (nt: none)
    mine, _ = compact(order % nd == _device(part), order // nd, nt)
    mine = mine[:nt]  # (the device holds at most nt tiles: the rest is fill)
    return (mine[:, None] * t2 + jnp.asarray(pattern, jnp.int32)[None, :]).reshape(-1)


def make_queue(rays: Rays, view: View, cfg: Config, tile_mask, pixel_mask, part=None) -> Queue:
    """Queue this device's candidate rays of ``tile_mask`` (bool (tiles,)) and
    ``pixel_mask`` (bool (n_local,), the device's layout), in the order of ``view.tile_order``."""
    t2 = cfg.tile * cfg.tile
    local = tile_order_pixels(view, cfg, np.arange(t2), part)
    want = rays.candidate & tile_mask[rays.pix_tile] & pixel_mask
    n_local = cfg.n_local
    valid = (local < n_local) & want[jnp.minimum(local, n_local - 1)]
    queue, n = compact(valid, local, 0)
    return Queue(queue, n)


class March(NamedTuple):
    """The frame's constants that every step reads (built once per traced call)."""

    packed: jax.Array
    empty_level: jax.Array
    values: jax.Array
    colour_rows: tuple  # 3 x float32 (256,): per-channel rows gather faster than (256, 3) rows
    table: jax.Array
    step: jax.Array
    cutoff: jax.Array
    use_octree: jax.Array
    clamp_hi: jax.Array
    cue_k: jax.Array  # depth cue per sample index
    unit_step: jax.Array  # bool: step == 1 voxel (no opacity correction)
    # largest sample opacity: 1 in the default mode (eight float32 trilinear weights can sum
    # to 1 + an ulp, and alpha 1.0000001 made 1 - alpha negative); inf in the C reference's
    # (its code does not clamp: its images stay bit-identical)
    a_max: jax.Array


def march_constants(scene: SceneArrays, view: View) -> March:
    step = jnp.asarray(view.cam.step, f32)
    lut = scene.colour_lut.T
    return March(packed=scene.packed, empty_level=scene.empty_level, values=scene.values,
                 colour_rows=(lut[0], lut[1], lut[2]),
                 table=view.table, step=step, cutoff=jnp.asarray(view.cutoff, f32),
                 use_octree=jnp.asarray(view.octree, bool), clamp_hi=jnp.asarray(view.clamp, f32),
                 cue_k=jnp.asarray(view.cue, f32) * step / jnp.asarray(view.cue_depth, f32),
                 unit_step=step == 1,
                 a_max=jnp.where(jnp.asarray(view.round8, bool), jnp.inf, 1.0).astype(f32))


# -- the ray pool ----------------------------------------------------------------------------
class Pool(NamedTuple):
    """Loop state: the pool's slots (S of them) and the frame's output rows."""

    rid: jax.Array  # int32 (S,) the slot's ray (local pixel index); n_local: the slot is free
    k: jax.Array  # int32 (S,) next sample index to examine
    k1: jax.Array  # int32 (S,) the ray's last sample index
    o: tuple  # 3 x float32 (S,) ray start
    d: tuple  # 3 x float32 (S,) unit direction
    c: tuple  # channels x float32 (S,) accumulated colour, 0-255 scale, premultiplied
    a: jax.Array  # float32 (S,) accumulated opacity
    ns: jax.Array  # int32 (S,) samples interpolated
    nv: jax.Array  # int32 (S,) octree nodes examined
    nk: jax.Array  # int32 (S,) descents ending in an empty node (leaps)
    qptr: jax.Array  # int32 () next queue entry
    iters: jax.Array  # int32 () loop iterations
    out: jax.Array  # float32 (n_local, 8) rows of finished rays (see retire)


def empty_pool(slots: int, channels: int, out) -> Pool:
    z = lambda dt: jnp.zeros(slots, dt)  # noqa: E731
    npix = out.shape[0]
    return Pool(rid=jnp.full(slots, npix, jnp.int32), k=z(jnp.int32), k1=z(jnp.int32),
                o=(z(f32),) * 3, d=(z(f32),) * 3, c=(z(f32),) * channels, a=z(f32), ns=z(jnp.int32),
                nv=z(jnp.int32), nk=z(jnp.int32), qptr=jnp.int32(0), iters=jnp.int32(0), out=out)


def refill(pool: Pool, rays: Rays, queue: Queue) -> Pool:
    """Free slots take the next rays of the queue (in slot order), their state reset."""
    npix = pool.out.shape[0]
    free = pool.rid >= npix
    rank = prefix_count(free) - 1
    qi = pool.qptr + rank
    take = free & (qi < queue.n)
    new = queue.rays[jnp.minimum(qi, queue.rays.shape[0] - 1)]
    get = lambda a: a.at[new].get(mode="promise_in_bounds")  # noqa: E731
    pick = lambda fresh, old: jnp.where(take, fresh, old)  # noqa: E731
    zero = lambda old: jnp.where(take, jnp.zeros_like(old), old)  # noqa: E731
    pool = pool._replace(
        rid=pick(new, pool.rid), k=pick(rays.k0[new], pool.k), k1=pick(rays.k1[new], pool.k1),
        o=tuple(pick(get(rays.start[ax]), pool.o[ax]) for ax in range(3)),
        d=tuple(pick(get(rays.direc[ax]), pool.d[ax]) for ax in range(3)),
        c=tuple(zero(c) for c in pool.c), a=zero(pool.a), ns=zero(pool.ns), nv=zero(pool.nv),
        nk=zero(pool.nk), qptr=pool.qptr + jnp.sum(take, dtype=jnp.int32))
    # Materialise the refilled state: otherwise XLA fuses the refill into every consumer
    # below and recomputes it once per gathered corner.
    return lax.optimization_barrier(pool)


def locate(k, o, d, m: March, cfg: Config):
    """Sample positions ``o + k * step * d`` (any shape), their corner cells, fractions and
    the octree's verdict: ``(kf, p, fr, i0, lvl)``, ``lvl`` = largest empty level, -1 occupied."""
    mx, my, _ = cfg.vol_shape
    kf = k.astype(f32)
    ks = kf * m.step
    p = [o[ax] + ks * d[ax] for ax in range(3)]
    _, i0, fr = corner_cell(p, m.clamp_hi, cfg.vol_shape)
    cell = (i0[2] * (my - 1) + i0[1]) * (mx - 1) + i0[0]
    lvl = jnp.where(m.use_octree, m.empty_level.at[cell].get(mode="promise_in_bounds").astype(jnp.int32), -1)
    return kf, p, fr, i0, lvl


def leap_to(k, kf, p, i0, lvl, d, m: March):
    """First sample index past the empty cube of level ``lvl`` around cell ``i0`` (>= k + 1)."""
    lv = jnp.maximum(lvl, 0)
    size = (1 << lv).astype(f32)
    t_exit = jnp.inf
    for ax in range(3):
        lo = ((i0[ax] >> lv) << lv).astype(f32)
        bound = jnp.where(d[ax] > 0, lo + size, lo)
        tiny = jnp.abs(d[ax]) < 1e-12
        t_exit = jnp.minimum(t_exit, jnp.where(tiny, jnp.inf, (bound - p[ax]) / jnp.where(tiny, 1.0, d[ax])))
    k_exit = kf + t_exit / m.step
    return jnp.maximum(k + 1, jnp.ceil(k_exit - LEAP_EPS).astype(jnp.int32))


def descents(lvl, cfg: Config):
    """Octree nodes a descent from the root examines (see TileWork.cells_visited)."""
    return jnp.where(lvl >= 0, cfg.top - lvl + 1, cfg.top + 1)


def pre_leap(pool: Pool, m: March, cfg: Config) -> Pool:
    """A cheap leap-only step: slots whose sample lies in an empty cube leap past it."""
    npix = pool.out.shape[0]
    live = (pool.rid < npix) & (pool.k <= pool.k1)
    kf, p, _, i0, lvl = locate(pool.k, pool.o, pool.d, m, cfg)
    leap = live & (lvl >= 0)
    return pool._replace(k=jnp.where(leap, leap_to(pool.k, kf, p, i0, lvl, pool.d, m), pool.k),
                         nv=pool.nv + jnp.where(leap & m.use_octree, descents(lvl, cfg), 0),
                         nk=pool.nk + leap.astype(jnp.int32))


class Packet(NamedTuple):
    """The next K sample positions of every slot (arrays (K, S): lane-major, so that one
    lane of every slot is a contiguous row)."""

    kk: jax.Array  # int32 sample index of each lane: k, k + 1, ..., k + K - 1
    kf: jax.Array  # float32 the same
    base: jax.Array  # int32 packed index of the corner cell's (0, 0, 0) voxel
    fr: tuple  # 3 x float32 fractions in the cell
    lvl: jax.Array  # int32 octree verdict (-1: occupied, sample here)
    target: jax.Array  # int32 the chain's next sample index after this lane


def locate_packet(pool: Pool, m: March, cfg: Config) -> Packet:
    """The K lanes of every slot: positions, cells, octree verdicts and leap targets."""
    mx, my, _ = cfg.vol_shape
    kk = pool.k[None, :] + jnp.arange(cfg.packet, dtype=jnp.int32)[:, None]
    o = [a[None, :] for a in pool.o]
    d = [a[None, :] for a in pool.d]
    kf, p, fr, i0, lvl = locate(kk, o, d, m, cfg)
    target = jnp.where(lvl >= 0, leap_to(kk, kf, p, i0, lvl, d, m), kk + 1)
    base = (i0[2] * my + i0[1]) * mx + i0[0]
    return Packet(kk=kk, kf=kf, base=base, fr=tuple(fr), lvl=lvl, target=target)


_PAIR = lax.GatherDimensionNumbers(offset_dims=(1,), collapsed_slice_dims=(), start_index_map=(0,))


def _gather_pairs(values, index):
    """``(values[index], values[index + 1])`` as (N, 2): one gather of 2-element slices,
    about half the cost of two scalar gathers on XLA:CPU (one index computation)."""
    return lax.gather(values, index[:, None], _PAIR, slice_sizes=(2,),
                      mode=lax.GatherScatterMode.PROMISE_IN_BOUNDS)


def resample(pk: Packet, m: March, cfg: Config):
    """Trilinear opacity and shade (x colour) of every lane, depth-cued and step-corrected.

    Returns ``(a_s, c_s)``: opacity (K, S) and ``channels`` colour arrays (K, S) on the
    0-255 scale (premultiplied by opacity), before compositing."""
    mx, my, _ = cfg.vol_shape
    a_s = 0.0
    c_acc = [0.0] * cfg.channels
    shape = pk.base.shape
    base = pk.base.reshape(-1)
    weights = corner_weights(pk.fr)
    offsets = _corner_offsets(mx, my)
    if cfg.mip:  # the data value, trilinear, 0-255 scale (no shading, no opacity)
        value = 0.0
        for n in range(0, 8, 2):
            pair = _gather_pairs(m.values, base + int(offsets[n]))
            for x in range(2):
                value = value + weights[n + x] * pair[:, x].reshape(shape).astype(f32)
        return jnp.ones_like(value), [value] * cfg.channels
    for n in range(0, 8, 2):  # corners n and n + 1 differ only in x: one gather of 2 voxels
        pair = _gather_pairs(m.packed, base + int(offsets[n]))
        for x in range(2):
            v = pair[:, x].reshape(shape)
            wa = weights[n + x] * (v & 255).astype(f32)
            a_s = a_s + wa
            ws = wa * m.table.at[(v >> 8) & 8191].get(mode="promise_in_bounds")
            if cfg.coloured:
                ci = (v >> 21) & 255
                for ch in range(3):
                    c_acc[ch] = c_acc[ch] + ws * m.colour_rows[ch][ci]
            else:
                c_acc[0] = c_acc[0] + ws
    a_s = jnp.minimum(a_s / 255.0, m.a_max)
    cue_f = (1.0 - m.cue_k * pk.kf) / 255.0
    c_s = [c * cue_f for c in c_acc]

    def corrected(a):  # opacity for a step other than 1 voxel, and the colour factor
        # -expm1(step log1p(-a)), not 1 - (1 - a)^step: that cancels to an absolute error of an
        # ulp of 1 (2^-24), large against the tiny opacities of small steps
        a_corr = -jnp.expm1(m.step * jnp.log1p(-jnp.clip(a, 0.0, 1.0)))
        return a_corr, jnp.where(a > 0, a_corr / jnp.where(a > 0, a, 1.0), 0.0)

    # a branch on the traced step, so the power is not paid at the default 1 voxel
    a_s, scale = lax.cond(m.unit_step, lambda a: (a, jnp.ones_like(a)), corrected, a_s)
    return a_s, [c * scale for c in c_s]


def advance(pool: Pool, pk: Packet, a_s, c_s, m: March, cfg: Config):
    """Each ray's chain through its packet, lane by lane (see the module docstring).

    Returns the pool and the slots whose ray is done (bool (S,)) and stopped early."""
    npix = pool.out.shape[0]
    alive = pool.rid < npix
    going = alive
    cur, c, a = pool.k, list(pool.c), pool.a
    ns, nv, nk = pool.ns, pool.nv, pool.nk
    for j in range(cfg.packet):
        at = going & (cur == pk.kk[j]) & (cur <= pool.k1)
        lvl = pk.lvl[j]
        samp = at & (lvl < 0)
        if cfg.mip:  # the largest value along the ray; opacity 1 once it has a sample
            c = [jnp.where(samp, jnp.maximum(c[ch], c_s[ch][j]), c[ch]) for ch in range(cfg.channels)]
            a = jnp.where(samp, 1.0, a)
        else:
            trans = 1.0 - a
            c = [jnp.where(samp, c[ch] + c_s[ch][j] * trans, c[ch]) for ch in range(cfg.channels)]
            a = jnp.where(samp, a + a_s[j] * trans, a)
        nv = nv + jnp.where(at & m.use_octree, descents(lvl, cfg), 0)
        nk = nk + (at & (lvl >= 0)).astype(jnp.int32)
        ns = ns + samp.astype(jnp.int32)
        cur = jnp.where(at, pk.target[j], cur)
        going = going & ~(samp & (a > m.cutoff))
    stopped = alive & ~going
    done = stopped | (alive & (cur > pool.k1))
    early = stopped & (cur <= pool.k1)
    return pool._replace(k=cur, c=tuple(c), a=a, ns=ns, nv=nv, nk=nk), done, early


def retire(pool: Pool, done, early, cfg: Config) -> Pool:
    """Finished rays write their row of ``out`` -- colour x 3 (0-255 scale), opacity,
    samples, cells visited, cells skipped, stopped early -- and free their slot."""
    npix = pool.out.shape[0]
    cols = [pool.c[ch if cfg.coloured else 0] for ch in range(3)]
    rows = jnp.stack(cols + [pool.a, pool.ns.astype(f32), pool.nv.astype(f32), pool.nk.astype(f32),
                             early.astype(f32)], axis=1)
    return pool._replace(out=pool.out.at[jnp.where(done, pool.rid, npix)].set(rows, mode="drop"),
                         rid=jnp.where(done, npix, pool.rid), iters=pool.iters + 1)


def prepare(pool: Pool, rays: Rays, queue: Queue, m: March, cfg: Config):
    """Refill, leap-only steps, then locate the next packet of every slot.

    The packet is loop-carried state, so the next iteration's gathers read materialised
    arrays: computed in the same iteration, XLA would fuse the whole chain of producers
    (refill, leaps, positions) into each of the 8 gathers and recompute it per corner.
    """
    pool = refill(pool, rays, queue)
    for _ in range(cfg.pre_leaps):
        pool = pre_leap(pool, m, cfg)
    return pool, locate_packet(pool, m, cfg)


def fence(tree, pred):
    """``tree`` materialised: the result of a conditional (``pred`` is always true at run
    time but not known to the compiler), so XLA cannot fuse the computation of ``tree``
    into each of its consumers and recompute it there (``optimization_barrier`` does not
    stop that on XLA:CPU)."""
    return lax.cond(pred, lambda t: t, lambda t: jax.tree.map(jnp.zeros_like, t), tree)


def iteration(state, rays: Rays, queue: Queue, m: March, cfg: Config):
    """One loop iteration on ``(pool, packet)``: resample and advance the packet, retire
    finished rays, then :func:`prepare` the next packet."""
    pool, pk = state
    fenced = pool.iters >= 0
    # the samples feed every lane step of the chain: materialise them once
    a_s, c_s = fence(resample(pk, m, cfg), fenced)
    pool, done, early = advance(pool, pk, a_s, c_s, m, cfg)
    # the chain's results feed both the loop state and retire's rows: materialise them once
    k, c, a, ns, nv, nk, done, early = fence((pool.k, pool.c, pool.a, pool.ns, pool.nv, pool.nk, done, early),
                                             fenced)
    pool = pool._replace(k=k, c=c, a=a, ns=ns, nv=nv, nk=nk)
    return prepare(retire(pool, done, early, cfg), rays, queue, m, cfg)


def run_pool(rays: Rays, queue: Queue, m: March, cfg: Config, out, slots: int):
    """March every ray of ``queue`` to its end; their rows land in ``out`` (float32 (n_local, 8)).

    Returns ``(out, iterations)``.  Stage 1 runs the full pool until the queue is empty and
    at most ``slots / TAIL_SHRINK`` slots are live; then the live slots move into a pool
    that much smaller, which runs the longest rays to their end (tail iterations cost in
    proportion to the pool, not to the rays still live)."""
    npix = out.shape[0]  # a slot's rid == this: free
    body = lambda st: iteration(st, rays, queue, m, cfg)  # noqa: E731
    small = pool_size(slots // TAIL_SHRINK) if slots > POOL_QUANTUM else slots
    live = lambda p: jnp.sum(p.rid < npix, dtype=jnp.int32)  # noqa: E731
    state = lax.while_loop(lambda st: (st[0].qptr < queue.n) | (live(st[0]) > small), body,
                           prepare(empty_pool(slots, cfg.channels, out), rays, queue, m, cfg))
    if small == slots:
        return state[0].out, state[0].iters
    pool, _ = state
    keep = jnp.argsort(pool.rid >= npix, stable=True)[:small]  # live slots first
    pool = jax.tree.map(lambda v: v[keep] if getattr(v, "shape", ()) == (slots,) else v, pool)
    # The tail pool is small, so its iterations cost little more with longer packets, and
    # its longest rays then finish in fewer of them.  (A packet is a function of the pool
    # state alone, so it is simply located again at the new length.)
    tail = replace(cfg, packet=cfg.packet * TAIL_PACKET)
    body = lambda st: iteration(st, rays, queue, m, tail)  # noqa: E731
    pool, _ = lax.while_loop(lambda st: (st[0].qptr < queue.n) | jnp.any(st[0].rid < npix), body,
                             (pool, locate_packet(pool, m, tail)))
    return pool.out, pool.iters


# -- entry points ------------------------------------------------------------------------------
@partial(jax.jit, static_argnames=("cfg",))
def render_frame(scene: SceneArrays, view: View, pixel_mask, cfg: Config) -> dict:
    """Render one frame: the rays of ``pixel_mask`` (bool (height * width,)) in the tiles
    of ``view.tile_mask``.

    With ``cfg.n_dev > 1`` the frame runs on the first ``n_dev`` devices at once
    (``shard_map``; inputs replicated, e.g. committed with a replicated ``NamedSharding``):
    device ``d`` sets up, traces and sums the tiles ``t % n_dev == d`` with its own pool of
    ``cfg.slots``, in its own layout (:func:`local_layout`); no rows cross devices.

    Returns dict of per-pixel arrays in the devices' layouts concatenated (``n_dev *
    n_local`` rows; :func:`to_image` puts them in image order): ``rgba`` float32 (., 4)
    premultiplied linear colour and opacity (colour on the 0-1 scale), ``counters`` int32
    (., 4) per pixel (samples, cells visited, cells skipped, stopped early), ``hit`` bool
    traced rays that meet the volume box, ``traced`` bool; ``tile_sums`` int32
    (n_dev * local_tiles, 5) the counters and hits per tile (:func:`tiles_to_grid`); and
    ``iterations`` int32, ``tiles_seen`` bool (tiles,), ``block_overflow`` bool.
    """
    return _on_devices(_frame, (scene, view, pixel_mask), cfg, FRAME_LOCAL)


# outputs of the kernels that are per-pixel (or per-tile) rows of each device's layout
FRAME_LOCAL = ("rgba", "counters", "hit", "traced", "tile_sums")
ADAPTIVE_LOCAL = ("counters", "rgba", "traced", "level", "hit", "tile_sums")


def _on_devices(body, args, cfg: Config, local):
    """``body(*args, cfg, part)`` on one device, or on the first ``cfg.n_dev`` at once.

    With several devices the body runs under ``shard_map`` with every input replicated;
    ``part = n_dev`` tells it to set up and trace its share of the tiles.  The outputs named
    in ``local`` are the device's rows (concatenated over devices), the others replicated.
    """
    if cfg.n_dev == 1:
        return body(*args, cfg=cfg, part=None)
    mesh = Mesh(np.array(jax.devices()[:cfg.n_dev]), ("d",))

    def split(*a):  # (the device's rows, the replicated rest): one spec covers each part
        out = body(*a, cfg=cfg, part=cfg.n_dev)
        return {k: v for k, v in out.items() if k in local}, {k: v for k, v in out.items() if k not in local}

    rows, rest = jax.shard_map(split, mesh=mesh, in_specs=P(), out_specs=(P("d"), P()), check_vma=False)(*args)
    return {**rows, **rest}


def _trace(rays, view, m, cfg, part, pixel_mask, out):
    """Trace the rays of ``pixel_mask`` (this device's layout) in this device's tiles of
    ``view.tile_mask``; their rows land in ``out``.  Returns ``(out, iterations)``."""
    queue = make_queue(rays, view, cfg, view.tile_mask, pixel_mask, part)
    return run_pool(rays, queue, m, cfg, out, cfg.slots)


def _local_mask(mask, rays: Rays, cfg: Config):
    """A bool (npix,) image-order mask in this device's layout (False past the image edge)."""
    return mask[jnp.minimum(rays.pixel, cfg.npix - 1)] & (rays.pixel < cfg.npix)


def _frame(scene, view, pixel_mask, *, cfg, part):
    """The body of :func:`render_frame` (``part``: devices sharing it, or None)."""
    rays = frame_rays(scene, view, cfg, part)
    m = march_constants(scene, view)
    mask = _local_mask(jnp.asarray(pixel_mask, bool), rays, cfg)
    out, iters = _trace(rays, view, m, cfg, part, mask, jnp.zeros((cfg.n_local, 8), f32))
    iters = iters if part is None else lax.pmax(iters, "d")
    in_tiles = view.tile_mask[rays.pix_tile]
    traced = rays.candidate & in_tiles & mask  # every wanted ray was traced
    hit = rays.hit & mask & in_tiles
    counters = out[:, 4:8].astype(jnp.int32)
    return dict(rgba=_rgba(out, view), counters=counters, hit=hit, traced=traced,
                tile_sums=_tile_sums(cfg, counters, hit),
                iterations=iters, tiles_seen=rays.tiles_seen, block_overflow=rays.overflow)


def _tile_sums(cfg: Config, counters, *flags):
    """int32 (local_tiles, 4 + len(flags)): the device's counters (n_local, 4) and bool
    flags (n_local,) summed per tile (the sums concatenated, not the (n_local, .) rows:
    that copy costs more than the sums on XLA:CPU)."""
    nt, t2 = cfg.local_tiles, cfg.tile * cfg.tile
    sums = [counters.reshape(nt, t2, 4).sum(axis=1)]
    sums += [f.astype(jnp.int32).reshape(nt, t2).sum(axis=1)[:, None] for f in flags]
    return jnp.concatenate(sums, axis=1)


def _rgba(out, view: View):
    """(npix, 4) colour on 0-1 and opacity from the rows of ``out``; ``view.round8``:
    colour rounded to 8 bits as the C reference stores round(c_ray)."""
    c = out[:, :3]
    c = jnp.where(jnp.asarray(view.round8, bool), jnp.floor(c + 0.5), c)
    return jnp.concatenate([c / 255.0, out[:, 3:4]], axis=1)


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
