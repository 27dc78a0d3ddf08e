"""Scene preparation (cached) and frame rendering: ``render(scene, camera, options)``.

:func:`prepare` does everything that depends only on the volume and the transfer
function (classification, gradients and 13-bit normals, the opacity octree, the packed
voxel array on the device) and caches it, so a new view redoes none of it.  Per view,
:func:`render` computes only the 2^13-entry shading table (on the host: 8,192 entries,
microseconds) and runs the jitted kernel.

Modes.  ``c_reference=True`` reproduces the C reference (DESIGN.md 3.1): its classification
rounding, normal truncation, integer shading table, light quirk, coordinate clamp, and
pixels rounded to 8 bits.  The default mode lights correctly (light rotated with the view,
not translated), keeps float shades and returns float pixels.
"""

from __future__ import annotations

import hashlib
import time
from collections import OrderedDict
from dataclasses import dataclass, field, replace

import jax
import jax.numpy as jnp
import numpy as np

from . import kernels, shading
from .camera import Camera
from .classify import IsoContours, RegionBoundary, classify, default_ct_tf, default_density_tf
from .octree import Octree, build_octree
from .tilework import TileWork, tile_grid
from .volume import Volume

# Level of the octree whose occupied cubes are projected to skip tiles and shorten rays.
BLOCK_LEVEL = 3
# Leap-only sub-steps per kernel iteration (cheap: one lookup each) before the sampling step.
PRE_LEAPS = 1
# Pool size divisor for kernel calls that trace fewer rays than the pool holds.
SMALL_POOL = 4
SMALL_POOL_RAYS = 4
# Coordinate clamp of the C reference: n - 1 - 1e-5 - 1/255 (DESIGN.md 3.1).
C_CLAMP = 1e-5 + 1.0 / 255.0


@dataclass(frozen=True)
class RenderOptions:
    """Settings of one frame.  ``tile`` and ``batch_tiles`` are static (they recompile);
    the rest are traced values of the same compiled kernel.

    ``batch_tiles``: rays in flight in the kernel, in tiles (``batch_tiles * tile**2`` ray
    slots).  ``step``: sample spacing in voxels (opacity is corrected for spacings other
    than 1).  ``cutoff``: early ray termination once accumulated opacity exceeds it.
    ``octree``, ``early_stop``, ``skip_tiles``: switch the optimizations off one by one.
    ``tile_order``: order of tiles in the ray queue (a permutation; default scan-line).
    ``devices``: how many JAX devices share a frame's tiles (default: all of the default
    backend's; volren asks XLA for one CPU device per core, see :mod:`volren`); each
    traces every ``devices``-th tile with a pool of ``slots / devices`` rays, at once.
    """

    tile: int = 8
    batch_tiles: int = 64
    step: float = 1.0
    cutoff: float = 0.95
    octree: bool = True
    early_stop: bool = True
    skip_tiles: bool = True
    depth_cue: float = 0.6
    tile_order: tuple[int, ...] | None = None
    devices: int | None = None

    def __post_init__(self):
        if int(self.tile) != self.tile or self.tile < 1:
            raise ValueError(f"tile size must be a positive integer, got {self.tile!r}")
        if int(self.batch_tiles) != self.batch_tiles or self.batch_tiles < 1:
            raise ValueError(f"batch_tiles must be a positive integer, got {self.batch_tiles!r}")
        if not (np.isfinite(self.step) and self.step > 0):
            raise ValueError(f"step must be a positive number of voxels, got {self.step!r}")
        if not (0.0 < self.cutoff <= 1.0):
            raise ValueError(f"cutoff must lie in (0, 1], got {self.cutoff!r}")
        if not (0.0 <= self.depth_cue < 1.0):
            raise ValueError(f"depth_cue must lie in [0, 1), got {self.depth_cue!r}")
        if self.devices is not None and (int(self.devices) != self.devices or self.devices < 1):
            raise ValueError(f"devices must be a positive integer, got {self.devices!r}")

    @property
    def slots(self) -> int:
        return int(self.batch_tiles) * int(self.tile) ** 2


@dataclass(frozen=True, eq=False)
class Scene:
    """A volume prepared for rendering under one transfer function and mode."""

    volume: Volume
    tf: RegionBoundary | IsoContours
    c_reference: bool
    classified: object  # volren.classify.Classified
    octree: Octree
    coloured: bool
    device: dict = field(repr=False)  # packed, empty_level, colour_lut, blocks (jax arrays)
    prep_seconds: float = 0.0

    @property
    def shape(self) -> tuple[int, int, int]:
        """Working-volume shape (the input minus one voxel on every side)."""
        return self.classified.shape


