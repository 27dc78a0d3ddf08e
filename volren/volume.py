"""Voxel volumes: the :class:`Volume` container, the project's data sets and :func:`load`.

Pure NumPy/SciPy (never imports jax), so the simulator and host-side tools can use it.
File formats live in :mod:`volren.formats` (and :mod:`volren.io` for the optional
libraries), synthetic volumes in :mod:`volren.phantoms`, density maps of atomic models
in :mod:`volren.density`.

Contract
--------
* ``Volume.data`` is a 3-D array of shape ``(nx, ny, nz)`` indexed ``data[x, y, z]``;
  it is C-contiguous and **read-only** (a read-only view, so cached volumes cannot be
  corrupted by a caller; copy it to edit).  CT scans and density maps are ``uint8``
  (0..255), as in the paper; other files may hold other dtypes, but every value must
  be finite.  Every side is at least 3 voxels (central differences need both
  neighbours).
* ``Volume.spacing`` is the voxel size per axis, ``(sx, sy, sz)``, in arbitrary units.
  Files without spacing information (``.den``, ``.npy``, raw) give ``(1, 1, 1)``;
  header formats give their own.  The data sets carry their real spacing:
  head-scaleddown2 and -4 ``(1, 1, 2)`` (:data:`HEAD_SPACING`), head and headsmall cubic
  voxels, 1ubi its grid step relative to the smallest (1 x 1.055 x 3.94).  The default
  rendering mode resamples to cubic voxels (:func:`isotropic`, in
  :func:`volren.scene.prepare`); the C-reference mode renders in voxel index space, as
  the C reference does, whatever the spacing.
* ``Volume.kind`` selects the classification: ``"ct"`` (region boundaries) or
  ``"density"`` (isovalue contours).

Entry points: :func:`load` (path or built-in name), :func:`dataset` (the paper's data
sets, read from :func:`data_dir`), :func:`resample`, :func:`describe`.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .errors import VolumeError, VolumeFormatError, VolumeTypeError

# the container lives in volren.voxels: the readers import it from there, so they need not
# import this module, which loads them (no import circle); re-exported here
from .voxels import Volume

__all__ = [
    "Volume",
    "VolumeFormatError",
    "resample",
    "isotropic",
    "HEAD_SPACING",
    "FILE_FORMATS",
    "file_suffix",
    "data_dir",
    "dataset",
    "DATASETS",
    "BUILTINS",
    "load",
    "describe",
]

# --------------------------------------------------------------------------- resampling


def resample(volume: Volume, shape: Sequence[int], *, spacing=None) -> Volume:
    """Trilinear resampling to ``shape``: ``scipy.ndimage.zoom(data.astype(float32),
    zoom, order=1)`` (corner voxels map to corner voxels), then for integer volumes
    ``np.rint`` and clip to the dtype's range (uint8 stays uint8); float volumes stay
    float32.  ``spacing`` defaults to the old spacing times ``(n_in - 1) / (n_out - 1)``.
    """
    shape = tuple(int(n) for n in shape)
    if len(shape) != 3 or min(shape) < 3:
        raise VolumeError(f"resample: shape must be 3 sides >= 3, got {shape}")
    src = volume.shape
    # zoom's output side is round(n_in * factor); with factor = n_out / n_in that
    # product is n_out to within one ulp, so the shape is exactly the one asked for.
    factors = [o / i for o, i in zip(shape, src)]
    import scipy.ndimage  # here, not at the top: a second of import that loading a volume never needs

    out = scipy.ndimage.zoom(volume.data.astype(np.float32), zoom=factors, order=1)
    if out.shape != shape:  # explicit, so it also holds under python -O
        raise AssertionError(f"resample: zoom gave shape {out.shape}, expected {shape}")
    dt = volume.data.dtype
    if dt.kind in "iub":
        info = np.iinfo(dt) if dt.kind != "b" else None
        lo, hi = (info.min, info.max) if info else (0, 1)
        out = np.clip(np.rint(out), lo, hi).astype(dt)
    if spacing is None:
        spacing = tuple(s * (i - 1) / (o - 1) for s, i, o in zip(volume.spacing, src, shape))
    return Volume(out, spacing=spacing, name=volume.name, kind=volume.kind)


# --------------------------------------------------------------------------- datasets

DATASETS: dict[str, str] = {
    "head-scaleddown2": "CT head, 128 x 128 x 56 (head-scaleddown2.den)",
    "head-scaleddown4": "CT head, 64 x 64 x 28 (head-scaleddown4.den)",
    "head": "head-scaleddown2 resampled trilinearly to 256 x 256 x 226 (the paper's head)",
    "headsmall": "head-scaleddown2 resampled trilinearly to 128 x 128 x 113 (the paper's headsmall)",
    "1ubi": "electron density of ubiquitin (1ubi.pdb), 300 x 300 x 91",
}
BUILTINS: dict[str, str] = {
    "phantom": "CT-like head phantom, 128 x 128 x 112",
    "head-phantom": "same as 'phantom'",
    "orientation": "orientation phantom: 1 cube on +x, 2 on +y, 3 on +z, 64^3",
}
_RESAMPLED = {"head": (256, 256, 226), "headsmall": (128, 128, 113)}
HEAD_SPACING = (1.0, 1.0, 2.0)
"""Voxel size of head-scaleddown2 and head-scaleddown4 in units of their x side: the
scan's slices (z) are twice as far apart as its pixels (x, y); docs/c-reference.md, "The data sets"."""


