"""The kernels' inputs: the prepared scene on the device, the traced view, the adaptive
rule, and the static :class:`Config` (each new value compiles once)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, TypeAlias

import jax
import jax.numpy as jnp
import numpy as np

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


# The frame's defaults (volren.rendering.RenderOptions and Config take them from here): samples
# a slot takes per iteration, and leap-only sub-steps before each packet.
PACKET = 2
PRE_LEAPS = 2


# Rays set up per step of the set-up loop (a multiple of POOL_QUANTUM: the same bits for any
# count); a step costs about the same at 128 or 4,096 rays on XLA:CPU (its operations' overhead).
SETUP_CHUNK = 4096


def pool_size(slots: int) -> int:
    """``slots`` rounded up to a positive multiple of :data:`POOL_QUANTUM`."""
    return max(POOL_QUANTUM, -(-int(slots) // POOL_QUANTUM) * POOL_QUANTUM)


f32 = jnp.float32

# -- the columns of the kernels' row arrays ---------------------------------------------------
# A finished ray's row in the pool's output (float32 (n_local, 8), written by
# volren.kernels.march.retire): colour (0-255 scale, premultiplied), opacity, then its counters.
ROW_COLOUR = slice(0, 3)
ROW_OPACITY = 3
ROW_COUNTERS = slice(4, 8)  # the four PIXEL_COUNTERS, in order
ROW_EARLY = 7  # (the adaptive kernel: -1 until the ray finishes)
# Per-pixel counters (int32 (., 4)), the columns of every ``counters`` output, in this order.
PIXEL_COUNTERS = ("samples", "cells_visited", "cells_skipped", "rays_early")
SAMPLES, CELLS_VISITED, CELLS_SKIPPED, RAYS_EARLY = range(4)
# Per-tile sums (int32 (., 5) nonadaptive, (., 6) adaptive): the counters, then the rays
# that hit the box, then (adaptive) the rays traced.
TILE_SUMS = PIXEL_COUNTERS + ("rays_hit", "rays_traced")
SUM_HIT, SUM_TRACED = 4, 5


# -- the kernel's inputs ---------------------------------------------------------------------
class SceneArrays(NamedTuple):
    """The prepared volume on the device (:attr:`volren.scene.Scene.arrays`)."""

    packed: jax.Array  # uint32 (mx*my*mz,) packed voxels, x fastest
    empty_level: jax.Array  # int8 ((mx-1)*(my-1)*(mz-1),) largest empty octree level per cell, -1 occupied
    colour_lut: jax.Array  # float32 (256, 3) base colour per colour index
    blocks: jax.Array  # int32 (nb, 3) lower corners of the occupied blocks (Config.block_size voxels)
    values: jax.Array  # uint8 (mx*my*mz,) data on 0-255, x fastest: what Config.mip projects


# The traced fields of CameraParams, View and SplitRule: NumPy values where the host makes them
# (volren.rendering.kernel_inputs), jax.Array inside the jitted call that receives them.
HostArray: TypeAlias = jax.Array | np.ndarray
HostScalar: TypeAlias = jax.Array | np.generic  # a () field


class CameraParams(NamedTuple):
    """A camera as traced values (:meth:`volren.camera.Camera.params`, float32)."""

    origin: HostArray  # (3,) plane point of pixel (0, 0)
    u: HostArray  # (3,) per column
    v: HostArray  # (3,) per row
    w: HostArray  # (3,) unit view direction
    eye: HostArray  # (3,) centre of projection (perspective)
    persp: HostScalar  # () > 0 for perspective
    step: HostScalar  # () sample spacing, voxels
    kmax: HostScalar  # () int32 last sample index


class View(NamedTuple):
    """Everything about one frame that is traced (no recompilation when it changes)."""

    cam: CameraParams
    table: HostArray  # float32 (8192,) shade per normal code, 0-255 scale
    cutoff: HostScalar  # () stop once accumulated opacity exceeds it (> 1: never)
    octree: HostScalar  # () bool: leap over empty octree cubes
    clamp: HostArray  # (3,) upper clamp of sample coordinates
    cue: HostScalar  # () depth-cue strength
    cue_depth: HostScalar  # () depth (voxels) at which the cue reaches 1 - cue
    skip_tiles: HostScalar  # () bool: drop tiles that see no occupied block, clip rays to blocks
    round8: HostScalar  # () bool: colour rounded to 8 bits (the C reference's pixels)
    tile_order: HostArray  # int32 (tiles,) order in which tiles enter the queue
    tile_mask: HostArray  # bool (tiles,) tiles to trace
    # Each ray's first and last sample inside the box, decided in float64
    # (:func:`volren.kernels.box.box_samples`, the reference's arithmetic): float32
    # clipping took one sample outside the box on near-axis rays.  Used where
    # ``host_clip``; the C-reference mode keeps the C code's own float32 clipping
    # (host_clip False).  ``k1 = -1``: the ray misses the box (``k0`` is then any value).
    # Pixel (i, j) at j * W + i, W the width rounded up to volren.kernels.box.ROW_QUANTUM.
    k_box: tuple[HostArray, HostArray]  # (k0, k1) int32 (height * W,) each
    host_clip: HostScalar  # () bool


class SplitRule(NamedTuple):
    """When an adaptive region splits (traced values; the record's rule, as dashsim reads it, is
    ``dashsim.adaptive_work.AdaptiveRule``)."""

    threshold: HostScalar  # () colour difference, 0-255 scale; <= 0 splits every region
    ge: HostScalar  # () bool: split at >= (the C reference) instead of > (the paper)
    round8: HostScalar  # () bool: compare 8-bit corner values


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
    pre_leaps: int = PRE_LEAPS  # leap-only sub-steps per iteration
    packet: int = PACKET  # consecutive samples per slot per iteration
    n_dev: int = 1  # devices sharing the frame (shard_map over tile parity)
    wmax: int = 0  # adaptive region side (render_adaptive_frame only)
    band_tiles: int = 0  # adaptive frames: tile rows per band of a device (0: one band each)
    mip: bool = False  # maximum-intensity projection of SceneArrays.values instead of compositing
    devices: tuple[int, ...] = ()  # ids of the n_dev devices, in order (empty: the first n_dev)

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


class March(NamedTuple):
    """The frame's constants that every step reads (built once per traced call)."""

    packed: jax.Array
    empty_level: jax.Array
    values: jax.Array
    colour_rows: tuple[jax.Array, ...]  # 3 x float32 (256,): per-channel rows gather faster than (256, 3) rows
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


