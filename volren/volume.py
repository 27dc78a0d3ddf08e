"""Voxel volumes: the :class:`Volume` container, file readers, phantoms, density maps.

Pure NumPy/SciPy (never imports jax), so the simulator and host-side tools can use it.

Contract
--------
* ``Volume.data`` is a 3-D array of shape ``(nx, ny, nz)`` indexed ``data[x, y, z]``;
  it is C-contiguous and **read-only** (a read-only view, so cached volumes cannot be
  corrupted by a caller; copy it to edit).  CT scans and density maps are ``uint8``
  (0..255), as in the paper; ``.npy`` and raw files may hold other dtypes, but every
  value must be finite.  Every side is at least 3 voxels (central differences need
  both neighbours).
* ``Volume.spacing`` is the voxel size per axis, ``(sx, sy, sz)``, in arbitrary units.
  Files without spacing information (``.den``, ``.npy``, raw) and the paper's datasets
  use ``(1, 1, 1)``: the paper and its C reference render in voxel index space.
  Density maps from PDB files (:func:`density_from_pdb`) carry their anisotropic grid
  step relative to the smallest one (min spacing 1); :func:`pdb_grid` gives angstroms.
* ``Volume.kind`` selects the classification: ``"ct"`` (region boundaries) or
  ``"density"`` (isovalue contours).
* In files (``.den`` and raw with ``order="xyz"``) x varies fastest: voxel ``(x, y, z)``
  is at flat index ``((z * ny) + y) * nx + x``.

Entry points: :func:`load` (path or built-in name), :func:`dataset` (the paper's data
sets, read from :func:`data_dir`), :func:`read_den`, :func:`write_den`,
:func:`read_npy`, :func:`read_raw`, :func:`phantom_head`, :func:`phantom_orientation`,
:func:`density_from_pdb`, :func:`resample`, :func:`describe`.
"""

from __future__ import annotations

import functools
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .atomic import write_bytes
import scipy.ndimage

__all__ = [
    "Volume",
    "VolumeFormatError",
    "read_den",
    "read_den_header",
    "DenHeader",
    "write_den",
    "read_npy",
    "read_raw",
    "phantom_head",
    "phantom_orientation",
    "read_pdb_atoms",
    "pdb_grid",
    "density_from_pdb",
    "resample",
    "data_dir",
    "dataset",
    "DATASETS",
    "BUILTINS",
    "load",
    "describe",
]

KINDS = ("ct", "density")


class VolumeFormatError(ValueError):
    """A volume file whose contents do not match its format (header, size, records)."""


# --------------------------------------------------------------------------- Volume


