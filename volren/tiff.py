"""TIFF stacks through tifffile (the optional extra ``volren[io]``): :func:`read_tiff`.

A multi-page greyscale stack is a volume; its spacing comes from ImageJ's calibration or
OME's physical sizes only (a plain file's resolution tags are a print density, not a
voxel size); colour pictures are refused; the first page's Orientation tag and a
MinIsWhite photometric are applied.  The readers' shared helpers (names, spacing, the
one-line decode errors) are :mod:`volren.formats`'.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import VolumeFormatError
from .formats import _check3d, _decoding, _name, _quiet, _spacing3, require
from .voxels import Volume

__all__ = ["read_tiff"]


_TIFF_COLOUR = {2: "RGB", 3: "palette-colour", 6: "YCbCr", 8: "CIELab"}  # TIFF Photometric values
_MICRONS = {
    "nm": 1e-3,
    "um": 1.0,
    "\u00b5m": 1.0,
    "\u03bcm": 1.0,
    "micron": 1.0,
    "mm": 1e3,
    "cm": 1e4,
    "m": 1e6,
    "in": 25400.0,
    "inch": 25400.0,
}  # OME length units, in micrometres (OME's default unit)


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
    data = data[:, :: -1 if flip_y else 1, :: -1 if flip_x else 1]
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
            f"samples per pixel, axes {series.axes} {series.shape}); write one greyscale page per slice"
        )
    if sizes.get("C", 1) > 1:
        raise VolumeFormatError(
            f"{path}: a TIFF image of {sizes['C']} channels (axes {series.axes} {series.shape}) "
            f"is not a scalar volume: write one channel as greyscale pages"
        )
    data = np.asarray(series.asarray())
    data = data.reshape([n for n in data.shape if n != 1] or [1])
    if data.ndim == 2:
        raise VolumeFormatError(
            f"{path}: one {data.shape[0]} x {data.shape[1]} TIFF image is not a volume "
            f"(a stack needs one page per slice)"
        )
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
