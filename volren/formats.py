"""Volume file formats: ``.den`` (the C reference's), ``.npy`` and headerless raw voxels.

Pure NumPy (never imports jax).  Readers return a :class:`volren.volume.Volume` indexed
``data[x, y, z]``; in files (``.den`` and raw with ``order="xyz"``) x varies fastest:
voxel ``(x, y, z)`` is at flat index ``((z * ny) + y) * nx + x``.  Writers are atomic
(:mod:`volren.atomic`).  Malformed files raise :class:`volren.volume.VolumeFormatError`
naming the file and the problem.

The axis-order option (``order=``, the command line's ``--order``; :data:`ORDERS`) means one
thing for every reader that takes it (``.npy``, raw, zarr): it names the axes of the
stored array in index order, ``"zyx"`` meaning the array is indexed ``[z, y, x]``; the
reader transposes it to ``[x, y, z]`` (and a zarr ``spacing`` attribute with it).  How
the array lies in memory is the container's business (``.npy`` and zarr record C or
Fortran order); a raw file has no container and is read first index fastest (Fortran
order, as ``.den``, NRRD and NIfTI store voxels), so raw ``"xyz"`` is x fastest in the
file and ``"zyx"`` z fastest.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .atomic import write_bytes
from .errors import MissingDependencyError, VolrenError, VolumeError, VolumeFormatError
from .voxels import Volume

__all__ = [
    "DenHeader",
    "DEN_HEADER_BYTES",
    "ORDERS",
    "MissingDependencyError",
    "require",
    "read_den_header",
    "read_den",
    "write_den",
    "read_npy",
    "read_raw",
    "read_nifti",
    "read_nrrd",
    "read_zarr",
    "read_mrc",
]

ORDERS = ("xyz", "zyx")
EXTRA = "io"
"""The optional-dependency extra that holds the format libraries: ``pip install 'volren[io]'``."""


def require(module: str, what: str, *, package: str | None = None, extra: str = EXTRA):
    """Import ``module`` or raise :class:`MissingDependencyError` naming the extra
    (``what``: what needs it, e.g. "reading NIfTI files")."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise MissingDependencyError(
            f"{what} needs the {package or module!r} package: pip install 'volren[{extra}]'"
        ) from None


# --------------------------------------------------------------------------- .den

_DEN_HEADER = struct.Struct("<29hi")  # version, 27 int16 fields, warps; int32 map_length
DEN_HEADER_BYTES = _DEN_HEADER.size  # 62
assert DEN_HEADER_BYTES == 62


@dataclass(frozen=True)
class DenHeader:
    """The 62-byte header of a ``.den`` file (all per-axis triples are (x, y, z))."""

    version: int
    orig_min: tuple[int, int, int]
    orig_max: tuple[int, int, int]
    orig_len: tuple[int, int, int]
    extr_min: tuple[int, int, int]
    extr_max: tuple[int, int, int]
    extr_len: tuple[int, int, int]
    map_min: tuple[int, int, int]
    map_max: tuple[int, int, int]
    map_len: tuple[int, int, int]
    warps: int
    map_length: int


def _parse_den_header(path: Path, raw: bytes, file_size: int) -> DenHeader:
    if len(raw) < DEN_HEADER_BYTES:
        raise VolumeFormatError(
            f"{path}: truncated header: a .den file starts with a {DEN_HEADER_BYTES}-byte "
            f"header, file holds {file_size} bytes"
        )
    v = _DEN_HEADER.unpack(raw[:DEN_HEADER_BYTES])
    t = [tuple(v[1 + 3 * i : 4 + 3 * i]) for i in range(9)]
    h = DenHeader(v[0], *t, warps=v[28], map_length=v[29])  # type: ignore[arg-type, misc]  # (9 triples: mypy cannot count *t)
    if h.version != 1:
        raise VolumeFormatError(f"{path}: unsupported .den version {h.version} (expected 1)")
    for field in ("orig_len", "extr_len", "map_len"):
        lens = getattr(h, field)
        if any(n <= 0 for n in lens):
            raise VolumeFormatError(f"{path}: non-positive length in header: {field} = {lens}")
    if h.map_length <= 0:
        raise VolumeFormatError(f"{path}: non-positive length in header: map_length = {h.map_length}")
    prod = int(np.prod(h.map_len, dtype=np.int64))
    if h.map_length != prod:
        raise VolumeFormatError(
            f"{path}: map_length mismatch: header says map_length = {h.map_length}, but "
            f"map_len {h.map_len} gives {prod} voxels"
        )
    body = file_size - DEN_HEADER_BYTES
    if body < h.map_length:
        raise VolumeFormatError(
            f"{path}: truncated: header says {h.map_length} voxels, file holds {body} bytes after the header"
        )
    if body > h.map_length:
        raise VolumeFormatError(
            f"{path}: trailing bytes: header says {h.map_length} voxels, file holds {body} "
            f"bytes after the header ({body - h.map_length} extra)"
        )
    return h