def isotropic(volume: Volume, voxel: float | None = None, *, max_growth: float = 2.0) -> Volume:
    """``volume`` resampled trilinearly to cubic voxels, spanning the same physical box.

    The voxel side is ``voxel`` (default: the smallest spacing, so no axis loses
    resolution), made larger where that would give more than ``max_growth`` times the
    input's voxel count (so memory stays bounded: 1UBI's 1 x 1.055 x 3.94 map would
    otherwise grow 4x).  Output voxel ``i`` along an axis lies at physical ``i * h``
    from the first input voxel (``scipy.ndimage.affine_transform``, order 1), for
    ``i * h`` up to the input's extent ``(n - 1) s``.  Integer volumes are rounded and
    clipped to their dtype (uint8 stays uint8), float ones are float32.  A volume
    whose voxels are already cubic is returned as it is.
    """
    sp = np.asarray(volume.spacing, np.float64)
    n = np.asarray(volume.shape, np.int64)
    if voxel is None and np.all(sp == sp[0]):
        return volume
    extent = (n - 1) * sp
    h = float(sp.min()) if voxel is None else float(voxel)
    if not (np.isfinite(h) and h > 0):
        raise VolumeError(f"isotropic: voxel size must be positive, got {voxel!r}")

    def shape_for(h: float) -> np.ndarray:
        return np.floor(extent / h + 1e-6).astype(np.int64) + 1

    if voxel is None:
        limit = max_growth * float(np.prod(n))
        while float(np.prod(shape_for(h))) > limit:
            h *= 1.01
    shape = shape_for(h)
    if np.any(shape < 3):
        raise VolumeError(f"isotropic: voxel size {h:g} leaves fewer than 3 voxels on an axis of {volume!r}")
    import scipy.ndimage  # as in resample

    out = scipy.ndimage.affine_transform(
        volume.data.astype(np.float32), h / sp, output_shape=tuple(shape), order=1, mode="nearest"
    )
    dt = volume.data.dtype
    if dt.kind in "iub":
        info = np.iinfo(dt) if dt.kind != "b" else None
        lo, hi = (info.min, info.max) if info else (0, 1)
        out = np.clip(np.rint(out), lo, hi).astype(dt)
    return Volume(out, spacing=(h, h, h), name=volume.name, kind=volume.kind)


def data_dir() -> Path:
    """Where the shared data files live: ``$VOLREN_DATA`` if set, else
    ``<repo root>/../shared/data`` (repo root = the parent of the ``volren`` package)."""
    env = os.environ.get("VOLREN_DATA")
    if env:
        return Path(env).expanduser()
    return (Path(__file__).resolve().parent.parent / ".." / "shared" / "data").resolve()


def _data_file(name: str) -> Path:
    p = data_dir() / name
    if not p.is_file():
        raise FileNotFoundError(
            f"data file {name!r} not found at {p} (set the VOLREN_DATA environment variable "
            f"to the folder that holds it)"
        )
    return p