class Packet(NamedTuple):
    """The next K sample positions of every slot (arrays (K, S): lane-major, so that one
    lane of every slot is a contiguous row)."""

    kk: jax.Array  # int32 sample index of each lane: k, k + 1, ..., k + K - 1
    kf: jax.Array  # float32 the same
    base: jax.Array  # int32 packed index of the corner cell's (0, 0, 0) voxel
    fr: tuple[jax.Array, ...]  # 3 x float32 fractions in the cell
    lvl: jax.Array  # int32 octree verdict (-1: occupied, sample here)
    target: jax.Array  # int32 the chain's next sample index after this lane


# -- the kernels' outputs ---------------------------------------------------------------------
class FrameOutput(NamedTuple):
    """What :func:`volren.kernels.render_frame` returns.  Per-pixel rows of the devices'
    layouts concatenated (``n_dev * n_local``; :func:`volren.kernels.to_image` puts them in
    image order): ``rgba`` float32 (., 4) premultiplied linear colour and opacity (colour on
    the 0-1 scale), ``counters`` int32 (., 4) (:data:`PIXEL_COUNTERS`), ``hit`` bool (traced rays
    that meet the volume box), ``traced`` bool; ``tile_sums`` int32 (n_dev * local_tiles, 5)
    the counters and hits per tile (:data:`TILE_SUMS`, :func:`volren.kernels.tiles_to_grid`).
    Replicated: ``iterations`` int32 (), ``tiles_seen`` bool (tiles,), ``block_overflow``
    bool ()."""

    rgba: jax.Array
    counters: jax.Array
    hit: jax.Array
    traced: jax.Array
    tile_sums: jax.Array
    iterations: jax.Array
    tiles_seen: jax.Array
    block_overflow: jax.Array


class AdaptiveOutput(NamedTuple):
    """What :func:`volren.kernels.render_adaptive_frame` returns: rows of the devices' band
    layouts concatenated (``n_dev * n_local``; :class:`volren.kernels.bands.Bands` puts them in
    image order).  ``counters`` int32 (., 4) (:data:`PIXEL_COUNTERS`) of traced pixels, ``rgba``
    float32 (., 4), ``traced`` bool, ``hit`` bool (the ray meets the box); ``tile_sums`` int32
    (n_dev * NB * band_tiles * tiles_x, 6) (:data:`TILE_SUMS`) of each tile's own rows
    (:func:`volren.kernels.bands.tile_rows_to_grid`); per level ``regions`` (examined) and
    ``splits``, tuples of bool (n_dev * NB, RY, RX) (:func:`volren.kernels.bands.region_grid`);
    ``iterations`` and ``rounds`` int32 (n_dev,)."""

    counters: jax.Array
    rgba: jax.Array
    traced: jax.Array
    hit: jax.Array
    tile_sums: jax.Array
    regions: tuple[jax.Array, ...]
    splits: tuple[jax.Array, ...]
    iterations: jax.Array
    rounds: jax.Array