@dataclass(frozen=True, eq=False)
class Volume:
    """A scalar voxel volume.

    Attributes:
        data: ``(nx, ny, nz)`` array, indexed ``data[x, y, z]``; stored as a read-only,
            C-contiguous view.  ``uint8`` for CT and density maps.
        spacing: voxel size per axis ``(sx, sy, sz)``, positive.
        name: a label (file stem or data set name).
        kind: ``"ct"`` (region-boundary classification) or ``"density"``
            (isovalue-contour classification).

    Equality and hashing are by identity (``eq=False``): comparing voxel arrays with
    ``==`` would be ambiguous, and identity hashing lets later stages cache per volume.
    """

    data: np.ndarray
    spacing: tuple[float, float, float] = (1.0, 1.0, 1.0)
    name: str = ""
    kind: str = "ct"

    def __post_init__(self) -> None:
        data = np.asarray(self.data)
        label = f"volume {self.name!r}" if self.name else "volume"
        if data.ndim != 3:
            raise ValueError(f"{label}: data must be 3-D (nx, ny, nz), got shape {data.shape}")
        if min(data.shape) < 3:
            raise ValueError(
                f"{label}: every side must be >= 3 voxels (central differences need both "
                f"neighbours), got shape {data.shape}"
            )
        if data.dtype.kind not in "biuf":
            raise ValueError(f"{label}: data must be numeric (bool/int/float), got dtype {data.dtype}")
        if data.dtype.kind == "f":
            finite = np.isfinite(data)
            if not finite.all():
                bad = ~finite
                n_nan = int(np.isnan(data).sum())
                n_inf = int(bad.sum()) - n_nan
                first = tuple(int(i) for i in np.argwhere(bad)[0])
                raise ValueError(
                    f"{label}: {int(bad.sum())} non-finite voxels ({n_nan} NaN, {n_inf} inf); "
                    f"first at index (x, y, z) = {first}"
                )
        try:
            spacing = tuple(float(s) for s in self.spacing)
        except TypeError as exc:
            raise ValueError(f"{label}: spacing must be 3 numbers, got {self.spacing!r}") from exc
        if len(spacing) != 3 or not all(np.isfinite(s) and s > 0 for s in spacing):
            raise ValueError(f"{label}: spacing must be 3 positive finite numbers, got {self.spacing!r}")
        if self.kind not in KINDS:
            raise ValueError(f"{label}: kind must be one of {KINDS}, got {self.kind!r}")
        # A read-only view: the caller's own array keeps its flags, and volumes that
        # are cached (dataset()) cannot be modified in place by accident.
        view = np.ascontiguousarray(data).view()
        view.flags.writeable = False
        object.__setattr__(self, "data", view)
        object.__setattr__(self, "spacing", spacing)
        object.__setattr__(self, "name", str(self.name))

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(nx, ny, nz)``."""
        return tuple(int(n) for n in self.data.shape)  # type: ignore[return-value]

    def __repr__(self) -> str:
        return (
            f"Volume(name={self.name!r}, shape={self.shape}, dtype={self.data.dtype}, "
            f"spacing={self.spacing}, kind={self.kind!r})"
        )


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
        raise ValueError(f"write_den: .den stores uint8 voxels, got dtype {data.dtype}")
    if data.ndim != 3:
        raise ValueError(f"write_den: data must be 3-D (nx, ny, nz), got shape {data.shape}")
    shape = tuple(int(n) for n in data.shape)
    if any(n <= 0 or n > 32767 for n in shape):
        raise ValueError(f"write_den: every side must be in 1..32767 (int16 header), got {shape}")
    mins = (0, 0, 0)
    maxs = tuple(n - 1 for n in shape)
    fields = [1, *mins, *maxs, *shape, *mins, *maxs, *shape, *mins, *maxs, *shape, 0, int(np.prod(shape))]
    header = _DEN_HEADER.pack(*fields)
    body = np.ascontiguousarray(data.transpose(2, 1, 0)).tobytes()  # x fastest
    write_bytes(path, [header, body])


# --------------------------------------------------------------------------- .npy, raw


def read_npy(path: str | os.PathLike, *, kind: str = "ct", spacing=(1.0, 1.0, 1.0), name: str | None = None) -> Volume:
    """Read a 3-D ``.npy`` array, already indexed ``[x, y, z]`` (no pickles)."""
    path = Path(path)
    try:
        data = np.load(path, allow_pickle=False)
    except ValueError as exc:
        raise VolumeFormatError(f"{path}: not a plain .npy array: {exc}") from exc
    if data.ndim != 3:
        raise VolumeFormatError(f"{path}: expected a 3-D array (nx, ny, nz), got shape {data.shape}")
    if not data.dtype.isnative:
        data = data.astype(data.dtype.newbyteorder("="))
    return Volume(data, spacing=spacing, name=path.stem if name is None else name, kind=kind)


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

    ``order="xyz"``: x varies fastest in the file (like ``.den``); ``order="zyx"``: z
    varies fastest (the C order of ``data[x, y, z]``).  ``dtype`` may carry a byte order
    (``"<u2"``, ``">f4"``); the result is converted to native byte order.  The file size
    must equal ``nx * ny * nz * itemsize`` exactly.
    """
    path = Path(path)
    dt = np.dtype(dtype)
    shape = tuple(int(n) for n in shape)
    if len(shape) != 3 or any(n <= 0 for n in shape):
        raise ValueError(f"read_raw: shape must be 3 positive ints (nx, ny, nz), got {shape}")
    if order not in ("xyz", "zyx"):
        raise ValueError(f"read_raw: order must be 'xyz' (x fastest) or 'zyx' (z fastest), got {order!r}")
    expected = int(np.prod(shape)) * dt.itemsize
    size = path.stat().st_size
    if size != expected:
        raise VolumeFormatError(
            f"{path}: size mismatch: shape {shape} of {dt} ({dt.itemsize} bytes each) needs "
            f"{expected} bytes, file holds {size}"
        )
    flat = np.fromfile(path, dtype=dt, count=int(np.prod(shape)))
    nx, ny, nz = shape
    data = flat.reshape(nz, ny, nx).transpose(2, 1, 0) if order == "xyz" else flat.reshape(nx, ny, nz)
    data = np.ascontiguousarray(data).astype(dt.newbyteorder("="), copy=False)
    return Volume(data, spacing=spacing, name=path.stem if name is None else name, kind=kind)