@functools.lru_cache(maxsize=16)
def _dataset_cached(name: str, directory: str) -> Volume:
    del directory  # part of the cache key only: a changed VOLREN_DATA is a new entry
    from .datacache import cached_array
    from .density import density_from_pdb, pdb_grid, read_pdb_atoms
    from .formats import read_den

    if name in ("head-scaleddown2", "head-scaleddown4"):
        v = read_den(_data_file(f"{name}.den"), name=name)
        return Volume(v.data, spacing=HEAD_SPACING, name=name, kind="ct")
    if name in _RESAMPLED:
        src = dataset("head-scaleddown2")
        # The paper's head and headsmall have cubic voxels: 226 = 2 x 113 slices of the
        # original scan, whose slices are twice as far apart as its pixels.  (Corner to
        # corner, 256 x 256 x 226 from head-scaleddown2 gives 0.498 x 0.498 x 0.489: the
        # 2% is the paper's choice of 226 slices, within what head-scaleddown2's own
        # slice spacing is known to.)  Cubic, so the default mode renders them as they are.
        side = src.spacing[0] * (src.shape[0] - 1) / (_RESAMPLED[name][0] - 1)
        # built once per machine (seconds), then read from the disk cache (volren.datacache)
        data = cached_array(
            name,
            "resample-v1",
            [_data_file("head-scaleddown2.den")],
            lambda: resample(src, _RESAMPLED[name]).data,
            shape=_RESAMPLED[name],
        )
        return Volume(data, spacing=(side,) * 3, name=name, kind="ct")
    if name == "1ubi":
        pdb, shape = _data_file("1ubi.pdb"), (300, 300, 91)
        data = cached_array(name, "density-v1", [pdb], lambda: density_from_pdb(pdb, shape=shape).data, shape=shape)
        # the grid's spacing needs only the atoms' box, not the density sum
        _, step = pdb_grid(read_pdb_atoms(pdb)[0], shape)
        sx, sy, sz = (float(s) for s in step / step.min())
        return Volume(data, spacing=(sx, sy, sz), name=name, kind="density")
    raise VolumeError(f"unknown dataset {name!r}; datasets: {', '.join(DATASETS)}")


def dataset(name: str) -> Volume:
    """One of the project's named data sets (:data:`DATASETS`), read from
    :func:`data_dir`; derived ones (resampled heads, the 1ubi density map) are computed
    once and cached in memory.  A missing file raises FileNotFoundError naming the file
    and the VOLREN_DATA variable."""
    if name not in DATASETS:
        raise VolumeError(f"unknown dataset {name!r}; datasets: {', '.join(DATASETS)}")
    volume = _dataset_cached(name, str(data_dir()))
    from .atomic import note_input

    for p in dataset_sources(name):  # also when it comes from the memory cache
        note_input(p)
    return volume


def input_files(spec: str | os.PathLike) -> list[Path]:
    """What loading ``spec`` reads, known before it is read (a command's outputs may not
    replace it): an existing path (a folder: its files; a ``.dcm`` file: its folder's
    series), else a data set's source files (:func:`dataset_sources`), else []."""
    p = Path(os.fspath(spec))
    if p.exists():
        return [p.parent if p.is_file() and file_suffix(p) == ".dcm" else p]
    return dataset_sources(str(spec))


def dataset_sources(name: str) -> list[Path]:
    """The files of :func:`data_dir` that the data set ``name`` is made from (what a
    command's outputs may not replace); [] for a name that is not a data set."""
    if name not in DATASETS:
        return []
    source = "1ubi.pdb" if name == "1ubi" else f"{name if name.startswith('head-scaled') else 'head-scaleddown2'}.den"
    return [data_dir() / source]


# file suffix -> (module, reader); a folder ending in .zarr is a zarr array, any other
# folder a DICOM series.  The readers behind "io" need the optional extra volren[io].
FILE_FORMATS: dict[str, tuple[str, str]] = {
    ".den": ("formats", "read_den"),
    ".npy": ("formats", "read_npy"),
    ".raw": ("formats", "read_raw"),
    ".pdb": ("density", "density_from_pdb"),
    ".nii": ("formats", "read_nifti"),
    ".nii.gz": ("formats", "read_nifti"),
    ".nrrd": ("formats", "read_nrrd"),
    ".nhdr": ("formats", "read_nrrd"),
    ".tif": ("tiff", "read_tiff"),
    ".tiff": ("tiff", "read_tiff"),
    ".zarr": ("formats", "read_zarr"),
    ".mrc": ("formats", "read_mrc"),
    ".map": ("formats", "read_mrc"),
    ".ccp4": ("formats", "read_mrc"),
    ".cif": ("density", "density_from_structure"),
    ".mmcif": ("density", "density_from_structure"),
    ".dcm": ("dicom", "read_dicom"),
}
_EXTENSIONS = tuple(FILE_FORMATS)


