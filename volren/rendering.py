"""A frame: ``render(scene, camera, options) -> Frame``, and the kernel call behind it.

Per view, :func:`render` computes only the 2^13-entry shading table (on the host: 8,192
entries, microseconds) and runs the jitted kernel (:mod:`volren.kernels`) on a prepared
:class:`volren.scene.Scene`.

Modes.  The scene's :class:`volren.rules.Rules` decide what differs: the C reference's
(docs/c-reference.md) classification rounding, normal truncation, integer shading table,
light quirk, coordinate clamp, and pixels rounded to 8 bits; the default mode lights
correctly (light rotated with the view, not translated), keeps float shades and returns
float pixels.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, NamedTuple

import jax
import numpy as np

from . import distributed, kernels, shading
from .camera import Camera
from .errors import CameraError, OptionsError, OptionsTypeError
from .kernels import box as kernel_box
from .kernels import executables, placement
from .kernels.types import PACKET, PRE_LEAPS  # (the defaults: defined there, once)
from .rules import DEFAULT, Rules
from .scene import Scene
from .tile_sums import tilework_from_sums
from .tilework import TileWork, tile_grid

MODES = ("composite", "mip")
# Pool size divisor for kernel calls that trace fewer rays than the pool holds.
SMALL_POOL = 4
SMALL_POOL_RAYS = 4


def _is_int(x) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_))


def _is_number(x) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, (bool, np.bool_))


def _check_types(obj, *, ints=(), optional_ints=(), numbers=(), optional_numbers=(), bools=(), strs=()) -> None:
    """TypeError naming the field for options of the wrong type (checked at construction,
    so a bad value never reaches a kernel)."""
    cls = type(obj).__name__
    checks = [
        (ints, _is_int, "an integer", False),
        (optional_ints, _is_int, "an integer or None", True),
        (numbers, _is_number, "a number", False),
        (optional_numbers, _is_number, "a number or None", True),
        (bools, lambda x: isinstance(x, (bool, np.bool_)), "True or False", False),
        (strs, lambda x: isinstance(x, str), "a string", False),
    ]
    for names, ok, what, optional in checks:
        for name in names:
            x = getattr(obj, name)
            if not (ok(x) or (optional and x is None)):
                raise OptionsTypeError(f"{cls}.{name} must be {what}, got {x!r} ({type(x).__name__})")


@dataclass(frozen=True)
class RenderOptions:
    """Settings of one frame.  ``tile`` and ``batch_tiles`` are static (they recompile);
    the rest are traced values of the same compiled kernel.

    ``batch_tiles``: rays in flight in the kernel, in tiles (``batch_tiles * tile**2`` ray
    slots).  ``step``: sample spacing in voxels (opacity is corrected for spacings other
    than 1); None (the default) renders at the camera's own step (``Camera.step``, 1 for
    the default cameras), a number overrides the camera's.  ``cutoff``: early ray
    termination once accumulated opacity exceeds it.
    ``octree``, ``early_stop``, ``skip_tiles``: switch the optimizations off one by one.
    ``tile_order``: order of tiles in the ray queue (a permutation; default scan-line).
    ``devices``: how many JAX devices share a frame's tiles (default: all of the default
    backend's; volren asks XLA for one CPU device per core, see :mod:`volren`); each
    traces every ``devices``-th tile with a pool of ``slots / devices`` rays, at once.
    ``packet``: consecutive samples each ray slot takes per kernel iteration (static; the
    image and counters do not depend on it, only the speed).  ``mode``: ``"composite"``
    (front-to-back compositing of the classified, shaded volume) or ``"mip"``
    (maximum-intensity projection: each pixel the largest trilinear data value along its
    ray, grey, on the 0-1 scale of :func:`volren.scene.mip_values`; every sample inside the
    volume is taken, so the octree, early termination and tile skipping do not apply;
    static: it compiles its own kernel).
    """

    tile: int = 8
    batch_tiles: int = 64
    step: float | None = None
    cutoff: float = 0.95
    octree: bool = True
    early_stop: bool = True
    skip_tiles: bool = True
    depth_cue: float = 0.6
    tile_order: tuple[int, ...] | None = None
    devices: int | None = None
    packet: int = PACKET
    mode: str = "composite"

    def __post_init__(self):
        _check_types(
            self,
            ints=("tile", "batch_tiles", "packet"),
            optional_ints=("devices",),
            numbers=("cutoff", "depth_cue"),
            optional_numbers=("step",),
            bools=("octree", "early_stop", "skip_tiles"),
        )
        if int(self.tile) != self.tile or self.tile < 1:
            raise OptionsError(f"tile size must be a positive integer, got {self.tile!r}")
        if int(self.batch_tiles) != self.batch_tiles or self.batch_tiles < 1:
            raise OptionsError(f"batch_tiles must be a positive integer, got {self.batch_tiles!r}")
        if self.step is not None and not (np.isfinite(self.step) and self.step > 0):
            raise OptionsError(f"step must be a positive number of voxels, got {self.step!r}")
        if not (0.0 < self.cutoff <= 1.0):
            raise OptionsError(f"cutoff must lie in (0, 1], got {self.cutoff!r}")
        if not (0.0 <= self.depth_cue < 1.0):
            raise OptionsError(f"depth_cue must lie in [0, 1), got {self.depth_cue!r}")
        if self.devices is not None and (int(self.devices) != self.devices or self.devices < 1):
            raise OptionsError(f"devices must be a positive integer, got {self.devices!r}")
        if self.mode not in MODES:
            raise OptionsError(f"mode must be one of {MODES}, got {self.mode!r}")
        if int(self.packet) != self.packet or not 1 <= self.packet <= 64:
            raise OptionsError(f"packet must be an integer from 1 to 64, got {self.packet!r}")

    def camera_for(self, camera: Camera) -> Camera:
        """The camera a frame renders with: ``camera`` itself when ``step`` is None (the
        default: the camera's own step), else ``camera`` at ``step``."""
        if self.step is None or np.isclose(camera.step, self.step):
            return camera
        return camera.with_step(self.step)

    @property
    def slots(self) -> int:
        return int(self.batch_tiles) * int(self.tile) ** 2


@dataclass(frozen=True, eq=False)
class Frame:
    """One rendered frame.

    ``rgba``: float32 (height, width, 4), linear premultiplied colour (0-1) and opacity over
    a black background, row 0 at the top.  ``work``: the frame's :class:`TileWork`.
    ``stats``: counters summed, timings and kernel figures (JSON-ready).  ``trace``: the
    :class:`volren.adaptive_trace.AdaptiveTrace` of an adaptive frame (None otherwise).
    ``counters``: int32 (height, width, 4) the kernel's per-pixel counters of the traced
    rays (samples, cells visited, cells skipped, stopped early; 0 where not traced), what
    :mod:`volren.access_trace` checks its replay against; for :func:`render` an
    :class:`ImageRows` (still on the devices, in their layouts: put in image order when
    first read, ``np.asarray(frame.counters)``).
    """

    rgba: np.ndarray
    work: TileWork
    stats: dict
    rules: Rules = DEFAULT  # the rules it was rendered by (the scene's: volren.rules)
    trace: object = None  # adaptive frames: the volren.adaptive_trace.AdaptiveTrace record
    counters: object = None  # numpy array or ImageRows (see above)

    def pixels8(self) -> np.ndarray:
        """uint8 (height, width): the C reference's output, round(c_ray) of the grey channel."""
        return np.clip(np.floor(self.rgba[..., 0].astype(np.float64) * 255.0 + 0.5), 0, 255).astype(np.uint8)

    def srgb8(self) -> np.ndarray:
        """uint8 (height, width, 3): the image as shown (:func:`volren.images.display8`)."""
        return self.rules.display8(self.rgba)

    def _repr_png_(self) -> bytes:
        """Jupyter shows a Frame as its :meth:`srgb8` image."""
        from .images import png_bytes

        return png_bytes(self.srgb8())


def view_table(scene: Scene, camera: Camera) -> np.ndarray:
    """The view's shading table, float32 (8192,), 0-255 scale (read-only: the table of a
    view rendered again, e.g. with other options, is the one computed before)."""
    light, halfway = scene.rules.light(camera)
    return _table(scene.rules.c_reference, light.dtype.str, light.tobytes(), halfway.dtype.str, halfway.tobytes())


@lru_cache(maxsize=16)
def _table(c_reference: bool, l_type: str, light: bytes, h_type: str, halfway: bytes) -> np.ndarray:
    table = np.asarray(
        shading.shading_table(np.frombuffer(light, l_type), np.frombuffer(halfway, h_type), c_reference=c_reference),
        np.float32,
    )
    table.flags.writeable = False
    return table


def _check_camera(scene: Scene, camera: Camera):
    if tuple(camera.volume_shape) != tuple(scene.shape):
        raise CameraError(
            f"camera was made for a working volume of {camera.volume_shape}, "
            f"the scene's is {scene.shape} (make cameras from scene.shape)"
        )


class KernelInputs(NamedTuple):
    """One kernel call's arguments: :class:`volren.kernels.SceneArrays`, the traced
    :class:`volren.kernels.View`, the pixel mask (bool (npix,)), the static
    :class:`volren.kernels.Config`, and the camera they were made from."""

    scene: kernels.SceneArrays
    view: kernels.View
    pixel_mask: np.ndarray
    cfg: kernels.Config
    camera: Camera


def largest_tile(camera: Camera, multiple: int = 1) -> int:
    """The largest tile a frame of ``camera`` can use: its longer side rounded up to a
    multiple of ``multiple`` (an adaptive frame's ``wmax``), one tile covering the image."""
    side = max(int(camera.width), int(camera.height))
    return -(-side // multiple) * multiple


def largest_wmax(camera: Camera) -> int:
    """The largest useful adaptive region side for ``camera``'s image: the smallest power
    of two that spans it (``side - 1`` pixels: a region's corners are ``wmax`` apart)."""
    span = max(int(camera.width), int(camera.height)) - 1
    return 1 << max(span - 1, 0).bit_length()


PAPER_TILE = 8  # the paper's tile side, RenderOptions' default


def check_tile(options: RenderOptions, camera: Camera, multiple: int | None = 1) -> None:
    """OptionsError for a tile larger than :func:`largest_tile` (or than :data:`PAPER_TILE`,
    which is always accepted, for images smaller than it): the tile sizes the kernel's
    pool and per-pixel layout (``tile**2`` pixels a tile, past the image edge too), and it
    is the scheduling unit of the frame's TileWork, so it is refused, not clamped.
    ``multiple`` None: any wmax the tile allows (its power-of-two part, at most
    :func:`largest_wmax`): the partial traces of an adaptive frame, whose wmax is checked."""
    tile = int(options.tile)
    if multiple is None:
        multiple = min(tile & -tile, largest_wmax(camera))
    # the paper's 8 x 8 tile (the default) is always accepted: its pool is small whatever the image
    top = max(largest_tile(camera, multiple), PAPER_TILE)
    if tile > top:
        raise OptionsError(
            f"tile (--tile) {options.tile} is larger than a {camera.width} x {camera.height} "
            f"image needs: the largest useful tile is {top} (one tile covers the image)"
        )


def kernel_inputs(
    scene: Scene, camera: Camera, options: RenderOptions, pixel_mask=None, *, tile_multiple: int | None = 1
) -> KernelInputs:
    """The arguments of :func:`volren.kernels.render_frame` for one view on all of
    :func:`devices_for` (with D > 1 devices: the scene's arrays replicated over them,
    ``cfg.n_dev = D`` and a pool of ``slots / D`` per device).  ``tile_multiple``: what the
    tile must be a multiple of (an adaptive frame's ``wmax``; None: any it allows; :func:`check_tile`)."""
    _check_camera(scene, camera)
    check_tile(options, camera, tile_multiple)
    camera = options.camera_for(camera)
    n_tiles = int(np.prod(tile_grid((camera.height, camera.width), options.tile)))
    if options.tile_order is None:
        order = np.arange(n_tiles, dtype=np.int32)
    else:
        order = np.asarray(options.tile_order, np.int32)
        if order.shape != (n_tiles,) or not np.array_equal(np.sort(order), np.arange(n_tiles)):
            raise OptionsError(f"tile_order must be a permutation of the {n_tiles} tiles")
    traced: dict[str, Any] = {
        k: (np.asarray(v, np.float32) if k != "kmax" else np.int32(v)) for k, v in camera.params().items()
    }
    cam = kernels.CameraParams(**traced)
    rules = scene.rules
    mip = options.mode == "mip"
    if mip and not rules.mip:
        raise OptionsError("maximum-intensity projection is not part of the C reference: render it without c_reference")
    # MIP takes every sample in the box: opacity, the octree and the blocks do not bound it
    view = kernels.View(
        cam=cam,
        table=view_table(scene, camera),
        cutoff=np.float32(options.cutoff if options.early_stop and not mip else 2.0),
        octree=np.bool_(options.octree and not mip),
        clamp=rules.limit(scene.shape),
        cue=np.float32(options.depth_cue),
        cue_depth=np.float32(camera.depth),
        skip_tiles=np.bool_(options.skip_tiles and not mip),
        round8=np.bool_(rules.round8),
        tile_order=order,
        tile_mask=np.ones(n_tiles, bool),
        # default mode: the box decided in float64, on the devices (the C
        # reference: its own float32)
        k_box=kernel_box.box_samples(camera, devices_for(options))
        if rules.host_clip
        else _unused_box(camera.height * kernel_box.row_stride(camera.width), tuple(devices_for(options))),
        host_clip=np.bool_(rules.host_clip),
    )
    mask = np.ones(camera.n_pixels, bool) if pixel_mask is None else np.asarray(pixel_mask, bool).reshape(-1)
    slots = options.slots
    if pixel_mask is not None and np.count_nonzero(pixel_mask) <= SMALL_POOL_RAYS * slots:
        # a few rays (adaptive refinement levels): a smaller pool iterates far faster
        # while its slowest ray finishes; one more compiled size, shared by all levels
        slots = max(64, slots // SMALL_POOL)
    devs = devices_for(options)
    slots = kernels.pool_size(max(64, slots // len(devs)) if len(devs) > 1 else slots)
    # no more slots than the device has pixels to trace (batch_tiles is not bounded by the
    # image: 10^6 tiles asked 13 GB of pool); the image and counters do not depend on it
    local_pixels = -(-n_tiles // len(devs)) * int(options.tile) ** 2
    slots = min(slots, kernels.pool_size(local_pixels))
    spacing = float(np.linalg.norm(camera.u))
    cfg = kernels.Config(
        width=camera.width,
        height=camera.height,
        tile=int(options.tile),
        slots=slots,
        vol_shape=scene.shape,
        top=scene.octree.top,
        coloured=scene.coloured,
        block_size=scene.block_size,
        # perspective views do not project blocks (the kernel ignores them):
        # a footprint from their tiny pixel spacing would ask for GBs
        footprint=1
        if camera.perspective
        else kernels.block_footprint(scene.block_size, max(spacing, 1e-6), int(options.tile)),
        pre_leaps=PRE_LEAPS,
        packet=int(options.packet),
        n_dev=len(devs),
        mip=mip,
        devices=tuple(d.id for d in devs),
    )
    return KernelInputs(_scene_arrays(scene, devs), view, mask, cfg, camera)


@lru_cache(maxsize=8)
def _unused_box(n: int, devs: tuple):
    """The C-reference mode's ``View.k_box`` (unused there: it clips in float32 as the C
    code does): zeros kept on the devices, so a frame does not send 2 x n int32."""
    zeros = jax.device_put(np.zeros(n, np.int32), placement.replicated(devs))
    return (zeros, zeros)


def devices_for(options: RenderOptions) -> list:
    """The devices that share a frame: the default backend's (of every process after
    :func:`volren.distributed.initialize`; this process's inside
    :func:`volren.distributed.own_devices`), at most ``options.devices``."""
    devs = distributed.frame_devices()
    if options.devices:
        devs = devs[: options.devices]
        if placement.spans_processes(distributed.frame_devices()) and {d.process_index for d in devs} != set(
            range(distributed.process_count())
        ):
            raise OptionsError(
                f"devices={options.devices}: a frame over {distributed.process_count()} processes "
                f"needs a device of each (it has {len(distributed.frame_devices())})"
            )
    return devs


def _scene_arrays(scene: Scene, devs) -> kernels.SceneArrays:
    """The scene's device arrays, replicated over ``devs`` when there are several (once)."""
    if len(devs) == 1:
        return scene.arrays
    key = tuple(d.id for d in devs)
    cache = scene.replicas
    if key not in cache:
        cache[key] = placement.put_replicated(scene.arrays, devs)
    return cache[key]


def launch(scene: Scene, camera: Camera, options: RenderOptions, pixel_mask=None, *, tile_multiple: int | None = 1):
    """Dispatch the frame's kernel call (asynchronous): ``(device outputs, cfg)``.

    With D devices (:func:`devices_for`) one program runs on all of them: device ``d`` sets
    up and traces the tiles ``t % D == d`` (interleaved, so the load balances) with a pool of
    ``slots / D`` rays; its per-pixel outputs stay in its own layout
    (:func:`volren.kernels.to_image` puts them in image order).
    """
    k = kernel_inputs(scene, camera, options, pixel_mask, tile_multiple=tile_multiple)
    return executables.run("frame", kernels.render_frame, (k.scene, k.view, k.pixel_mask), k.cfg), k.cfg


class ImageRows:
    """Per-pixel kernel rows still on the device, put in image order when first read
    (``np.asarray``): a frame's per-pixel counters, which most callers never read."""

    def __init__(self, rows, cfg: kernels.Config):
        self._rows, self._cfg = rows, cfg
        self._host: np.ndarray | None = None
        self.shape = (cfg.height, cfg.width) + tuple(rows.shape[1:])
        self.dtype = rows.dtype

    def __array__(self, dtype=None, copy=None):
        if self._host is None:
            self._host = kernels.to_image(distributed.to_host(self._rows), self._cfg)
        return self._host if dtype is None else self._host.astype(dtype)


def trace_pixels(scene: Scene, camera: Camera, options: RenderOptions, pixel_mask=None) -> dict:
    """Trace the rays of ``pixel_mask`` (default: all pixels) in one kernel call
    (:func:`launch`, on all devices).  Returns host arrays: ``rgba`` (h, w, 4) float32 (8-bit
    rounded in C-reference mode), ``counters`` (h, w, 4) int32 (samples, cells visited,
    cells skipped, stopped early), ``hit`` (h, w) bool (traced rays that meet the box),
    ``tile_sums`` (tiles_y, tiles_x, 5) the counters and hits summed per tile, and the
    kernel's figures.
    """
    # (the rays of a mask: an adaptive frame's levels, whose caller checked its wmax)
    dev, cfg = launch(scene, camera, options, pixel_mask, tile_multiple=None)
    out = distributed.to_host(dev)
    img = lambda a: kernels.to_image(a, cfg)  # noqa: E731
    return dict(
        rgba=img(out.rgba),
        counters=img(out.counters),
        hit=img(out.hit),
        tile_sums=kernels.tiles_to_grid(out.tile_sums, cfg),
        traced_in_kernel=int(np.asarray(out.traced).sum()),
        tiles_seen=int(np.asarray(out.tiles_seen).sum()),
        block_overflow=bool(out.block_overflow),
        iterations=int(out.iterations),
        devices=len(devices_for(options)),
    )


def render(scene: Scene, camera: Camera, options: RenderOptions | None = None) -> Frame:
    """Render one frame of a prepared scene, every pixel traced.  See :class:`Frame`."""
    options = options or RenderOptions()
    t0 = time.perf_counter()
    dev, cfg = launch(scene, camera, options)
    # only what the frame needs now crosses to the host; the per-pixel counters stay a
    # device array until someone reads them (a copy of 12 bytes per pixel saved)
    keys = ("rgba", "tile_sums", "traced", "tiles_seen", "block_overflow", "iterations")
    across = not dev.rgba.is_fully_addressable  # (over several processes: every one takes part in a read)
    out = distributed.to_host({k: getattr(dev, k) for k in keys + (("counters",) if across else ())})
    seconds = time.perf_counter() - t0
    rgba = kernels.to_image(out["rgba"], cfg)
    shape = rgba.shape[:2]
    sums = kernels.tiles_to_grid(out["tile_sums"], cfg).astype(np.int64)
    work = tilework_from_sums(int(options.tile), shape, sums)
    stats: dict[str, Any] = work.totals()
    stats.update(
        rays_traced_in_kernel=int(np.count_nonzero(out["traced"])),
        tiles_seen=int(np.count_nonzero(out["tiles_seen"])),
        block_overflow=bool(out["block_overflow"]),
        kernel_iterations=int(out["iterations"]),
        slots=options.slots,
        devices=len(devices_for(options)),
        seconds=seconds,
        image=list(shape),
    )
    return Frame(
        rgba=rgba,
        work=work,
        stats=stats,
        rules=scene.rules,
        counters=kernels.to_image(out["counters"], cfg) if across else ImageRows(dev.counters, cfg),
    )