@dataclass(frozen=True, eq=False)
class Frame:
    """One rendered frame.

    ``rgba``: float32 (height, width, 4), linear premultiplied colour (0-1) and opacity over
    a black background, row 0 at the top.  ``work``: the frame's :class:`TileWork`.
    ``stats``: counters summed, timings and kernel figures (JSON-ready).  ``trace``: the
    :class:`volren.adaptive.AdaptiveTrace` of an adaptive frame (None otherwise).
    ``counters``: int32 (height, width, 4) the kernel's per-pixel counters of the traced
    rays (samples, cells visited, cells skipped, stopped early; 0 where not traced), what
    :mod:`volren.accesses` checks its replay against.
    """

    rgba: np.ndarray
    work: TileWork
    stats: dict
    c_reference: bool = False
    trace: object = None  # adaptive frames: the volren.adaptive.AdaptiveTrace record
    counters: np.ndarray | None = None

    def pixels8(self) -> np.ndarray:
        """uint8 (height, width): the C reference's output, round(c_ray) of the grey channel."""
        return np.clip(np.floor(self.rgba[..., 0].astype(np.float64) * 255.0 + 0.5), 0, 255).astype(np.uint8)


_CACHE: OrderedDict = OrderedDict()
_CACHE_SIZE = 4


def _volume_key(volume: Volume) -> str:
    h = hashlib.blake2b(digest_size=16)
    h.update(str((volume.shape, volume.data.dtype.str)).encode())
    h.update(np.ascontiguousarray(volume.data).tobytes())
    return h.hexdigest()


def default_tf(volume: Volume):
    """The transfer function for a volume's kind: region boundaries for CT, contours otherwise."""
    return default_density_tf() if volume.kind == "density" else default_ct_tf()


def prepare(volume: Volume, tf=None, *, c_reference: bool = False) -> Scene:
    """Classify, shade-code and octree a volume; cached per (voxels, tf, mode)."""
    tf = default_tf(volume) if tf is None else tf
    if c_reference and not isinstance(tf, RegionBoundary):
        raise ValueError("c_reference mode reproduces the C reference's CT classification: "
                         "it needs a RegionBoundary transfer function")
    key = (_volume_key(volume), tf, bool(c_reference))
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    t0 = time.perf_counter()
    cl = classify(volume.data, tf, c_reference=c_reference)
    scene = scene_from_classified(cl, volume=volume, tf=tf, c_reference=c_reference)
    scene = replace(scene, prep_seconds=time.perf_counter() - t0)
    _CACHE[key] = scene
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return scene


def scene_from_classified(cl, *, volume: Volume | None = None, tf=None, c_reference: bool = False) -> Scene:
    """Octree and device arrays for an already classified working volume.

    ``cl``: a :class:`volren.classify.Classified` (or any object with its four arrays);
    tests use this to render hand-made opacity fields.
    """
    t0 = time.perf_counter()
    tree = build_octree(cl.opacity)
    # white everywhere (CT): composite one grey channel instead of three
    coloured = not bool(np.all(np.asarray(cl.colour_lut) == 1.0))
    level = min(BLOCK_LEVEL, tree.top)
    blocks = np.argwhere(tree.levels[level]).astype(np.int32) << level
    if len(blocks) == 0:  # an empty volume: one far-away dummy block keeps shapes non-empty
        blocks = np.full((1, 3), -(1 << 20), np.int32)
    device = dict(
        packed=jnp.asarray(kernels.pack_voxels(cl.opacity, cl.normal_code, cl.colour_index)),
        empty_level=jnp.asarray(kernels.flat_xyz(tree.empty_level)),
        colour_lut=jnp.asarray(cl.colour_lut, jnp.float32),
        blocks=jnp.asarray(blocks), block_size=1 << level)
    jax.block_until_ready([v for v in device.values() if isinstance(v, jax.Array)])
    return Scene(volume=volume, tf=tf, c_reference=bool(c_reference), classified=cl, octree=tree,
                 coloured=coloured, device=device, prep_seconds=time.perf_counter() - t0)


def view_table(scene: Scene, camera: Camera) -> np.ndarray:
    """The view's shading table, float32 (8192,), 0-255 scale."""
    if scene.c_reference:
        light, halfway = shading.light_vectors_c_reference(camera.matrix)
    else:
        light, halfway = shading.light_vectors(camera.rotation)
    return np.asarray(shading.shading_table(light, halfway, c_reference=scene.c_reference), np.float32)


