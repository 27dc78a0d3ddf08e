"""The records dashsim reads, key by key: the one place their ``.npz`` schema is written down.

volren writes them (``TileWork.save``, ``AdaptiveTrace.save``, and the access traces of
``volren.access_trace`` in the same files); dashsim reads them as plain NumPy and never imports
volren.  A test renders a frame, saves it and checks the file against these lists.

TileWork (``FrameWork.load``)
    ``tile`` (int), ``image_shape`` (2,), ``shading_entries`` (int, optional: 0), the
    per-tile int64 (tiles_y, tiles_x) counters :data:`COUNTERS`, optionally the counters
    :data:`OPTIONAL`, and any further per-tile arrays as ``extra_<name>``
    (``extra_cycles_direct``: cycles charged directly, synthetic frames).
AdaptiveTrace (``AdaptiveWork.load``; recognised by ``region_size``)
    :data:`TRACE_KEYS` (the scalars ``wmax``, ``tile``, ``width``, ``height``; per region
    ``region_size``, ``region_xy``, ``region_split``, ``region_parent``; per pixel (h, w)
    ``traced``, ``samples``, ``cells_visited``, ``cells_skipped``, ``colour`` (h, w, 4)),
    and the rule it was decided by, :data:`RULE_KEYS` (optional).  volren also writes
    ``region_tile``, ``region_corners`` and ``traced_level``, which dashsim recomputes or
    does not need.
Access traces (``dashsim.accesses.AccessTrace``; optional in either record)
    :data:`ACCESS_KEYS`, defined in ``volren/access_trace.py``'s docstring: per ray (R,) its
    reads as byte addresses (CSR: ``acc_addresses`` uint32 (N,), ``acc_offsets`` (R + 1,)),
    its pixel and its pixel write, the replay's own counts, and the layout table of the
    arrays the addresses fall in.
"""

from __future__ import annotations

import numpy as np

from .errors import RecordError

COUNTERS = ("rays_cast", "rays_hit", "samples", "cells_visited", "cells_skipped", "rays_early")
# Counters of every volren TileWork that older records (and synthetic frames) may lack.
OPTIONAL = ("rays_traced", "pixels_interpolated")
# Every counter volren's TileWork holds and writes, in the order it writes them.
TILEWORK_COUNTERS = (
    "rays_cast",
    "rays_traced",
    "pixels_interpolated",
    "rays_hit",
    "samples",
    "cells_visited",
    "cells_skipped",
    "rays_early",
)
assert sorted(TILEWORK_COUNTERS) == sorted(COUNTERS + OPTIONAL)
TILEWORK_SCALARS = ("tile", "image_shape", "shading_entries")

TRACE_KEYS = (
    "wmax",
    "tile",
    "width",
    "height",
    "region_size",
    "region_xy",
    "region_split",
    "region_parent",
    "traced",
    "samples",
    "cells_visited",
    "cells_skipped",
    "colour",
)
RULE_KEYS = ("threshold", "compare", "c_reference", "metric")
# The 13-bit normal-code table's computed entries (docs/c-reference.md, "Classification, normals
# and the shading table"; volren's shading.N_CODES):
# what an adaptive trace, which does not store it, is assumed to have rebuilt.
DEFAULT_SHADING_ENTRIES = 7_938

ACCESS_KEYS = (
    "acc_addresses",
    "acc_offsets",
    "acc_pixel",
    "acc_write",
    "acc_samples",
    "acc_cells_visited",
    "acc_cells_skipped",
    "acc_layout_name",
    "acc_layout_base",
    "acc_layout_bytes",
    "acc_layout_writable",
    "acc_align",
    "acc_octree_levels",
    "acc_width",
    "acc_height",
)


