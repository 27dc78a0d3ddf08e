"""A volume prepared for rendering: classification, normals, octree, device arrays (cached).

:func:`prepare` does everything that depends only on the volume and the transfer function
(classification, gradients and 13-bit normals, the opacity octree, the packed voxel array
on the device) and caches it per (voxels, transfer function, mode), so a new view redoes
none of it.  :class:`Scene` is the result; :func:`volren.rendering.render` renders views of it.

Packed voxel layout (uint32, x fastest, index ``(z * my + y) * mx + x``): bits 0-7
opacity (0-255), bits 8-20 the 13-bit normal code, bits 21-28 the colour index.
"""

from __future__ import annotations

import hashlib
import time
import warnings
from collections import OrderedDict
from dataclasses import dataclass, field, replace

import jax
import jax.numpy as jnp
import numpy as np

from .classify import Classified, IsoContours, RegionBoundary, classify, ct_tf_for, data_range, density_tf_for
from .errors import OptionsError, VolumeError
from .kernels import SceneArrays, block_rows
from .octree import Octree, build_octree
from .rules import DEFAULT, Rules, rules_for
from .volume import Volume, isotropic

# Level of the octree whose occupied cubes are projected to skip tiles and shorten rays.
BLOCK_LEVEL = 3
# Corner of a padding block: far outside any volume (see scene_from_classified).
DUMMY_BLOCK = -(1 << 20)


def pack_voxels(opacity, normal_code, colour_index) -> np.ndarray:
    """Pack per-voxel uint8 opacity, uint16 13-bit normal code, uint8 colour index.

    Inputs (mx, my, mz) indexed [x, y, z]; returns uint32 (mz * my * mx,), x fastest.
    """
    packed = (
        opacity.astype(np.uint32) | (normal_code.astype(np.uint32) & 8191) << 8 | colour_index.astype(np.uint32) << 21
    )
    return np.ascontiguousarray(packed.transpose(2, 1, 0)).reshape(-1)


def flat_xyz(a) -> np.ndarray:
    """(nx, ny, nz) array -> flat, x fastest."""
    return np.ascontiguousarray(np.asarray(a).transpose(2, 1, 0)).reshape(-1)


@dataclass(frozen=True, eq=False)
class Scene:
    """A volume prepared for rendering under one transfer function and mode."""

    volume: Volume | None  # None for a scene made from a classified volume alone
    tf: RegionBoundary | IsoContours
    rules: Rules  # the default or the C reference's (volren.rules), decided by prepare
    classified: Classified
    octree: Octree
    coloured: bool  # static in the kernel: a grey and a colour transfer function compile apart
    arrays: SceneArrays = field(repr=False)  # what the kernel reads, on the default device
    block_size: int = 8  # side of the occupied blocks in ``arrays.blocks`` (voxels)
    prep_seconds: float = 0.0
    voxel: tuple[float, float, float] = (1.0, 1.0, 1.0)  # physical size of a working voxel
    replicas: dict = field(default_factory=dict, repr=False)  # device ids -> replicated arrays

    @property
    def shape(self) -> tuple[int, int, int]:
        """Working-volume shape (the input minus one voxel on every side)."""
        return self.classified.shape


class TransparentVolumeWarning(UserWarning):
    """A volume that classifies to nothing visible under its transfer function."""


_CACHE: OrderedDict = OrderedDict()
_CACHE_SIZE = 4


def _volume_key(volume: Volume) -> str:
    h = hashlib.blake2b(digest_size=16)
    h.update(str((volume.shape, volume.data.dtype.str, volume.spacing)).encode())
    h.update(np.ascontiguousarray(volume.data).tobytes())
    return h.hexdigest()


def default_tf(volume: Volume):
    """The transfer function for a volume's kind that fits its data: region boundaries for
    CT, contours otherwise; the paper's for uint8 volumes, mapped onto the data's robust
    range for any other dtype (:func:`volren.classify.ct_tf_for`, ``density_tf_for``)."""
    return density_tf_for(volume.data) if volume.kind == "density" else ct_tf_for(volume.data)


MIN_SIDE = 4  # voxels per axis that prepare accepts (a working volume of 2 a side)


