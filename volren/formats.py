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
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .atomic import write_bytes
from .errors import MissingDependencyError, VolrenError, VolumeError, VolumeFormatError
from .voxels import Volume

__all__ = ["DenHeader", "DEN_HEADER_BYTES", "ORDERS", "MissingDependencyError", "require", "read_den_header",
           "read_den", "write_den", "read_npy", "read_raw", "read_nifti", "read_nrrd", "read_tiff", "read_zarr",
           "read_mrc", "read_dicom"]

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
    h = DenHeader(v[0], *t, warps=v[28], map_length=v[29])  # type: ignore[arg-type]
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
            f"{path}: truncated: header says {h.map_length} voxels, file holds {body} bytes "
            f"after the header"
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


def read_npy(path: str | os.PathLike, *, kind: str = "ct", spacing=(1.0, 1.0, 1.0), order: str = "xyz",
             name: str | None = None) -> Volume:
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
        raise VolumeError(f"{what}: order must be 'xyz' (indexed [x, y, z]) or 'zyx' (indexed [z, y, x]), "
                         f"got {order!r}")


def read_raw(
    path: str | os.PathLike,
    shape: tuple[int, int, int],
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
    return sp  # type: ignore[return-value]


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


_TIFF_COLOUR = {2: "RGB", 3: "palette-colour", 6: "YCbCr", 8: "CIELab"}  # TIFF Photometric values
_MICRONS = {"nm": 1e-3, "um": 1.0, "\u00b5m": 1.0, "\u03bcm": 1.0, "micron": 1.0, "mm": 1e3, "cm": 1e4, "m": 1e6,
            "in": 25400.0, "inch": 25400.0}  # OME length units, in micrometres (OME's default unit)


def _tiff_spacing(tf, path: Path) -> tuple[float, float, float]:
    """Voxel size of a TIFF stack, from metadata that says it is one (see :func:`read_tiff`)."""
    if tf.is_ome and tf.ome_metadata:
        return _ome_spacing(tf.ome_metadata, path)
    ij = tf.imagej_metadata or {}
    unit = str(ij.get("unit", "")).strip().lower()
    if "spacing" not in ij and unit in ("", "pixel", "pixels"):
        # Uncalibrated: any resolution tags are a print density (72 dpi is every image
        # writer's default), not a voxel size, and nothing says how far apart pages are.
        return (1.0, 1.0, 1.0)
    # ImageJ's calibration: the tags hold pixels per ImageJ unit (ImageJ writes
    # ResolutionUnit NONE and reads them so whatever that tag says); z is spacing=,
    # ImageJ's own default 1.
    page = tf.pages[0]
    sx, sy = (_pixel_size(page.tags.get(tag)) for tag in ("XResolution", "YResolution"))
    return _spacing3((sx, sy, ij.get("spacing", 1.0)), path, "ImageJ calibration")


def _pixel_size(tag) -> float:
    """1 / a TIFF resolution tag (a rational, pixels per unit); 1 where it is absent or zero."""
    if tag is None:
        return 1.0
    num, den = tag.value
    return den / num if num > 0 and den > 0 else 1.0


def _ome_spacing(xml: str, path: Path) -> tuple[float, float, float]:
    """PhysicalSizeX/Y/Z of an OME-XML's first Pixels element, in micrometres (1 where absent)."""
    import xml.etree.ElementTree as ET

    try:
        pixels = next(e for e in ET.fromstring(xml).iter() if e.tag.rsplit("}", 1)[-1] == "Pixels")
    except (ET.ParseError, StopIteration):
        raise VolumeFormatError(f"{path}: TIFF with unreadable OME metadata (no Pixels element)") from None
    sizes = []
    for axis in "XYZ":
        value = pixels.get(f"PhysicalSize{axis}")
        unit = pixels.get(f"PhysicalSize{axis}Unit", "\u00b5m")
        if value is None:
            sizes.append(1.0)
        elif unit.lower() not in _MICRONS:
            raise VolumeFormatError(f"{path}: TIFF with OME PhysicalSize{axis} in an unknown unit {unit!r}")
        else:
            try:
                sizes.append(float(value) * _MICRONS[unit.lower()])
            except ValueError:
                raise VolumeFormatError(f"{path}: TIFF with a bad OME PhysicalSize{axis} {value!r}") from None
    return _spacing3(sizes, path, "OME physical size")


def _tiff_as_displayed(data: np.ndarray, page, path: Path) -> np.ndarray:
    """A ``(z, row, column)`` stack as the TIFF says it is shown, which tifffile does not
    apply: rows y top to bottom and columns x left to right (the Orientation tag), and a
    larger value brighter (a MinIsWhite page is inverted)."""
    tag = page.tags.get("Orientation")
    o = int(tag.value) if tag is not None else 1
    if o not in range(1, 9):
        raise VolumeFormatError(f"{path}: TIFF Orientation {o} is not one of 1..8")
    if o >= 5:  # the stored rows are the picture's columns
        data = data.swapaxes(1, 2)
    flip_x, flip_y = {1: (0, 0), 2: (1, 0), 3: (1, 1), 4: (0, 1), 5: (0, 0), 6: (1, 0), 7: (1, 1), 8: (0, 1)}[o]
    data = data[:, ::-1 if flip_y else 1, ::-1 if flip_x else 1]
    if int(page.photometric) == 0:  # MinIsWhite: 0 is white
        if data.dtype.kind == "u":  # white is the largest value the page's bits hold (1 for 1-bit)
            data = data.dtype.type(min((1 << int(page.bitspersample)) - 1, np.iinfo(data.dtype).max)) - data
        elif data.dtype.kind == "b":
            data = ~data
        else:
            raise VolumeFormatError(f"{path}: a MinIsWhite TIFF of {data.dtype} values has no inverse")
    return data


def _tiff_stack(tf, path: Path) -> np.ndarray:
    """The first series of a TIFF as a greyscale ``(z, y, x)`` array; a colour picture or a
    multi-channel image is refused (its samples or channels are not a z axis)."""
    page = tf.pages[0]
    colour = _TIFF_COLOUR.get(int(page.photometric))
    series = tf.series[0]
    sizes = dict(zip(series.axes, series.shape))
    if colour or page.samplesperpixel > 1 or sizes.get("S", 1) > 1:
        what = colour or f"{page.samplesperpixel}-sample"
        raise VolumeFormatError(
            f"{path}: a colour picture is not a volume: the TIFF holds {what} pixels ({page.samplesperpixel} "
            f"samples per pixel, axes {series.axes} {series.shape}); write one greyscale page per slice")
    if sizes.get("C", 1) > 1:
        raise VolumeFormatError(f"{path}: a TIFF image of {sizes['C']} channels (axes {series.axes} {series.shape}) "
                                f"is not a scalar volume: write one channel as greyscale pages")
    data = np.asarray(series.asarray())
    data = data.reshape([n for n in data.shape if n != 1] or [1])
    if data.ndim == 2:
        raise VolumeFormatError(f"{path}: one {data.shape[0]} x {data.shape[1]} TIFF image is not a volume "
                                f"(a stack needs one page per slice)")
    return _tiff_as_displayed(_check3d(data, path), page, path)


def read_tiff(path: str | os.PathLike, *, kind: str = "ct", spacing=None, name: str | None = None) -> Volume:
    """A multi-page greyscale TIFF stack (one page a z slice, rows y, columns x) through tifffile.

    Spacing comes only from metadata that says it is a voxel size:

    * OME-TIFF: the first image's PhysicalSizeX/Y/Z, in micrometres (1 where absent);
    * ImageJ calibration (a description with ``unit=`` or ``spacing=``): x, y = 1 / the
      resolution tags (pixels per ImageJ unit, as ImageJ writes and reads them), z =
      ``spacing`` (ImageJ's default 1);
    * otherwise (1, 1, 1): the resolution tags of a plain TIFF, whatever their
      ResolutionUnit, are a print density (72 dpi is every writer's default) and say
      nothing of z, so they are not taken as spacing.

    A colour picture (RGB/RGBA/palette, samples per pixel > 1) or a multi-channel image is
    refused: its colour samples are not a z axis.  The first page's Orientation tag and a
    MinIsWhite photometric are applied (tifffile returns the stored rows and values).  A
    corrupt page is a VolumeFormatError.
    """
    tifffile = require("tifffile", "reading TIFF stacks")
    path = Path(path)
    with _decoding(path, "TIFF file"), _quiet("tifffile"), tifffile.TiffFile(str(path)) as tf:
        data = _tiff_stack(tf, path)  # (z, y, x)
        sp = _tiff_spacing(tf, path) if spacing is None else spacing
    return Volume(np.ascontiguousarray(data.transpose(2, 1, 0)), spacing=sp, name=_name(path, name), kind=kind)


def read_zarr(path: str | os.PathLike, *, kind: str = "ct", spacing=None, order: str = "zyx",
              name: str | None = None) -> Volume:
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


DICOM_DECODE_TIMEOUT_S = 60.0
"""The most seconds one DICOM file's pixel data may take to decode (:func:`read_dicom`)."""


def _dicom_files(pydicom, path: Path, folder: Path) -> list:
    """Every DICOM dataset with pixel data in ``folder`` (pixels not yet decoded); the
    named file, if one was, must be DICOM itself."""
    found = []
    for f in sorted(p for p in folder.iterdir() if p.is_file() and (p == path or not p.name.startswith("."))):
        try:
            with _decoding(f, "DICOM file"):
                ds = pydicom.dcmread(str(f))
        except VolumeFormatError:
            if f == path:
                raise
            continue  # a folder of slices may hold other files (a DICOMDIR, notes)
        if "PixelData" in ds:
            found.append(ds)
        elif f == path:
            raise VolumeFormatError(f"{path}: a DICOM file without pixel data is not a slice")
    return found


def _dicom_series(slices: list, path: Path, folder: Path) -> list:
    """The slices of one series: the named file's (by SeriesInstanceUID), or the folder's
    only one; several series in a folder that was named are an error listing them."""
    groups: dict[str, list] = {}
    for ds in slices:
        groups.setdefault(str(getattr(ds, "SeriesInstanceUID", "")), []).append(ds)
    if path != folder:
        named = next(ds for ds in slices if Path(ds.filename) == path)
        return groups[str(getattr(named, "SeriesInstanceUID", ""))]
    if len(groups) > 1:
        listing = "; ".join(_series_label(uid, g) for uid, g in groups.items())
        raise VolumeFormatError(f"{folder}: {len(groups)} DICOM series in one folder ({listing}); "
                                f"name one file of the series to read")
    return slices


def _series_label(uid: str, group: list) -> str:
    """``UID 'description': n files, e.g. NAME`` for the error listing a folder's series."""
    desc = f" {str(group[0].SeriesDescription)!r}" if "SeriesDescription" in group[0] else ""
    return f"{uid or '(no SeriesInstanceUID)'}{desc}: {len(group)} files, e.g. {Path(group[0].filename).name}"


def _dicom_geometry(slices: list, folder: Path):
    """Slices sorted along their normal, with their spacing ``(dx, dy, dz)``: every slice
    must share one orientation, pixel grid and in-plane origin, and the positions along
    the normal must be evenly spaced (no gap, no duplicate)."""
    def get(ds, key):
        if key not in ds:
            raise VolumeFormatError(f"{ds.filename}: DICOM slice lacks {key} (a series needs its geometry)")
        return ds[key].value

    iop = [np.asarray(get(ds, "ImageOrientationPatient"), np.float64).ravel() for ds in slices]
    for ds, o in zip(slices, iop):
        if o.shape != (6,) or not np.allclose(o, iop[0], atol=1e-4):
            raise VolumeFormatError(f"{ds.filename}: DICOM slice's ImageOrientationPatient {o.tolist()} differs "
                                    f"from {iop[0].tolist()} of {Path(slices[0].filename).name}: not one stack")
    grid = {(int(get(ds, "Rows")), int(get(ds, "Columns")), tuple(float(v) for v in get(ds, "PixelSpacing")))
            for ds in slices}
    if len(grid) != 1:
        raise VolumeFormatError(f"{folder}: DICOM slices of different grids (rows, columns, PixelSpacing): "
                                f"{sorted(grid)}")
    row, col = iop[0][:3], iop[0][3:]
    normal = np.cross(row, col)
    ipp = np.array([np.asarray(get(ds, "ImagePositionPatient"), np.float64) for ds in slices])
    pos = ipp @ normal
    order = np.argsort(pos, kind="stable")
    slices, pos, ipp = [slices[i] for i in order], pos[order], ipp[order]
    gaps = np.diff(pos)
    if np.any(gaps <= 1e-6):
        k = int(np.argmax(gaps <= 1e-6))
        raise VolumeFormatError(f"{folder}: DICOM slices {Path(slices[k].filename).name} and "
                                f"{Path(slices[k + 1].filename).name} lie at the same position {pos[k]:g}")
    if not np.allclose(gaps, np.median(gaps), rtol=1e-3, atol=1e-4):
        raise VolumeFormatError(f"{folder}: DICOM slices are not evenly spaced along their normal "
                                f"(a gap or missing slice: distances {np.unique(np.round(gaps, 4)).tolist()})")
    # Slices displaced within their plane (a gantry tilt) would be a sheared volume.
    inplane = ipp - np.outer(pos, normal)
    if not np.allclose(inplane, inplane[0], atol=1e-3):
        raise VolumeFormatError(f"{folder}: DICOM slices are shifted within their plane from slice to slice "
                                f"(a tilted or sheared stack), not a box of voxels")
    dy, dx = next(iter(grid))[2]
    return slices, (dx, dy, float(np.median(gaps)))


def _call_bounded(fn, timeout: float, what: str):
    """``fn()`` in a daemon thread, waiting at most ``timeout`` seconds: pydicom has no
    hook to interrupt a decoder, so one that never returns is abandoned (the thread keeps
    running; a daemon one does not hold the interpreter at exit) and an error raised."""
    import threading

    box: dict[str, Any] = {}

    def run():
        try:
            box["value"] = fn()
        except BaseException as exc:  # handed to the caller's thread
            box["error"] = exc

    worker = threading.Thread(target=run, name="volren-decode", daemon=True)
    worker.start()
    worker.join(timeout)
    if worker.is_alive():
        raise VolumeFormatError(f"{what}: decoding took more than {timeout:g} s (limit: decode_timeout)")
    if "error" in box:
        raise box["error"]
    return box["value"]


def _dicom_pixels(ds, timeout: float) -> np.ndarray:
    """One slice's stored pixels, decoded (compressed data needs an installed decoder)."""
    from pydicom.pixels import get_decoder

    f = ds.filename
    meta = getattr(ds, "file_meta", None)
    tsyntax = meta.get("TransferSyntaxUID") if meta is not None else None
    if tsyntax is not None and tsyntax.is_compressed:
        try:
            decoder = get_decoder(tsyntax)
        except NotImplementedError:
            raise VolumeFormatError(f"{f}: DICOM pixel data in {tsyntax.name} ({tsyntax}): pydicom has no "
                                    f"decoder for it") from None
        if not decoder.is_available:
            raise VolumeFormatError(f"{f}: DICOM pixel data in {tsyntax.name}: no decoder installed (install one "
                                    f"of: {'; '.join(decoder.missing_dependencies)})")
    if int(getattr(ds, "SamplesPerPixel", 1)) != 1:
        raise VolumeFormatError(f"{f}: a colour DICOM image ({ds.SamplesPerPixel} samples per pixel) is not a "
                                f"greyscale slice")
    with _decoding(Path(f), "DICOM pixel data"):
        pixels = np.asarray(_call_bounded(lambda: ds.pixel_array, timeout, f"{f}: DICOM pixel data"))
    if pixels.shape != (int(ds.Rows), int(ds.Columns)):
        raise VolumeFormatError(f"{f}: DICOM pixel data of shape {pixels.shape}, expected one "
                                f"{ds.Rows} x {ds.Columns} frame (multi-frame files are not read)")
    return pixels


def _rescaled(slices: list, stored: list, path: Path) -> np.ndarray:
    """``RescaleSlope * stored + RescaleIntercept`` of each slice, computed in float64, as a
    ``(z, y, x)`` stack of the narrowest type that holds every value: int16 (CT's
    Hounsfield units) or int32 where the stored values are integers and every slope and
    intercept an integer, else float32 (float64 beyond float32's range).  Filled slice by
    slice, so no float64 copy of the whole series is made."""
    lines = [(float(getattr(ds, "RescaleSlope", 1.0)), float(getattr(ds, "RescaleIntercept", 0.0))) for ds in slices]
    ends = np.array([[m * float(px.min()) + b, m * float(px.max()) + b] for (m, b), px in zip(lines, stored)])
    if not np.all(np.isfinite(ends)):
        raise VolumeFormatError(f"{path}: DICOM rescaled values overflow (RescaleSlope / RescaleIntercept too large)")
    lo, hi = float(ends.min()), float(ends.max())
    integral = all(px.dtype.kind in "iub" for px in stored) and all(m.is_integer() and b.is_integer() for m, b in lines)
    dt = np.dtype(np.float32 if max(-lo, hi) < np.finfo(np.float32).max else np.float64)
    if integral:
        dt = next((np.dtype(t) for t in (np.int16, np.int32) if np.iinfo(t).min <= lo and hi <= np.iinfo(t).max), dt)
    out = np.empty((len(stored), *stored[0].shape), dt)
    for k, ((m, b), px) in enumerate(zip(lines, stored)):
        out[k] = px.astype(np.float64) * m + b  # exact for integers up to 2**53
    return out


def read_dicom(path: str | os.PathLike, *, kind: str = "ct", spacing=None, name: str | None = None,
               decode_timeout: float = DICOM_DECODE_TIMEOUT_S) -> Volume:
    """A DICOM series through pydicom: a folder of single-slice files (or one file of it).

    * Series: a named file reads the series it belongs to (its SeriesInstanceUID); a
      named folder must hold one series, else the error lists those found.
    * Geometry: every slice shares ImageOrientationPatient, rows, columns and
      PixelSpacing; slices are ordered along the slice normal (the cross product of the
      row and column directions) by ImagePositionPatient, and must be evenly spaced along
      it (a gap, a duplicate or an in-plane shift is an error).
    * Values: RescaleSlope * stored + RescaleIntercept, per slice, in float64, then the
      narrowest type holding them exactly: int16 (CT's Hounsfield units), int32, else
      float32 (float64 beyond its range).
    * Decoding: compressed pixel data with no decoder installed is one error naming the
      file and the missing decoders; a file whose decoding takes more than
      ``decode_timeout`` seconds is an error (the decoder cannot be interrupted, so it is
      left running in a daemon thread).

    ``data[x, y, z]`` is (column, row, slice); spacing is (column spacing, row spacing,
    slice distance).
    """
    pydicom = require("pydicom", "reading DICOM series")
    path = Path(path)
    folder = path if path.is_dir() else path.parent
    slices = _dicom_files(pydicom, path, folder)
    if not slices:
        raise VolumeFormatError(f"{folder}: no DICOM slices with pixel data")
    slices = _dicom_series(slices, path, folder)
    if len(slices) < 3:
        raise VolumeFormatError(f"{folder}: a DICOM series needs >= 3 slices, found {len(slices)}")
    slices, sp_file = _dicom_geometry(slices, folder)
    stored = [_dicom_pixels(ds, decode_timeout) for ds in slices]
    data = _rescaled(slices, stored, folder)  # (z, rows=y, cols=x)
    sp = _spacing3(sp_file, folder, "pixel spacing") if spacing is None else spacing
    return Volume(np.ascontiguousarray(data.transpose(2, 1, 0)), spacing=sp,
                  name=folder.name if name is None else name, kind=kind)