def tile_grid(image_shape, tile) -> tuple[int, int]:
    """Number of tiles (tiles_y, tiles_x) covering an image of (height, width) with square
    tiles of side ``tile`` (the last row and column may be partial)."""
    h, w = image_shape
    return (-(-h // tile), -(-w // tile))


def check_npz(path) -> None:
    """Raise RecordError unless ``path`` is an ``.npz`` archive (what records are) whose every
    array holds the bytes its header declares (a crafted header would size an allocation)."""
    import zipfile
    import zlib

    from numpy.lib import format as npy

    if not zipfile.is_zipfile(path):
        raise RecordError(
            f"{path}: not a work record (TileWork or AdaptiveTrace .npz, written by volren render --work)"
        )
    try:
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                if not info.filename.endswith(".npy"):
                    continue
                with zf.open(info) as fh:
                    version = npy.read_magic(fh)
                    read = npy.read_array_header_1_0 if version == (1, 0) else npy.read_array_header_2_0
                    shape, _, dtype = read(fh, max_header_size=1 << 16)
                    header = fh.tell()
                need = int(np.prod(shape, dtype=object)) * dtype.itemsize
                if need > info.file_size - header:
                    raise RecordError(
                        f"{path}: array {info.filename[:-4]!r} declares shape {shape} of {dtype} "
                        f"({need} bytes) but holds {info.file_size - header} bytes"
                    )
    except (ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        if isinstance(exc, RecordError):
            raise
        raise RecordError(f"{path}: not a readable work record .npz ({type(exc).__name__}: {exc})") from None


# -- field checks: every reader validates each field where it reads it, naming the field -------
# Bounds the records imply nothing about are documented limits: an image side (the paper's
# images are at most 432 pixels; the C program's MAX_OUTLEN is 4,096 samples a ray).
MAX_IMAGE_SIDE = 1 << 14


def _fail(field: str, message: str):
    raise RecordError(f"{field}: {message}")


def scalar(value, field: str) -> np.ndarray:
    """``value`` as a 0-d numeric (or bool) array; RecordError naming ``field`` otherwise."""
    a = np.asarray(value)
    if a.ndim != 0:
        _fail(field, f"must be a single number, got an array of shape {a.shape}")
    if a.dtype.kind not in "biuf":
        _fail(field, f"must be a number, got {a.dtype} {_show(a)}")
    return a


def scalar_int(value, field: str, lo: int | None = None, hi: int | None = None) -> int:
    """``value`` as an int within ``[lo, hi]`` (a float must be integral and finite)."""
    a = scalar(value, field)
    if a.dtype.kind == "f" and not (np.isfinite(a) and float(a) == np.floor(a)):
        _fail(field, f"must be an integer, got {_show(a)}")
    v = int(a)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        shown = v if abs(v) < 10**15 else f"{v:.3g}"
        _fail(field, f"{shown} outside [{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]")
    return v


def scalar_float(value, field: str, lo: float = 0.0, hi: float = float("inf")) -> float:
    """``value`` as a finite float within ``[lo, hi]``."""
    v = float(scalar(value, field))
    if not (np.isfinite(v) and lo <= v <= hi):
        _fail(field, f"must be a finite number in [{lo:g}, {hi:g}], got {v!r}")
    return v


def scalar_str(value, field: str) -> str:
    """``value`` as a str (a 0-d string array, as ``np.savez`` stores one)."""
    a = np.asarray(value)
    if a.ndim != 0 or a.dtype.kind not in "US":
        _fail(field, f"must be one string, got {a.dtype} of shape {a.shape}")
    return str(a)


def int_array(
    value, field: str, shape=None, lo: int | None = None, hi: int | None = None, ndim: int | None = None
) -> np.ndarray:
    """``value`` as an int64 array: numeric with integral values, of ``shape`` (None entries:
    any length) or ``ndim`` dimensions, each value within ``[lo, hi]``."""
    a = np.asarray(value)
    if a.dtype.kind not in "biuf":
        _fail(field, f"must hold integers, got dtype {a.dtype}")
    want = len(shape) if shape is not None else ndim
    if want is not None and a.ndim != want:
        _fail(field, f"must have {want} dimension(s), got shape {a.shape}")
    if shape is not None and any(s is not None and s != n for s, n in zip(shape, a.shape)):
        _fail(field, f"shape {a.shape}, expected {tuple('any' if s is None else s for s in shape)}")
    if a.dtype.kind == "f" and a.size:
        if not np.all(np.isfinite(a)) or not np.all(a == np.floor(a)):
            _fail(field, "must hold integers (a non-integral, NaN or infinite value)")
        if np.abs(a).max() >= 2.0**63:
            _fail(field, "a value beyond int64")
    if a.dtype.kind == "u" and a.size and int(a.max()) >= 2**63:
        _fail(field, "a value beyond int64")
    a = a.astype(np.int64)
    if a.size and lo is not None and int(a.min()) < lo:
        _fail(field, f"a value {int(a.min())} below {lo}")
    if a.size and hi is not None and int(a.max()) > hi:
        _fail(field, f"a value {int(a.max())} above {hi}")
    return a


def bool_array(value, field: str, shape=None) -> np.ndarray:
    """``value`` as a bool array of ``shape``: bool, or integers that are 0 or 1."""
    a = np.asarray(value)
    if a.dtype.kind != "b":
        a = int_array(a, field, shape, 0, 1)
    elif shape is not None:
        int_array(a, field, shape)
    return a.astype(bool)


def _show(a: np.ndarray) -> str:
    s = repr(a.item()) if a.size == 1 else f"shape {a.shape}"
    return s if len(s) <= 40 else s[:37] + "..."