# --------------------------------------------------------------------------- phantoms


def _soft(sd: np.ndarray, width: float) -> np.ndarray:
    """Inside-ness in [0, 1] from a signed distance (negative inside): a linear ramp of
    ``width`` voxels across the surface, so edges are a few voxels wide like a real CT."""
    return np.clip(0.5 - sd / width, 0.0, 1.0).astype(np.float32)


def _and(*masks: np.ndarray) -> np.ndarray:
    """Intersection of soft masks (broadcasting sparse-grid shapes)."""
    return functools.reduce(np.minimum, masks)


def _or(*masks: np.ndarray) -> np.ndarray:
    """Union of soft masks (broadcasting sparse-grid shapes)."""
    return functools.reduce(np.maximum, masks)


def _ellipsoid_sd(P, centre, axes) -> np.ndarray:
    """Approximate signed distance (in P's units) to an ellipsoid: (r - 1) / |grad r|,
    exact on the surface to first order, which is all the soft masks need."""
    q = [(P[i] - centre[i]) / axes[i] for i in range(3)]
    r = np.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2)
    g = np.sqrt((q[0] / axes[0]) ** 2 + (q[1] / axes[1]) ** 2 + (q[2] / axes[2]) ** 2)
    return ((r - 1.0) * r / np.maximum(g, 1e-6)).astype(np.float32)


