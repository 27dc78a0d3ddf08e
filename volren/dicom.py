"""DICOM series through pydicom (the optional extra ``volren[io]``): :func:`read_dicom`.

One series per volume (the named file's SeriesInstanceUID), one orientation and grid,
evenly spaced slices, rescaling per slice in float64, decoding bounded in time.  The
readers' shared helpers (spacing, the one-line decode errors) are :mod:`volren.formats`'.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from .errors import VolumeFormatError
from .formats import _decoding, _spacing3, require
from .voxels import Volume

__all__ = ["DICOM_DECODE_TIMEOUT_S", "read_dicom"]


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
        raise VolumeFormatError(
            f"{folder}: {len(groups)} DICOM series in one folder ({listing}); name one file of the series to read"
        )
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
            raise VolumeFormatError(
                f"{ds.filename}: DICOM slice's ImageOrientationPatient {o.tolist()} differs "
                f"from {iop[0].tolist()} of {Path(slices[0].filename).name}: not one stack"
            )
    grid = {
        (int(get(ds, "Rows")), int(get(ds, "Columns")), tuple(float(v) for v in get(ds, "PixelSpacing")))
        for ds in slices
    }
    if len(grid) != 1:
        raise VolumeFormatError(
            f"{folder}: DICOM slices of different grids (rows, columns, PixelSpacing): {sorted(grid)}"
        )
    row, col = iop[0][:3], iop[0][3:]
    normal = np.cross(row, col)
    ipp = np.array([np.asarray(get(ds, "ImagePositionPatient"), np.float64) for ds in slices])
    pos = ipp @ normal
    order = np.argsort(pos, kind="stable")
    slices, pos, ipp = [slices[i] for i in order], pos[order], ipp[order]
    gaps = np.diff(pos)
    if np.any(gaps <= 1e-6):
        k = int(np.argmax(gaps <= 1e-6))
        raise VolumeFormatError(
            f"{folder}: DICOM slices {Path(slices[k].filename).name} and "
            f"{Path(slices[k + 1].filename).name} lie at the same position {pos[k]:g}"
        )
    if not np.allclose(gaps, np.median(gaps), rtol=1e-3, atol=1e-4):
        raise VolumeFormatError(
            f"{folder}: DICOM slices are not evenly spaced along their normal "
            f"(a gap or missing slice: distances {np.unique(np.round(gaps, 4)).tolist()})"
        )
    # Slices displaced within their plane (a gantry tilt) would be a sheared volume.
    inplane = ipp - np.outer(pos, normal)
    if not np.allclose(inplane, inplane[0], atol=1e-3):
        raise VolumeFormatError(
            f"{folder}: DICOM slices are shifted within their plane from slice to slice "
            f"(a tilted or sheared stack), not a box of voxels"
        )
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
            raise VolumeFormatError(
                f"{f}: DICOM pixel data in {tsyntax.name} ({tsyntax}): pydicom has no decoder for it"
            ) from None
        if not decoder.is_available:
            raise VolumeFormatError(
                f"{f}: DICOM pixel data in {tsyntax.name}: no decoder installed (install one "
                f"of: {'; '.join(decoder.missing_dependencies)})"
            )
    if int(getattr(ds, "SamplesPerPixel", 1)) != 1:
        raise VolumeFormatError(
            f"{f}: a colour DICOM image ({ds.SamplesPerPixel} samples per pixel) is not a greyscale slice"
        )
    with _decoding(Path(f), "DICOM pixel data"):
        pixels = np.asarray(_call_bounded(lambda: ds.pixel_array, timeout, f"{f}: DICOM pixel data"))
    if pixels.shape != (int(ds.Rows), int(ds.Columns)):
        raise VolumeFormatError(
            f"{f}: DICOM pixel data of shape {pixels.shape}, expected one "
            f"{ds.Rows} x {ds.Columns} frame (multi-frame files are not read)"
        )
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
    dt: np.dtype = np.dtype(np.float32 if max(-lo, hi) < np.finfo(np.float32).max else np.float64)
    if integral:
        dt = next((np.dtype(t) for t in (np.int16, np.int32) if np.iinfo(t).min <= lo and hi <= np.iinfo(t).max), dt)
    out = np.empty((len(stored), *stored[0].shape), dt)
    for k, ((m, b), px) in enumerate(zip(lines, stored)):
        out[k] = px.astype(np.float64) * m + b  # exact for integers up to 2**53
    return out


def read_dicom(
    path: str | os.PathLike,
    *,
    kind: str = "ct",
    spacing=None,
    name: str | None = None,
    decode_timeout: float = DICOM_DECODE_TIMEOUT_S,
) -> Volume:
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
    return Volume(
        np.ascontiguousarray(data.transpose(2, 1, 0)), spacing=sp, name=folder.name if name is None else name, kind=kind
    )