def prepare(volume: Volume, tf=None, *, c_reference: bool = False) -> Scene:
    """Classify, shade-code and octree a volume; cached per (voxels, spacing, tf, mode).

    Physical spacing.  The default mode renders in physical units: a volume whose voxels
    are not cubic is first resampled trilinearly to cubic voxels of its smallest spacing
    (:func:`volren.volume.isotropic`, at most twice the voxel count), and everything after
    (classification, octree, cameras made from ``scene.shape``) works on that grid;
    ``scene.voxel`` is the physical size of one of its voxels.  ``c_reference=True``
    keeps the C reference's voxel index space exactly (it is the test oracle): the
    spacing is ignored and ``scene.voxel`` is ``(1, 1, 1)``.  The choice becomes
    ``scene.rules`` (:mod:`volren.rules`), which every later stage reads.
    """
    if min(volume.shape) < MIN_SIDE:
        # classification drops a 1-voxel border and trilinear cells need 2 voxels a side
        raise VolumeError(
            f"{volume.name or 'volume'}: shape {tuple(volume.shape)} is too thin to render: every "
            f"side needs at least {MIN_SIDE} voxels (the working volume loses 1 on every side, and "
            f"trilinear cells need 2); pad it"
        )
    tf = default_tf(volume) if tf is None else tf
    rules = rules_for(bool(c_reference))
    if rules.c_reference and not isinstance(tf, RegionBoundary):
        raise OptionsError(
            "c_reference mode reproduces the C reference's CT classification: "
            "it needs a RegionBoundary transfer function"
        )
    key = (_volume_key(volume), tf, rules)
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    t0 = time.perf_counter()
    grid = isotropic(volume) if rules.resample else volume
    cl = classify(grid.data, tf, c_reference=rules.c_reference)
    if not np.any(cl.opacity):
        lo, hi = float(grid.data.min()), float(grid.data.max())
        warnings.warn(
            f"{volume.name or 'volume'}: the transfer function ({type(tf).__name__}) makes every voxel "
            f"transparent (data {lo:g} ... {hi:g}): the image will be empty; choose a CT ramp or "
            f"isovalues inside the data's range",
            TransparentVolumeWarning,
            stacklevel=2,
        )
    scene = scene_from_classified(cl, volume=volume, tf=tf, rules=rules, values=mip_values(grid.data))
    sx, sy, sz = (float(s) for s in grid.spacing) if rules.resample else (1.0, 1.0, 1.0)
    voxel = (sx, sy, sz)
    scene = replace(scene, prep_seconds=time.perf_counter() - t0, voxel=voxel)
    _CACHE[key] = scene
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return scene


def mip_values(data) -> np.ndarray:
    """The working volume's data (the input minus one voxel on every side, as classified)
    on the 0-255 scale as uint8, for maximum-intensity projection: uint8 data as it is,
    other types mapped linearly from their 0.5-99.5 percentile range
    (:func:`volren.classify.data_range`) and clipped."""
    a = np.asarray(data)[1:-1, 1:-1, 1:-1]
    if a.dtype == np.uint8:
        return np.ascontiguousarray(a)
    if a.dtype == np.bool_:
        return a.astype(np.uint8) * np.uint8(255)
    lo, hi = data_range(a)
    f = a.astype(np.float64)
    if not np.isfinite(hi - lo):  # a range spanning most of float64's: in halves, which do not overflow
        f, lo, hi = f / 2, lo / 2, hi / 2
    return np.rint(np.clip((f - lo) / (hi - lo), 0.0, 1.0) * 255.0).astype(np.uint8)


def scene_from_classified(cl, *, volume: Volume | None = None, tf=None, rules: Rules = DEFAULT, values=None) -> Scene:
    """Octree and device arrays for an already classified working volume.

    ``values``: uint8 of the working volume's shape, what maximum-intensity projection
    takes the maximum of (:func:`mip_values`; default the opacity).

    ``cl``: a :class:`volren.classify.Classified` (or any object with its four arrays);
    tests use this to render hand-made opacity fields.  ``rules``: the rules it is rendered
    by (:mod:`volren.rules`; the classification's own were chosen when ``cl`` was made).
    """
    t0 = time.perf_counter()
    tree = build_octree(cl.opacity)
    # white everywhere (CT): composite one grey channel instead of three
    coloured = not bool(np.all(np.asarray(cl.colour_lut) == 1.0))
    level = min(BLOCK_LEVEL, tree.top)
    occupied = np.argwhere(tree.levels[level]).astype(np.int32) << level
    # Padded with far-away dummy blocks (they project outside every image and touch no
    # tile) to one row per cell of the level (kernels.block_rows), so that a new transfer
    # function changes the scene's arrays and never the kernel's shapes: it recompiles
    # nothing.  The kernel projects only the chunks that hold occupied blocks, so the
    # padding costs no frame time (kernels.blocks.project_blocks).
    rows = block_rows(tree.levels[level].size)
    blocks = np.full((max(rows, len(occupied), 1), 3), DUMMY_BLOCK, np.int32)
    blocks[: len(occupied)] = occupied
    arrays = SceneArrays(
        packed=jnp.asarray(pack_voxels(cl.opacity, cl.normal_code, cl.colour_index)),
        empty_level=jnp.asarray(flat_xyz(tree.empty_level)),
        colour_lut=jnp.asarray(cl.colour_lut, jnp.float32),
        blocks=jnp.asarray(blocks),
        values=jnp.asarray(flat_xyz(cl.opacity if values is None else values)),
    )
    jax.block_until_ready(arrays)
    return Scene(
        volume=volume,
        tf=tf,
        rules=rules,
        classified=cl,
        octree=tree,
        coloured=coloured,
        arrays=arrays,
        block_size=1 << level,
        prep_seconds=time.perf_counter() - t0,
    )