def _check_camera(scene: Scene, camera: Camera):
    if tuple(camera.volume_shape) != tuple(scene.shape):
        raise ValueError(f"camera was made for a working volume of {camera.volume_shape}, "
                         f"the scene's is {scene.shape} (make cameras from scene.shape)")


def kernel_inputs(scene: Scene, camera: Camera, options: RenderOptions, pixel_mask=None):
    """Positional and static arguments of :func:`volren.kernels.render_frame`."""
    _check_camera(scene, camera)
    if not np.isclose(camera.step, options.step):
        camera = camera.with_step(options.step)
    n_tiles = int(np.prod(tile_grid((camera.height, camera.width), options.tile)))
    if options.tile_order is None:
        order = np.arange(n_tiles, dtype=np.int32)
    else:
        order = np.asarray(options.tile_order, np.int32)
        if order.shape != (n_tiles,) or not np.array_equal(np.sort(order), np.arange(n_tiles)):
            raise ValueError(f"tile_order must be a permutation of the {n_tiles} tiles")
    cam = {k: (np.asarray(v, np.float32) if k != "kmax" else np.int32(v))
           for k, v in camera.params().items()}
    hi = np.asarray(scene.shape, np.float32) - 1
    clamp = hi - C_CLAMP if scene.c_reference else hi
    opts = dict(cutoff=np.float32(options.cutoff if options.early_stop else 2.0),
                octree=np.bool_(options.octree), clamp=clamp.astype(np.float32),
                cue=np.float32(options.depth_cue), cue_depth=np.float32(camera.depth),
                skip_tiles=np.bool_(options.skip_tiles), round8=np.bool_(scene.c_reference))
    d = scene.device
    spacing = float(np.linalg.norm(camera.u))
    args = (d["packed"], d["empty_level"], d["colour_lut"], d["blocks"], cam, view_table(scene, camera),
            opts, order, np.ones(n_tiles, bool),
            np.ones(camera.n_pixels, bool) if pixel_mask is None else np.asarray(pixel_mask, bool).reshape(-1))
    slots = options.slots
    if pixel_mask is not None and np.count_nonzero(pixel_mask) <= SMALL_POOL_RAYS * slots:
        # a few rays (adaptive refinement levels): a smaller pool iterates far faster
        # while its slowest ray finishes; one more compiled size, shared by all levels
        slots = max(64, slots // SMALL_POOL)
    static = dict(pre_leaps=PRE_LEAPS, width=camera.width, height=camera.height, tile=int(options.tile), slots=slots,
                  vol_shape=tuple(scene.shape), top=scene.octree.top, coloured=scene.coloured,
                  block_size=d["block_size"],
                  footprint=kernels.block_footprint(d["block_size"], max(spacing, 1e-6), int(options.tile)))
    return args, static, camera


def _per_tile(a: np.ndarray, tile: int) -> np.ndarray:
    """Sum an (h, w) array over tiles -> (tiles_y, tiles_x) int64."""
    h, w = a.shape
    ty, tx = tile_grid((h, w), tile)
    p = np.zeros((ty * tile, tx * tile), np.int64)
    p[:h, :w] = a
    return p.reshape(ty, tile, tx, tile).sum(axis=(1, 3))


def devices_for(options: RenderOptions) -> list:
    """The devices that share a frame (the default backend's, at most ``options.devices``)."""
    devs = jax.devices()
    return devs[:options.devices] if options.devices else devs


def _mesh_replicas(scene: Scene, devs) -> tuple:
    """The scene's device arrays replicated over ``devs`` (one copy per device, made once)."""
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    names = ("packed", "empty_level", "colour_lut", "blocks")
    key = tuple(d.id for d in devs)
    cache = scene.device.setdefault("mesh_replicas", {})
    if key not in cache:
        sharding = NamedSharding(Mesh(np.array(devs), ("d",)), PartitionSpec())
        cache[key] = tuple(jax.device_put(scene.device[k], sharding) for k in names)
    return cache[key]


def launch(scene: Scene, camera: Camera, options: RenderOptions, pixel_mask=None) -> dict:
    """Dispatch the frame's kernel call (asynchronous) and return its device outputs.

    With D devices (:func:`devices_for`) one program runs on all of them: device ``d`` traces
    the tiles ``t % D == d`` (interleaved, so the load balances) with a pool of ``slots / D``
    rays, and the devices sum their disjoint rows at the end.
    """
    args, static, camera = device_inputs(scene, camera, options, pixel_mask)
    return kernels.render_frame(*args, **static)


def device_inputs(scene: Scene, camera: Camera, options: RenderOptions, pixel_mask=None):
    """:func:`kernel_inputs` for all of :func:`devices_for`: with D > 1 devices the scene's
    arrays replicated over them, ``n_dev = D`` and a pool of ``slots / D`` per device."""
    args, static, camera = kernel_inputs(scene, camera, options, pixel_mask)
    devs = devices_for(options)
    if len(devs) > 1:
        static = dict(static, slots=max(64, static["slots"] // len(devs)), n_dev=len(devs))
        args = _mesh_replicas(scene, devs) + tuple(args[4:])
    return args, static, camera


def trace_pixels(scene: Scene, camera: Camera, options: RenderOptions, pixel_mask=None) -> dict:
    """Trace the rays of ``pixel_mask`` (default: all pixels) in one kernel call
    (:func:`launch`, on all devices).  Returns host arrays: ``rgba`` (h, w, 4) float32 (8-bit
    rounded in C-reference mode), ``counters`` (h, w, 4) int32 (samples, cells visited,
    cells skipped, stopped early), ``hit`` (h, w) bool (traced rays that meet the box),
    ``tile_sums`` (tiles_y, tiles_x, 5) the counters and hits summed per tile, and the
    kernel's figures.
    """
    out = jax.device_get(launch(scene, camera, options, pixel_mask))
    return dict(rgba=np.asarray(out["rgba"]), counters=np.asarray(out["counters"]),
                hit=np.asarray(out["hit"]), tile_sums=np.asarray(out["tile_sums"]),
                traced_in_kernel=int(np.asarray(out["traced"]).sum()),
                tiles_seen=int(np.asarray(out["tiles_seen"]).sum()),
                block_overflow=bool(out["block_overflow"]), iterations=int(out["iterations"]),
                devices=len(devices_for(options)))


def make_tilework(tile: int, counters: np.ndarray, hit: np.ndarray, traced: np.ndarray,
                  interpolated: np.ndarray) -> TileWork:
    """Per-tile sums of per-pixel work (all (h, w) arrays; counters (h, w, 4))."""
    h, w = hit.shape
    return TileWork(tile=tile, image_shape=(h, w),
                    rays_cast=_per_tile(np.ones((h, w), np.int64), tile),
                    rays_traced=_per_tile(traced, tile), pixels_interpolated=_per_tile(interpolated, tile),
                    rays_hit=_per_tile(hit, tile), samples=_per_tile(counters[..., 0], tile),
                    cells_visited=_per_tile(counters[..., 1], tile),
                    cells_skipped=_per_tile(counters[..., 2], tile),
                    rays_early=_per_tile(counters[..., 3], tile), shading_entries=shading.N_CODES)


def render(scene: Scene, camera: Camera, options: RenderOptions | None = None) -> Frame:
    """Render one frame of a prepared scene, every pixel traced.  See :class:`Frame`."""
    options = options or RenderOptions()
    t0 = time.perf_counter()
    out = trace_pixels(scene, camera, options)
    seconds = time.perf_counter() - t0
    shape = out["hit"].shape
    sums = out["tile_sums"].astype(np.int64)
    cast = _per_tile(np.ones(shape, np.int64), int(options.tile))
    work = TileWork(tile=int(options.tile), image_shape=shape, rays_cast=cast, rays_traced=cast,
                    pixels_interpolated=np.zeros_like(cast), rays_hit=sums[..., 4],
                    samples=sums[..., 0], cells_visited=sums[..., 1], cells_skipped=sums[..., 2],
                    rays_early=sums[..., 3], shading_entries=shading.N_CODES)
    stats = work.totals()
    stats.update(rays_traced_in_kernel=out["traced_in_kernel"], tiles_seen=out["tiles_seen"],
                 block_overflow=out["block_overflow"], kernel_iterations=out["iterations"],
                 slots=options.slots, devices=out["devices"], seconds=seconds, image=list(shape))
    return Frame(rgba=out["rgba"], work=work, stats=stats, c_reference=scene.c_reference,
                 counters=out["counters"])


def render_sequence(scene: Scene, cameras, options: RenderOptions | None = None, progress: bool = False):
    """Render several views (one compiled kernel for all of them); yields Frames."""
    cams = list(cameras)
    it = cams
    if progress:
        from tqdm import tqdm
        it = tqdm(cams, desc="frames", unit="frame")
    for cam in it:
        yield render(scene, cam, options)