def read_den_header(path: str | os.PathLike) -> DenHeader:
    """Read and validate the header of a ``.den`` file (checks the file size too)."""
    path = Path(path)
    size = path.stat().st_size
    with open(path, "rb") as f:
        raw = f.read(DEN_HEADER_BYTES)
    return _parse_den_header(path, raw, size)


def read_den(path: str | os.PathLike, *, kind: str = "ct", name: str | None = None) -> Volume:
    """Read a ``.den`` volume (see ``shared/data/README.md``) as a uint8 :class:`Volume`.

    The header is validated: version 1, every length positive, map_length equal to the
    product of map_len, and a file of exactly 62 + map_length bytes.  Any mismatch raises
    :class:`VolumeFormatError` naming the file and the problem; nothing is reshaped
    silently.  Spacing is (1, 1, 1): the format stores none.
    """
    path = Path(path)
    raw = path.read_bytes()
    h = _parse_den_header(path, raw, len(raw))
    nx, ny, nz = h.map_len
    flat = np.frombuffer(raw, dtype=np.uint8, count=h.map_length, offset=DEN_HEADER_BYTES)
    # File order: x fastest, so the C-order array is [z, y, x]; transpose to [x, y, z].
    data = np.ascontiguousarray(flat.reshape(nz, ny, nx).transpose(2, 1, 0))
    return Volume(data, name=path.stem if name is None else name, kind=kind)


def write_den(path: str | os.PathLike, volume: Volume | np.ndarray) -> None:
    """Write a uint8 volume as a ``.den`` file, atomically (temp file + ``os.replace``).

    The header gets min 0, max n - 1 and len n per axis for the orig, extr and map
    boxes, warps 0, and map_length = nx * ny * nz.
    """
    data = volume.data if isinstance(volume, Volume) else np.asarray(volume)
    if data.dtype != np.uint8:
        raise VolumeError(f"write_den: .den stores uint8 voxels, got dtype {data.dtype}")
    if data.ndim != 3:
        raise VolumeError(f"write_den: data must be 3-D (nx, ny, nz), got shape {data.shape}")
    shape = tuple(int(n) for n in data.shape)
    if any(n <= 0 or n > 32767 for n in shape):
        raise VolumeError(f"write_den: every side must be in 1..32767 (int16 header), got {shape}")
    mins = (0, 0, 0)
    maxs = tuple(n - 1 for n in shape)
    fields = [1, *mins, *maxs, *shape, *mins, *maxs, *shape, *mins, *maxs, *shape, 0, int(np.prod(shape))]
    header = _DEN_HEADER.pack(*fields)
    body = np.ascontiguousarray(data.transpose(2, 1, 0)).tobytes()  # x fastest
    write_bytes(path, [header, body])


# --------------------------------------------------------------------------- .npy, raw


def read_npy(
    path: str | os.PathLike, *, kind: str = "ct", spacing=(1.0, 1.0, 1.0), order: str = "xyz", name: str | None = None
) -> Volume:
    """Read a 3-D ``.npy`` array (no pickles).

    ``order`` (module docstring): ``"xyz"`` (the default), the array is already indexed
    ``[x, y, z]``; ``"zyx"``, it is indexed ``[z, y, x]``, as numpy image stacks usually
    are (slices first), and is transposed.  C- and Fortran-ordered files read alike.
    """
    path = Path(path)
    _check_order(order, "read_npy")
    try:
        data = np.load(path, allow_pickle=False)
    except ValueError as exc:
        raise VolumeFormatError(f"{path}: not a plain .npy array: {exc}") from exc
    if data.ndim != 3:
        raise VolumeFormatError(f"{path}: expected a 3-D array (nx, ny, nz), got shape {data.shape}")
    if not data.dtype.isnative:
        data = data.astype(data.dtype.newbyteorder("="))
    return Volume(_as_xyz(data, order), spacing=spacing, name=path.stem if name is None else name, kind=kind)


def _as_xyz(data: np.ndarray, order: str):
    """An array indexed in ``order`` (:data:`ORDERS`) as one indexed ``[x, y, z]``."""
    return data if order == "xyz" else data.transpose(2, 1, 0)


def _check_order(order: str, what: str) -> None:
    """The one check (and message) of the axis-order option, for every reader."""
    if order not in ORDERS:
        raise VolumeError(
            f"{what}: order must be 'xyz' (indexed [x, y, z]) or 'zyx' (indexed [z, y, x]), got {order!r}"
        )