def file_suffix(path: str | os.PathLike) -> str:
    """The format suffix of a path, lower case (``.nii.gz`` counts as one)."""
    n = Path(path).name.lower()
    return ".nii.gz" if n.endswith(".nii.gz") else Path(n).suffix


def _valid_names() -> str:
    return (
        f"built-ins: {', '.join(BUILTINS)}; datasets: {', '.join(DATASETS)}; "
        f"or a file path ending in {', '.join(_EXTENSIONS)} (or a DICOM folder)"
    )


def load(spec: str | os.PathLike, **kw: Any) -> Volume:
    """A volume from a file path or a built-in name.

    * A file by its suffix (:data:`FILE_FORMATS`): ``*.den`` -> :func:`~volren.formats.read_den`;
      ``*.npy`` -> :func:`~volren.formats.read_npy` (``order=``); ``*.raw`` ->
      :func:`~volren.formats.read_raw` (needs ``shape=`` and ``dtype=``); ``*.pdb`` ->
      :func:`~volren.density.density_from_pdb` (``shape=``, ``sigma=``, ``margin=``,
      ``method="gaussian"|"gemmi"``); and
      through the optional libraries of ``volren[io]``: NIfTI, NRRD, TIFF stacks, zarr
      folders, CCP4/MRC maps, mmCIF structures, DICOM series (a folder, or one of its
      ``.dcm`` files).
    * ``"phantom"`` / ``"head-phantom"`` -> :func:`~volren.phantoms.phantom_head` (``shape=``),
      ``"orientation"`` -> :func:`~volren.phantoms.phantom_orientation` (``shape=``), or a
      name in :data:`DATASETS` -> :func:`dataset` (no keywords).

    An existing file wins over a built-in of the same name.  Anything else raises
    ValueError listing the valid names.
    """
    import importlib

    s = os.fspath(spec)
    p = Path(s)
    ext = file_suffix(p)
    if ext in FILE_FORMATS or p.exists():
        if not p.exists():
            raise FileNotFoundError(f"volume file not found: {p}")
        if p.is_dir():
            module, reader = FILE_FORMATS[".zarr"] if ext == ".zarr" else FILE_FORMATS[".dcm"]
        elif ext in FILE_FORMATS and ext != ".zarr":
            module, reader = FILE_FORMATS[ext]
        else:
            raise VolumeError(f"{p}: unsupported file type {ext or '(no suffix)'!r}; {_valid_names()}")
        if reader == "read_raw" and ("shape" not in kw or "dtype" not in kw):
            raise VolumeTypeError(f"{p}: a .raw file needs shape=(nx, ny, nz) and dtype= keywords")
        read = getattr(importlib.import_module(f"volren.{module}"), reader)
        from .atomic import note_input

        for f in input_files(p):  # a command's outputs may not replace what it reads
            note_input(f)
        try:
            return read(p, **kw)
        except (VolumeError, OSError):
            raise
        except (ValueError, EOFError) as exc:  # a reader's library refusing the file's contents
            raise VolumeFormatError(f"{p}: cannot read it as {ext or 'a volume'}: {exc}") from exc
    if s in ("phantom", "head-phantom"):
        from .phantoms import phantom_head

        return phantom_head(**kw)
    if s == "orientation":
        from .phantoms import phantom_orientation

        return phantom_orientation(**kw)
    if s in DATASETS:
        if kw:
            raise VolumeTypeError(f"dataset {s!r} takes no keywords, got {sorted(kw)}")
        return dataset(s)
    raise VolumeError(f"unknown volume {s!r}; {_valid_names()}")


def describe(volume: Volume) -> dict[str, Any]:
    """Summary for ``volren info``: name, kind, shape, dtype, min/max/mean, spacing,
    size in bytes (plain Python types, JSON-ready)."""
    d = volume.data
    return {
        "name": volume.name,
        "kind": volume.kind,
        "shape": list(volume.shape),
        "dtype": str(d.dtype),
        "min": float(d.min()),
        "max": float(d.max()),
        "mean": float(d.mean(dtype=np.float64)),
        "spacing": list(volume.spacing),
        "nbytes": int(d.nbytes),
    }