def phantom_head(shape: tuple[int, int, int] = (128, 128, 112)) -> Volume:
    """A deterministic CT-like head phantom, uint8, kind "ct".

    Oriented like ``head-scaleddown2``: z = 0 is the crown and z grows towards the
    neck, the face looks towards y = 0, x runs across the head.  Values (0..255):
    air 0; scalp, face and neck soft tissue ~72 and brain ~58 (both transparent under
    the CT classification, which needs density > 95); bone 200-215 (cranium shell ~4
    voxels thick, orbit rims, maxilla, mandible, vertebrae) and teeth ~235; eye balls
    ~50 in open orbits; nasal cavity and maxillary sinuses air 0.  Every boundary is a
    linear ramp ~2.5 voxels wide.  Geometry is defined on a 128 x 128 x 112 grid and
    scaled per axis to ``shape``.
    """
    shape = tuple(int(n) for n in shape)
    if len(shape) != 3 or min(shape) < 8:
        raise ValueError(f"phantom_head: shape must be 3 sides >= 8, got {shape}")
    ref = np.array([128.0, 128.0, 112.0])
    s = np.array(shape, dtype=np.float64) / ref
    # Coordinates in reference voxels, centred: X across, Y front(-) to back(+), Z crown(-) to neck(+).
    ax = [((np.arange(n, dtype=np.float32) - (n - 1) / 2) / np.float32(si)) for n, si in zip(shape, s)]
    P = np.meshgrid(*ax, indexing="ij", sparse=True)
    X, Y, Z = P
    w = 2.5  # transition width, reference voxels

    def ell(c, a):
        return _ellipsoid_sd(P, c, a)

    vol = np.zeros(shape, np.float32)

    def paint(mask, value):
        nonlocal vol
        vol = vol * (1.0 - mask) + np.float32(value) * mask

    # --- soft tissue envelope: scalp over the cranium, face, nose, neck
    cran_c, cran_a = (0.0, 6.0, -8.0), (40.0, 50.0, 40.0)
    # The skull base: a plane sloping down towards the back (anterior fossa high
    # behind the orbits, posterior fossa low above the neck).
    base = 10.0 + 0.25 * Y - Z  # > 0 above the base
    scalp = _soft(ell(cran_c, tuple(a + 4.0 for a in cran_a)), w)
    face = _soft(ell((0.0, -16.0, 12.0), (38.0, 36.0, 30.0)), w)
    nose = _soft(ell((0.0, -50.0, 8.0), (6.0, 8.0, 12.0)), w)
    neck_r = np.sqrt(X**2 + ((Y - 12.0) * (26.0 / 28.0)) ** 2)
    neck = _and(_soft(neck_r - 26.0, w), _soft(14.0 - Z, w))  # below Z = 14
    paint(_or(scalp, face, nose, neck), 72)

    # --- face skeleton: a bone block (orbits, cheek bones, maxilla) hollowed to a
    # shell, open at the back (the pharynx lies behind it)
    fb_c, fb_a = (0.0, -26.0, 8.0), (33.0, 20.0, 22.0)
    fb_front = _soft(Y + 14.0, w)  # in front of Y = -14
    paint(_and(_soft(ell(fb_c, fb_a), w), fb_front), 205)
    paint(_and(_soft(ell(fb_c, tuple(a - 3.5 for a in fb_a)), w), fb_front), 62)

    # --- cranium: solid bone above the base, then the brain inside leaves a ~4-voxel shell
    paint(_and(_soft(ell(cran_c, cran_a), w), _soft(-base, w)), 212)
    paint(_and(_soft(ell(cran_c, tuple(a - 4.0 for a in cran_a)), w), _soft(4.0 - base, w)), 58)

    # --- orbits: a bone cup (back of a sphere shell) holding an eye ball; the eye
    # ball cuts through the front of the face block, which leaves the socket's rim
    for ex in (-16.0, 16.0):
        c = (ex, -40.0, -2.0)
        rr = np.sqrt((X - c[0]) ** 2 + (Y - c[1]) ** 2 + (Z - c[2]) ** 2)
        paint(_and(_soft(rr - 13.0, w), _soft(c[1] - 2.0 - Y, w)), 200)  # behind Y = c_y - 2
        paint(_soft(rr - 9.5, w), 50)

    # --- nasal cavity (opening through the front: the nasal aperture) and maxillary
    # sinuses: air
    paint(_soft(ell((0.0, -38.0, 12.0), (4.5, 12.0, 10.0)), w), 0)
    for sx in (-12.0, 12.0):
        paint(_soft(ell((sx, -30.0, 12.0), (7.0, 8.0, 7.0)), w), 0)

    # --- teeth: a bright arc under the maxilla, front half of an ellipse
    teeth_d = (np.sqrt((X / 22.0) ** 2 + ((Y + 12.0) / 30.0) ** 2) - 1.0) * 26.0  # ~distance to the arc
    paint(_and(_soft(np.abs(teeth_d) - 2.5, w), _soft(np.abs(Z - 24.0) - 2.5, w), _soft(Y + 12.0, w)), 235)

    # --- mandible: a U-shaped bar open towards the back, with rami rising at its ends
    jaw_d = (np.sqrt((X / 27.0) ** 2 + ((Y + 6.0) / 36.0) ** 2) - 1.0) * 31.0
    bar = _and(_soft(np.abs(jaw_d) - 3.0, w), _soft(np.abs(Z - 31.0) - 4.5, w), _soft(Y + 6.0, w))
    rami = _and(
        _soft(np.abs(np.abs(X) - 27.0) - 2.5, w),
        _soft(np.abs(Y + 6.0) - 5.0, w),
        _soft(np.abs(Z - 20.0) - 14.0, w),
    )
    paint(_or(bar, rami), 205)

    # --- neck: airway, vertebral bodies separated by discs, spinal canal
    paint(_and(_soft(np.sqrt(X**2 + (Y - 4.0) ** 2) - 5.0, w), _soft(30.0 - Z, w)), 0)
    vr = np.sqrt(X**2 + (Y - 24.0) ** 2)
    period = 11.0
    zc = np.mod(Z - 20.0, period) - period / 2  # each body centred in its period
    paint(_and(_soft(vr - 8.0, w), _soft(np.abs(zc) - 3.5, w), _soft(18.0 - Z, w)), 200)
    paint(_and(_soft(np.sqrt(X**2 + (Y - 35.0) ** 2) - 4.0, w), _soft(16.0 - Z, w)), 40)

    data = np.clip(np.rint(vol), 0, 255).astype(np.uint8)
    return Volume(data, name="head-phantom", kind="ct")