def read_raw(
    path: str | os.PathLike,
    shape: Sequence[int],
    dtype: Any = np.uint8,
    order: str = "xyz",
    *,
    kind: str = "ct",
    spacing=(1.0, 1.0, 1.0),
    name: str | None = None,
) -> Volume:
    """Read headerless voxels of ``shape = (nx, ny, nz)`` and ``dtype``.

    ``order`` (module docstring): the stored array's index order, the file holding it
    first index fastest; so ``"xyz"`` (the default): x varies fastest (like ``.den``);
    ``"zyx"``: z varies fastest (the C order of ``data[x, y, z]``).  ``dtype`` may carry a byte order
    (``"<u2"``, ``">f4"``); the result is converted to native byte order.  The file size
    must equal ``nx * ny * nz * itemsize`` exactly.
    """
    path = Path(path)
    dt = np.dtype(dtype)
    shape = tuple(int(n) for n in shape)
    if len(shape) != 3 or any(n <= 0 for n in shape):
        raise VolumeError(f"read_raw: shape must be 3 positive ints (nx, ny, nz), got {shape}")
    _check_order(order, "read_raw")
    expected = int(np.prod(shape)) * dt.itemsize
    size = path.stat().st_size
    if size != expected:
        raise VolumeFormatError(
            f"{path}: size mismatch: shape {shape} of {dt} ({dt.itemsize} bytes each) needs "
            f"{expected} bytes, file holds {size}"
        )
    flat = np.fromfile(path, dtype=dt, count=int(np.prod(shape)))
    # the array indexed in `order`, first index fastest (Fortran order), then to [x, y, z]
    stored = flat.reshape(shape if order == "xyz" else shape[::-1], order="F")
    data = np.ascontiguousarray(_as_xyz(stored, order)).astype(dt.newbyteorder("="), copy=False)
    return Volume(data, spacing=spacing, name=path.stem if name is None else name, kind=kind)


# --------------------------------------------------------------------------- through libraries (extra "io")
#
# Every reader returns data indexed [x, y, z] with the file's own voxel spacing; where
# the header says how the voxel axes lie in space (NIfTI's affine), the axes are turned
# to the nearest of +x = right, +y = anterior, +z = superior (RAS).


def _name(path: Path, name: str | None) -> str:
    if name is not None:
        return name
    n = path.name
    for ext in (".nii.gz", ".ome.zarr", ".ome.tif", ".ome.tiff"):
        if n.lower().endswith(ext):
            return n[: -len(ext)]
    return path.stem


def _spacing3(values, path: Path, what: str) -> tuple[float, float, float]:
    try:
        sp = tuple(float(v) for v in values)
    except (TypeError, ValueError):
        raise VolumeFormatError(f"{path}: bad {what} {values!r}") from None
    if len(sp) != 3 or not all(np.isfinite(v) and v > 0 for v in sp):
        raise VolumeFormatError(f"{path}: {what} must be 3 positive numbers, got {values!r}")
    return sp


def _check3d(data, path: Path) -> np.ndarray:
    data = np.asarray(data)
    if data.ndim == 4 and data.shape[-1] == 1:
        data = data[..., 0]
    if data.ndim != 3:
        raise VolumeFormatError(f"{path}: expected a 3-D volume, got an array of shape {data.shape}")
    if data.dtype.kind not in "biuf":
        raise VolumeFormatError(f"{path}: voxels must be numeric, got dtype {data.dtype}")
    if not data.dtype.isnative:
        data = data.astype(data.dtype.newbyteorder("="))
    return data


_PATH_ERRORS = (FileNotFoundError, PermissionError, IsADirectoryError, NotADirectoryError)


def _one_line(exc: BaseException) -> str:
    """``exc`` as ``Type: first line`` (library messages can span lines, the CLI prints one)."""
    kind = type(exc)
    name = kind.__name__ if kind.__module__ == "builtins" else f"{kind.__module__}.{kind.__name__}"
    text = str(exc).strip().splitlines()
    return f"{name}: {text[0]}" if text else name


@contextmanager
def _decoding(path: Path, fmt: str) -> Iterator[None]:
    """Reading ``path`` as ``fmt`` through its library: any failure of the library on the
    file's contents (a corrupt zlib / bz2 / codec stream, a bad header, a short body)
    becomes one :class:`VolumeFormatError` naming the file and the format.  volren's own
    errors pass through, and so do a missing or unreadable path and MemoryError, which are
    not the contents' fault."""
    try:
        yield
    except (VolrenError, MemoryError, *_PATH_ERRORS):
        raise
    except Exception as exc:  # libraries raise anything from zlib.error to RuntimeError on bad data
        raise VolumeFormatError(f"{path}: not a readable {fmt} ({_one_line(exc)})") from exc


