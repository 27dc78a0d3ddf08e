"""Per-tile work counters of one rendered frame: the simulator's input.

Pure NumPy, no JAX import, so that ``dashsim`` (which never imports jax) can read
the same records, either from this object's attributes or from the ``.npz`` file
that :meth:`TileWork.save` writes.

Tiles are ``tile x tile`` pixel squares in scan-line order: tile ``(ty, tx)`` covers
image rows ``ty*tile ... ty*tile + tile - 1`` and columns ``tx*tile ...``, clipped
at the image edge (edge tiles may hold fewer pixels).  Every per-tile array has
shape ``(tiles_y, tiles_x)`` and dtype int64.

Counter definitions (per tile, summed over the tile's pixels):

``rays_cast``
    Pixels of the tile (every pixel is a ray of the image plane):
    ``rays_cast = rays_traced + pixels_interpolated``.
``rays_traced``
    Rays actually traced: every pixel in the nonadaptive mode, including rays that miss
    the volume (the C reference counts them too); in adaptive mode, the corner and
    subdivision pixels (each traced once per frame).
``pixels_interpolated``
    Pixels filled by interpolation of traced ones (adaptive mode; 0 otherwise).
``rays_hit``
    Traced rays whose sample range inside the volume box is non-empty (at least one
    integer sample index ``k`` with the sample position inside ``[0, n-1]^3``).
``samples``
    Samples trilinearly interpolated: samples that lie in an occupied level-0
    octree cell (a cell some of whose 8 voxels has non-zero opacity) and were
    reached before the ray stopped.  Samples in empty cells are never
    interpolated, whether or not the octree skip is on (with it off they are
    counted, since the kernel then interpolates them).
``cells_visited``
    Octree nodes examined.  At each sample position the traversal descends from
    the root (level ``top``) towards level 0 and stops at the first empty node; a
    descent that stops at an empty node of level ``L`` examined ``top - L + 1``
    nodes, a descent that reaches an occupied level-0 cell examined ``top + 1``.
    Zero when the octree is switched off.
``cells_skipped``
    Descents that ended at an empty node, each followed by a leap of the ray to
    the exit of that node's cube.
``rays_early``
    Rays stopped by early ray termination (accumulated opacity passed the cutoff
    before the ray's last sample).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# the record contract is written once, in dashsim.schema (pure Python: this file still loads on its own)
from dashsim.schema import TILEWORK_COUNTERS as COUNTERS
from dashsim.schema import tile_grid


@dataclass(frozen=True)
class TileWork:
    """Counters of one frame, per tile; see the module docstring for definitions."""

    tile: int
    image_shape: tuple[int, int]  # (height, width) in pixels
    rays_cast: np.ndarray  # (tiles_y, tiles_x) int64
    rays_traced: np.ndarray
    pixels_interpolated: np.ndarray
    rays_hit: np.ndarray
    samples: np.ndarray
    cells_visited: np.ndarray
    cells_skipped: np.ndarray
    rays_early: np.ndarray
    shading_entries: int = 0  # shading-table entries computed for this frame
    extra: dict = field(default_factory=dict)  # optional further per-tile arrays

    @property
    def grid(self) -> tuple[int, int]:
        """(tiles_y, tiles_x)."""
        return self.rays_cast.shape

    def totals(self) -> dict[str, int]:
        """Each counter summed over the frame."""
        out = {name: int(getattr(self, name).sum()) for name in COUNTERS}
        out.update({name: int(np.asarray(a).sum()) for name, a in self.extra.items()})
        out["shading_entries"] = int(self.shading_entries)
        out["tiles"] = int(np.prod(self.grid))
        return out

    def arrays(self) -> dict[str, np.ndarray]:
        """The ``.npz`` record: ``tile``, ``image_shape``, ``shading_entries``, the counters,
        and each ``extra`` array as ``extra_<name>`` (dashsim's ``dashsim.schema`` reads it)."""
        arrays = dict(
            tile=np.int64(self.tile),
            image_shape=np.asarray(self.image_shape),
            shading_entries=np.int64(self.shading_entries),
        )
        arrays.update({name: np.asarray(getattr(self, name)) for name in COUNTERS})
        arrays.update({"extra_" + k: np.asarray(v) for k, v in self.extra.items()})
        return arrays

    def save(self, path: str | Path, extra: dict | None = None) -> None:
        """Write the record as an ``.npz`` (atomic, :mod:`volren.atomic`); ``extra``: more
        arrays for the same file (e.g. the access trace, :mod:`volren.access_trace`)."""
        with _atomic_target()(path) as tmp, open(tmp, "xb") as fh:
            np.savez(fh, **self.arrays(), **(extra or {}))  # type: ignore[arg-type]  # (numpy's stub: a key might be allow_pickle)

    @classmethod
    def load(cls, path: str | Path) -> TileWork:
        from .errors import reading_record  # here: this module also loads on its own (dashsim's tests)

        with reading_record(path, "TileWork"), np.load(path) as z:
            tile, shape, entries, counts, extra = _checked_fields(z)
            return cls(tile=tile, image_shape=shape, shading_entries=entries, extra=extra, **counts)


def _checked_fields(z):
    """The record's fields checked against what the record implies, before anything is
    built from them (dashsim's checks of the same record, :mod:`dashsim.schema`; their
    errors name the field): ``tile`` and ``image_shape`` at most ``MAX_IMAGE_SIDE``, every
    counter and extra array of the tile grid they imply, counts non-negative integers,
    ``rays_cast`` the pixels of each tile.  Returns ``(tile, image_shape, shading_entries,
    counters, extra)``."""
    from dashsim.errors import RecordError  # (as the checks above: reading_record names the file)
    from dashsim.schema import MAX_IMAGE_SIDE, int_array, scalar_int
    from dashsim.work import _per_tile

    tile = scalar_int(z["tile"], "tile", 1, MAX_IMAGE_SIDE)
    h, w = (int(v) for v in int_array(z["image_shape"], "image_shape", (2,), 1, MAX_IMAGE_SIDE))
    grid = tile_grid((h, w), tile)
    where = f" (image_shape {(h, w)} at tile {tile})"
    counts = {name: _per_tile(z[name], grid, name, where) for name in COUNTERS}
    extra = {k[6:]: z[k] for k in z.files if k.startswith("extra_")}
    for k, a in extra.items():
        if np.shape(a) != grid:
            raise RecordError(f"extra_{k}: shape {np.shape(a)} does not match the tile grid {grid}{where}")
    # every pixel is a ray of the image plane: rays_cast is fixed by the image and the tile
    ys, xs = np.arange(grid[0]) * tile, np.arange(grid[1]) * tile
    pixels = np.minimum(tile, h - ys)[:, None] * np.minimum(tile, w - xs)[None, :]
    if not np.array_equal(counts["rays_cast"], pixels):
        raise RecordError(f"rays_cast: does not count each tile's pixels{where}")
    entries = scalar_int(z["shading_entries"], "shading_entries", 0)
    return tile, (h, w), entries, counts, extra


def _atomic_target():
    """volren.atomic's ``atomic_target``, also when this file is loaded on its own (it is
    pure NumPy so that readers without jax, such as dashsim's tests, can load it): then
    dashsim's, which volren's wraps."""
    try:
        from .atomic import atomic_target
    except ImportError:
        from dashsim.files import atomic_target
    return atomic_target