def phantom_orientation(shape: tuple[int, int, int] = (64, 64, 64), value: int = 200) -> Volume:
    """Orientation phantom (after yt's): background 0 and cubes of ``value`` laid
    along the positive axes from the centre: 1 cube on +x, 2 on +y, 3 on +z.

    With ``c = n // 2`` per axis, cube side ``a = max(1, min(shape) // 11)`` and gap
    ``g = max(1, a // 2)``, every cube spans ``c - a // 2 ... c - a // 2 + a - 1``
    across its axis, and cube ``k`` (0-based) on +axis starts at
    ``c + (a - a // 2) + g + k (a + g)`` along it.  The cubes are at least ``g`` voxels
    apart (also diagonally), so each is one 26-connected component.  Any flip or swap
    of axes in a renderer shows as a wrong count in a wrong place.
    """
    shape = tuple(int(n) for n in shape)
    if len(shape) != 3 or min(shape) < 12:
        raise ValueError(f"phantom_orientation: shape must be 3 sides >= 12, got {shape}")
    a = max(1, min(shape) // 11)
    g = max(1, a // 2)
    c = [n // 2 for n in shape]
    data = np.zeros(shape, np.uint8)
    for axis, count in ((0, 1), (1, 2), (2, 3)):
        for k in range(count):
            sl = [slice(ci - a // 2, ci - a // 2 + a) for ci in c]
            start = c[axis] + (a - a // 2) + g + k * (a + g)
            sl[axis] = slice(start, start + a)
            if start + a > shape[axis]:
                raise ValueError(f"phantom_orientation: shape {shape} too small for 3 cubes on +z")
            data[tuple(sl)] = value
    return Volume(data, name="orientation", kind="ct")


# --------------------------------------------------------------------------- density from atoms

# Atomic numbers of the elements that occur in macromolecular models (and a few more).
_Z = {
    "H": 1, "D": 1, "HE": 2, "LI": 3, "BE": 4, "B": 5, "C": 6, "N": 7, "O": 8, "F": 9,
    "NE": 10, "NA": 11, "MG": 12, "AL": 13, "SI": 14, "P": 15, "S": 16, "CL": 17, "AR": 18,
    "K": 19, "CA": 20, "SC": 21, "TI": 22, "V": 23, "CR": 24, "MN": 25, "FE": 26, "CO": 27,
    "NI": 28, "CU": 29, "ZN": 30, "GA": 31, "GE": 32, "AS": 33, "SE": 34, "BR": 35, "KR": 36,
    "RB": 37, "SR": 38, "MO": 42, "RU": 44, "RH": 45, "PD": 46, "AG": 47, "CD": 48, "SN": 50,
    "I": 53, "XE": 54, "CS": 55, "BA": 56, "GD": 64, "W": 74, "OS": 76, "IR": 77, "PT": 78,
    "AU": 79, "HG": 80, "PB": 82, "U": 92,
}
_WATER = {"HOH", "WAT", "DOD", "H2O", "TIP", "TIP3", "SOL"}

DEFAULT_SIGMA = 1.0
"""Default Gaussian width (angstroms) of one atom in :func:`density_from_pdb`.  At 1 A
two bonded atoms (1.2-1.5 A apart) merge into one connected density, while atoms more
than ~3.5 A apart stay separate, so isovalue contours give the blobby molecular
surfaces of the paper's density maps; the map's maximum falls on the heaviest atoms
(on 1ubi, within one voxel of the sulfur of Met 1).  Wider Gaussians (1.6 A) blur
side chains together and move the maximum between atoms."""


def _element(line: str, lineno: int, path: Path) -> int:
    """Atomic number of one ATOM/HETATM record."""
    el = "".join(ch for ch in line[76:78] if ch.isalpha()).upper()
    if not el:
        # Fallback on the atom name (columns 13-16).  The format right-justifies the
        # element in columns 13-14 (" CA " is an alpha carbon, "CA  " calcium), but many
        # writers left-justify protein atom names, so a two-letter element is trusted
        # only on HETATM records (ions, ligands); otherwise the first letter is used.
        name = line[12:16]
        two = name[:2].upper()
        if line.startswith("HETATM") and two.isalpha() and two in _Z:
            el = two
        else:
            el = "".join(ch for ch in name if ch.isalpha()).upper()[:1]
    if el not in _Z:
        raise VolumeFormatError(f"{path}:{lineno}: unknown element {el!r} in record {line.rstrip()!r}")
    return _Z[el]


def read_pdb_atoms(path: str | os.PathLike, *, include_water: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Parse ATOM/HETATM records of a PDB file.

    Returns ``(xyz, Z)``: ``xyz`` float64 ``(n_atoms, 3)`` in angstroms (columns 31-38,
    39-46, 47-54), ``Z`` int64 ``(n_atoms,)`` atomic numbers from the element field
    (columns 77-78, else guessed from the atom name).  Only the first MODEL and the
    first alternate location of each atom are kept; waters (HOH, WAT, ...) are skipped
    unless ``include_water``.  A file without atoms raises :class:`VolumeFormatError`.
    """
    path = Path(path)
    xyz: list[tuple[float, float, float]] = []
    zs: list[int] = []
    first_alt = None
    with open(path, encoding="ascii", errors="replace") as f:
        for lineno, line in enumerate(f, 1):
            rec = line[:6]
            if rec.startswith("ENDMDL"):
                break  # first model only
            if rec not in ("ATOM  ", "HETATM"):
                continue
            if not include_water and line[17:21].strip().upper() in _WATER:
                continue
            alt = line[16:17]
            if alt.strip():
                if first_alt is None:
                    first_alt = alt
                if alt != first_alt:
                    continue
            try:
                p = (float(line[30:38]), float(line[38:46]), float(line[46:54]))
            except ValueError as exc:
                raise VolumeFormatError(
                    f"{path}:{lineno}: bad coordinates in columns 31-54 of {line.rstrip()!r}"
                ) from exc
            if not all(np.isfinite(p)):
                raise VolumeFormatError(f"{path}:{lineno}: non-finite coordinates {p}")
            xyz.append(p)
            zs.append(_element(line, lineno, path))
    if not xyz:
        raise VolumeFormatError(
            f"{path}: no atoms: no ATOM/HETATM records"
            + ("" if include_water else " (waters skipped)")
        )
    return np.array(xyz, dtype=np.float64), np.array(zs, dtype=np.int64)


def pdb_grid(xyz: np.ndarray, shape: tuple[int, int, int], margin: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """The grid :func:`density_from_pdb` uses: ``(origin, step)``, each float64 ``(3,)``
    in angstroms.  Voxel ``i`` along an axis is at ``origin + i * step``; voxel 0 and
    voxel ``n - 1`` lie ``margin`` outside the atoms' bounding box."""
    xyz = np.asarray(xyz, dtype=np.float64)
    n = np.array(shape, dtype=np.float64)
    if n.shape != (3,) or np.any(n < 3):
        raise ValueError(f"pdb_grid: shape must be 3 sides >= 3, got {shape}")
    lo = xyz.min(axis=0) - margin
    hi = xyz.max(axis=0) + margin
    step = (hi - lo) / (n - 1)
    if np.any(step <= 0):
        raise ValueError(f"pdb_grid: zero extent along some axis (bounding box {lo}..{hi}); use margin > 0")
    return lo, step


def density_from_pdb(
    path: str | os.PathLike,
    shape: tuple[int, int, int] = (300, 300, 91),
    sigma: float | None = None,
    margin: float = 3.0,
    *,
    include_water: bool = False,
) -> Volume:
    """An electron-density map of a PDB model, as a uint8 :class:`Volume` of kind "density".

    rho(p) = sum over atoms of Z * exp(-|p - p_atom|^2 / (2 sigma^2)): one isotropic
    Gaussian per atom with peak height its atomic number Z and width ``sigma``
    angstroms (default :data:`DEFAULT_SIGMA` = 1.0 A), evaluated only within +-3 sigma
    of the atom (the Gaussian is below 1.1% of its peak beyond) as a separable outer
    product on the atom's local box.  The grid has the requested ``shape`` and spans
    the atoms' bounding box plus ``margin`` angstroms on every side (:func:`pdb_grid`),
    so its step differs per axis; ``spacing`` holds that step *relative* to the
    smallest one (min spacing = 1).  The map is scaled so its maximum is 255 and
    rounded to uint8.
    """
    path = Path(path)
    sigma = DEFAULT_SIGMA if sigma is None else float(sigma)
    if not sigma > 0:
        raise ValueError(f"density_from_pdb: sigma must be positive, got {sigma}")
    shape = tuple(int(n) for n in shape)
    xyz, zs = read_pdb_atoms(path, include_water=include_water)
    origin, step = pdb_grid(xyz, shape, margin)
    rho = np.zeros(shape, np.float64)
    coords = [origin[a] + step[a] * np.arange(shape[a]) for a in range(3)]
    reach = 3.0 * sigma
    inv2s2 = 1.0 / (2.0 * sigma * sigma)
    # Index window of each atom per axis, for all atoms at once.
    lo = np.clip(np.ceil((xyz - reach - origin) / step), 0, np.array(shape) - 1).astype(np.int64)
    hi = np.clip(np.floor((xyz + reach - origin) / step), 0, np.array(shape) - 1).astype(np.int64) + 1
    for p, z, l, h in zip(xyz, zs, lo, hi):
        gx = np.exp(-((coords[0][l[0] : h[0]] - p[0]) ** 2) * inv2s2) * float(z)
        gy = np.exp(-((coords[1][l[1] : h[1]] - p[1]) ** 2) * inv2s2)
        gz = np.exp(-((coords[2][l[2] : h[2]] - p[2]) ** 2) * inv2s2)
        rho[l[0] : h[0], l[1] : h[1], l[2] : h[2]] += gx[:, None, None] * gy[None, :, None] * gz[None, None, :]
    peak = rho.max()
    data = np.clip(np.rint(rho * (255.0 / peak)), 0, 255).astype(np.uint8)
    spacing = tuple(float(s) for s in step / step.min())
    return Volume(data, spacing=spacing, name=path.stem, kind="density")


# --------------------------------------------------------------------------- resampling


def resample(volume: Volume, shape: tuple[int, int, int], *, spacing=None) -> Volume:
    """Trilinear resampling to ``shape``: ``scipy.ndimage.zoom(data.astype(float32),
    zoom, order=1)`` (corner voxels map to corner voxels), then for integer volumes
    ``np.rint`` and clip to the dtype's range (uint8 stays uint8); float volumes stay
    float32.  ``spacing`` defaults to the old spacing times ``(n_in - 1) / (n_out - 1)``.
    """
    shape = tuple(int(n) for n in shape)
    if len(shape) != 3 or min(shape) < 3:
        raise ValueError(f"resample: shape must be 3 sides >= 3, got {shape}")
    src = volume.shape
    # zoom's output side is round(n_in * factor); with factor = n_out / n_in that
    # product is n_out to within one ulp, so the shape is exactly the one asked for.
    factors = [o / i for o, i in zip(shape, src)]
    out = scipy.ndimage.zoom(volume.data.astype(np.float32), zoom=factors, order=1)
    if out.shape != shape:  # explicit, so it also holds under python -O
        raise AssertionError(f"resample: zoom gave shape {out.shape}, expected {shape}")
    dt = volume.data.dtype
    if dt.kind in "iub":
        info = np.iinfo(dt) if dt.kind != "b" else None
        lo, hi = (info.min, info.max) if info else (0, 1)
        out = np.clip(np.rint(out), lo, hi).astype(dt)
    if spacing is None:
        spacing = tuple(
            s * (i - 1) / (o - 1) for s, i, o in zip(volume.spacing, src, shape)
        )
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
_EXTENSIONS = (".den", ".npy", ".pdb", ".raw")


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
    if name in ("head-scaleddown2", "head-scaleddown4"):
        return read_den(_data_file(f"{name}.den"), name=name)
    if name in _RESAMPLED:
        src = dataset("head-scaleddown2")
        # The paper renders these in voxel units, so they keep unit spacing.
        return Volume(resample(src, _RESAMPLED[name]).data, name=name, kind="ct")
    if name == "1ubi":
        v = density_from_pdb(_data_file("1ubi.pdb"), shape=(300, 300, 91))
        return Volume(v.data, spacing=v.spacing, name=name, kind="density")
    raise ValueError(f"unknown dataset {name!r}; datasets: {', '.join(DATASETS)}")


def dataset(name: str) -> Volume:
    """One of the project's named data sets (:data:`DATASETS`), read from
    :func:`data_dir`; derived ones (resampled heads, the 1ubi density map) are computed
    once and cached in memory.  A missing file raises FileNotFoundError naming the file
    and the VOLREN_DATA variable."""
    if name not in DATASETS:
        raise ValueError(f"unknown dataset {name!r}; datasets: {', '.join(DATASETS)}")
    return _dataset_cached(name, str(data_dir()))


def _valid_names() -> str:
    return (
        f"built-ins: {', '.join(BUILTINS)}; datasets: {', '.join(DATASETS)}; "
        f"or a file path ending in {', '.join(_EXTENSIONS)}"
    )


def load(spec: str | os.PathLike, **kw: Any) -> Volume:
    """A volume from a file path or a built-in name.

    * ``*.den`` -> :func:`read_den`; ``*.npy`` -> :func:`read_npy`; ``*.pdb`` ->
      :func:`density_from_pdb` (``shape=``, ``sigma=``, ``margin=`` accepted); ``*.raw``
      -> :func:`read_raw` (needs ``shape=`` and ``dtype=``).
    * ``"phantom"`` / ``"head-phantom"`` -> :func:`phantom_head` (``shape=``),
      ``"orientation"`` -> :func:`phantom_orientation` (``shape=``), or a name in
      :data:`DATASETS` -> :func:`dataset` (no keywords).

    An existing file wins over a built-in of the same name.  Anything else raises
    ValueError listing the valid names.
    """
    s = os.fspath(spec)
    p = Path(s)
    ext = p.suffix.lower()
    if ext in _EXTENSIONS or p.is_file():
        if not p.is_file():
            raise FileNotFoundError(f"volume file not found: {p}")
        if ext == ".den":
            return read_den(p, **kw)
        if ext == ".npy":
            return read_npy(p, **kw)
        if ext == ".pdb":
            return density_from_pdb(p, **kw)
        if ext == ".raw":
            if "shape" not in kw or "dtype" not in kw:
                raise TypeError(f"{p}: a .raw file needs shape=(nx, ny, nz) and dtype= keywords")
            return read_raw(p, **kw)
        raise ValueError(f"{p}: unsupported file type {ext!r}; {_valid_names()}")
    if s in ("phantom", "head-phantom"):
        return phantom_head(**kw)
    if s == "orientation":
        return phantom_orientation(**kw)
    if s in DATASETS:
        if kw:
            raise TypeError(f"dataset {s!r} takes no keywords, got {sorted(kw)}")
        return dataset(s)
    raise ValueError(f"unknown volume {s!r}; {_valid_names()}")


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