@contextmanager
def _quiet(logger: str) -> Iterator[None]:
    """Silence a library's logged warnings while it reads (tifffile logs each bad tag of a
    damaged file on stderr; the error that follows is the one line the user gets)."""
    import logging

    log = logging.getLogger(logger)
    level = log.level
    log.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        log.setLevel(level)


def read_nifti(path: str | os.PathLike, *, kind: str = "ct", spacing=None, name: str | None = None) -> Volume:
    """A NIfTI-1/2 image (``.nii``, ``.nii.gz``) through nibabel.

    The voxel axes are reoriented to the closest canonical (RAS) orientation of the
    image's affine (``nibabel.as_closest_canonical``), so ``data[x, y, z]`` runs right,
    anterior, superior; spacing is the header's voxel size (``get_zooms``).  Scaled
    data (``scl_slope``) is read as float.
    """
    nib = require("nibabel", "reading NIfTI files")
    path = Path(path)
    with _decoding(path, "NIfTI file"):  # a .nii.gz body is decompressed here, in dataobj
        img = nib.as_closest_canonical(nib.load(str(path)))
        data = _check3d(np.asanyarray(img.dataobj), path)
        zooms = img.header.get_zooms()[:3]
    sp = _spacing3(zooms, path, "voxel size") if spacing is None else spacing
    return Volume(np.ascontiguousarray(data), spacing=sp, name=_name(path, name), kind=kind)


def read_nrrd(path: str | os.PathLike, *, kind: str = "ct", spacing=None, name: str | None = None) -> Volume:
    """An NRRD volume (``.nrrd``, ``.nhdr``) through pynrrd.

    The file's fastest axis is x (NRRD's own index order); spacing is the header's
    ``spacings`` or the lengths of its ``space directions``.
    """
    nrrd = require("nrrd", "reading NRRD files", package="pynrrd")
    path = Path(path)
    with _decoding(path, "NRRD file"):  # a gzip / bzip2 body is decompressed here
        data, header = nrrd.read(str(path), index_order="F")
    data = _check3d(data, path)
    sp = spacing
    if sp is None:
        if "spacings" in header:
            sp = _spacing3(header["spacings"], path, "spacings")
        elif header.get("space directions") is not None:
            dirs = np.asarray(header["space directions"], np.float64)
            sp = _spacing3(np.linalg.norm(dirs, axis=1), path, "space directions")
        else:
            sp = (1.0, 1.0, 1.0)
    return Volume(np.ascontiguousarray(data), spacing=sp, name=_name(path, name), kind=kind)


def read_zarr(
    path: str | os.PathLike, *, kind: str = "ct", spacing=None, order: str = "zyx", name: str | None = None
) -> Volume:
    """A 3-D zarr array (a ``.zarr`` folder) through zarr.

    ``order`` (module docstring): ``"zyx"`` (the default, the usual order of image stacks
    and OME-Zarr), the array is indexed ``[z, y, x]``, or ``"xyz"``; spacing from the
    array's ``spacing`` attribute (in the array's own axis order), else 1.
    """
    zarr = require("zarr", "reading zarr arrays")
    path = Path(path)
    _check_order(order, "read_zarr")
    with _decoding(path, "zarr array"):  # a folder that is not an array, or a chunk its codec cannot decode
        arr = zarr.open_array(str(path), mode="r")
        data = _check3d(arr[...], path)
        attr = arr.attrs.get("spacing")
    sp = spacing
    if sp is None:
        sp = (1.0, 1.0, 1.0) if attr is None else _spacing3(attr, path, "spacing attribute")
        if order == "zyx":  # the attribute lists the array's axes, (z, y, x)
            sp = tuple(reversed(sp))
    return Volume(np.ascontiguousarray(_as_xyz(data, order)), spacing=sp, name=_name(path, name), kind=kind)


def read_mrc(path: str | os.PathLike, *, kind: str = "density", spacing=None, name: str | None = None) -> Volume:
    """A CCP4/MRC map (``.mrc``, ``.map``, ``.ccp4``) through gemmi: the grid in the
    cell's x, y, z order (``setup``), spacing the grid step in angstroms; float32."""
    gemmi = require("gemmi", "reading CCP4/MRC maps")
    path = Path(path)
    with _decoding(path, "CCP4/MRC map"):
        m = gemmi.read_ccp4_map(str(path), setup=True)
        data = _check3d(np.array(m.grid, copy=True), path)
    sp = _spacing3(m.grid.spacing, path, "grid spacing") if spacing is None else spacing
    return Volume(np.ascontiguousarray(data), spacing=sp, name=_name(path, name), kind=kind)
