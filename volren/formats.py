"""Volume file formats: ``.den`` (the C reference's), ``.npy`` and headerless raw voxels.

Pure NumPy (never imports jax).  Readers return a :class:`volren.volume.Volume` indexed
``data[x, y, z]``; in files (``.den`` and raw with ``order="xyz"``) x varies fastest:
voxel ``(x, y, z)`` is at flat index ``((z * ny) + y) * nx + x``.  Writers are atomic
(:mod:`volren.atomic`).  Malformed files raise :class:`volren.volume.VolumeFormatError`
naming the file and the problem.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .atomic import write_bytes
from .volume import Volume, VolumeFormatError

__all__ = ["DenHeader", "DEN_HEADER_BYTES", "read_den_header", "read_den", "write_den", "read_npy", "read_raw"]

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
