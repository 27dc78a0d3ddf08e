"""Levoy's (1988) opacity classification, normals and base colours of a voxel volume (NumPy).

Contract.  Input ``data``: a real-valued array (nx, ny, nz) indexed [x, y, z], normally
uint8, each axis >= 3.  Opacity and normals need central differences, so everything is
computed for the *working volume*, the input minus 1 voxel on every side: shape
``(mx, my, mz) = (nx - 2, ny - 2, nz - 2)``, working voxel ``(i, j, k)`` = input voxel
``(i + 1, j + 1, k + 1)``.

* :func:`gradients` -> (mx, my, mz, 3) int32 (integer data) or float32: the *un-halved*
  central differences ``f(x+1) - f(x-1)`` per axis.
* :func:`classify` -> :class:`Classified` with ``opacity`` uint8 (mx, my, mz),
  ``normal_code`` uint16 (mx, my, mz) (:func:`volren.shading.normal_codes` of the
  un-halved gradient), ``colour_index`` uint8 (mx, my, mz) and ``colour_lut`` float32
  (256, 3) in [0, 1]; a voxel's base colour is ``colour_lut[colour_index]``.

Transfer functions are frozen (hashable) dataclasses:

* :class:`RegionBoundary` (CT): ``opacity = a_d(f) a_g(|grad|)``, ``a_d`` 0 up to ``low``,
  linear to 1 at ``high``; ``a_g = min(|grad| / grad_scale, 1)`` with
  ``|grad| = 0.5 sqrt(G)``, ``G`` the squared length of the un-halved difference vector;
  opacity 0 where ``f <= min_density`` or ``G <= min_grad_sq``.
* :class:`IsoContours` of :class:`IsoContour` (density maps): per surface
  ``a_n = a_v (1 - |f_v - f| / (r |grad f|))`` where positive, ``a_v`` where
  ``|grad f| = 0`` and ``f = f_v``, else 0; surfaces combine as ``1 - prod(1 - a_n)``.
  Here ``|grad f|`` is the *halved* central-difference magnitude (a true derivative
  estimate), so ``r`` is a thickness in voxels.

Rounding of the stored opacity ``round(a * 255)``:

* ``c_reference=False``: ``np.rint`` (round half to even) of the float32 ``a * 255``.
* ``c_reference=True`` (CT only, 8-bit data): the C reference's ``NINT``,
  ``(int)(x + 0.5)`` (round half up), applied to ``x = (float)(a * 255)``, where ``a`` is the
  float32 product of the C code's float32 look-up tables (``a_d`` and ``a_g`` are built by
  repeated float32 addition of ``1/(high-low)`` and ``1/grad_scale``, exactly as its
  ``Init_Opacity`` does) and ``|grad|`` is *truncated* to an integer before the ``a_g``
  look-up (``(int)(float)(0.5 sqrt(G))``).  docs/c-reference.md, "Classification, normals and
  the shading table".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from . import shading
from .errors import TransferFunctionError, TransferFunctionTypeError, VolumeError, VolumeTypeError
from .transfer import (
    IsoContour,
    IsoContours,
    RegionBoundary,
    colormap_colours,
    ct_ramp_tf,
    ct_tf_for,
    data_range,
    default_ct_tf,
    default_density_tf,
    density_tf_for,
    iso_tf,
)

__all__ = [
    "RegionBoundary",
    "IsoContour",
    "IsoContours",
    "Classified",
    "gradients",
    "classify",
    "default_ct_tf",
    "default_density_tf",
    "data_range",
    "ct_ramp_tf",
    "ct_tf_for",
    "density_tf_for",
    "iso_tf",
    "colormap_colours",
]

_SLAB = 16  # x-slabs of the working volume per chunk: bounds temporaries on 256^3 volumes


@dataclass(frozen=True, eq=False)
class Classified:
    """Per-voxel classification of the working volume (mx, my, mz).

    ``opacity`` uint8 (0-255), ``normal_code`` uint16 (13-bit code, see
    :mod:`volren.shading`), ``colour_index`` uint8, ``colour_lut`` float32 (256, 3) in
    [0, 1], ``c_reference``: whether the C reference's rules made it (its zero-normal code
    differs).  Compared and hashed by identity (``eq=False``), so it can key a cache.
    """

    opacity: np.ndarray
    normal_code: np.ndarray
    colour_index: np.ndarray
    colour_lut: np.ndarray
    c_reference: bool = False

    @property
    def shape(self) -> tuple[int, int, int]:
        """Working-volume shape (mx, my, mz)."""
        return tuple(self.opacity.shape)


# --------------------------------------------------------------------------------------
# gradients
# --------------------------------------------------------------------------------------


def _validate(data) -> np.ndarray:
    a = np.asarray(data)
    if a.ndim != 3:
        raise VolumeError(f"volume must be 3-D (nx, ny, nz), got shape {a.shape}")
    if min(a.shape) < 3:
        raise VolumeError(
            f"volume too small: need >= 3 voxels per axis (1 interior voxel "
            f"after the 1-voxel inset), got shape {a.shape}"
        )
    if a.dtype == np.bool_:
        return a.astype(np.uint8) * np.uint8(255)  # a mask: 0 outside, 255 inside (as volren.volume.Volume)
    if not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
        raise VolumeTypeError(f"volume must have an integer or float dtype, got {a.dtype}")
    if np.issubdtype(a.dtype, np.floating) and not np.all(np.isfinite(a)):
        raise VolumeError("volume contains NaN or infinite values")
    return np.ascontiguousarray(a)


def _work_dtype(a: np.ndarray):
    """Dtype of differences: int32 for 8-bit integers, int64 wider, float32 floats.
    (:func:`_slab_gradients` moves wide integers whose squared gradients could overflow
    int64 to float64.)"""
    if np.issubdtype(a.dtype, np.integer):
        # 16-bit data needs int64 too: 3 squared differences of up to 65535 overflow int32
        return np.int32 if a.dtype.itemsize == 1 else np.int64
    return np.float32


# Wider value ranges of integer data get float64 differences: the sum of three squared
# differences of up to this range fits int64 (3 * 1.753e9^2 < 2^63), wider ones would wrap.
_INT64_SAFE_RANGE = 1_753_000_000


def _slab_gradients(a: np.ndarray, x0: int, x1: int):
    """Un-halved central differences of working x-slabs [x0, x1): three (x1-x0, my, mz) arrays."""
    wt = _work_dtype(a)
    c = a[x0 : x1 + 2]  # input x in [x0, x1 + 2) covers neighbours of working x0..x1-1
    if wt is np.int64 and c.size and int(c.max()) - int(c.min()) > _INT64_SAFE_RANGE:
        wt = np.float64  # uint32 / int64 data near their limits: exact to 2^53, no wrap-around
    c = c.astype(wt)
    gx = c[2:, 1:-1, 1:-1] - c[:-2, 1:-1, 1:-1]
    gy = c[1:-1, 2:, 1:-1] - c[1:-1, :-2, 1:-1]
    gz = c[1:-1, 1:-1, 2:] - c[1:-1, 1:-1, :-2]
    return gx, gy, gz


def gradients(data) -> np.ndarray:
    """Un-halved central differences ``f(x+1) - f(x-1)`` per axis over interior voxels.

    ``data`` (nx, ny, nz) -> (nx-2, ny-2, nz-2, 3): int32 for integer data, float32 for
    float data.  Component order (x, y, z).
    """
    a = _validate(data)
    gx, gy, gz = _slab_gradients(a, 0, a.shape[0] - 2)
    g = np.stack([gx, gy, gz], axis=-1)
    if np.issubdtype(g.dtype, np.integer) and g.dtype != np.int32:
        if g.size and (g.max() > np.iinfo(np.int32).max or g.min() < np.iinfo(np.int32).min):
            raise TransferFunctionError("gradients do not fit int32")
        g = g.astype(np.int32)
    return g


# --------------------------------------------------------------------------------------
# C reference look-up tables
# --------------------------------------------------------------------------------------


def _ramp_table_c(low: int, high: int, size: int) -> np.ndarray:
    """The C code's float32 ramp table: 0 up to ``low``, repeated float32 addition of
    ``(float)(1.0/(high-low))`` from ``low`` up to ``high - 1``, 1 from ``high`` on."""
    t = np.zeros(size, dtype=np.float32)
    inc = np.float32(1.0 / (float(high) - float(low)))
    for i in range(low, high - 1):
        t[i + 1] = np.float32(t[i] + inc)  # float + float in C: one float32 rounding
    t[high:] = np.float32(1.0)
    return t


@lru_cache(maxsize=8)  # tf is frozen and hashable; the tables are read-only afterwards
def _c_opacity_lut(tf: RegionBoundary):
    """C reference (density 0..255) x (truncated |grad| 0..max) -> uint8 opacity table, and
    the squared-length -> truncated |grad| index table."""
    for name in ("low", "high", "grad_scale"):
        v = getattr(tf, name)
        if float(v) != int(v):
            raise TransferFunctionError(f"c_reference needs an integer RegionBoundary.{name}, got {v}")
    low, high, gs = int(tf.low), int(tf.high), int(tf.grad_scale)
    if not (0 <= low < high <= 255):
        raise TransferFunctionError(f"c_reference needs 0 <= low < high <= 255, got {low}, {high}")
    max_g2 = 3 * 255 * 255  # largest squared un-halved difference length of 8-bit data
    g2 = np.arange(max_g2 + 1, dtype=np.float64)
    # C: magnitude (float) = .5*sqrt((double)magnitude); index = (int)magnitude
    mag_index = np.trunc((0.5 * np.sqrt(g2)).astype(np.float32)).astype(np.int32)
    n_mag = int(mag_index[-1]) + 1
    dens_t = _ramp_table_c(low, high, 256)
    mag_t = _ramp_table_c(0, gs, max(n_mag, gs + 1))[:n_mag]
    a = (dens_t[:, None] * mag_t[None, :]).astype(np.float32)  # float * float
    x = (a * np.float32(255)).astype(np.float32)  # opacity * MAX_OPC (float)
    lut = np.floor(x.astype(np.float64) + 0.5)  # NINT: (int)(x + 0.5), x double
    lut = np.where(a > 0, lut, 0).astype(np.uint8)  # C stores only opacity > 0
    lut.flags.writeable = False
    mag_index.flags.writeable = False
    return lut, mag_index


# --------------------------------------------------------------------------------------
# classification
# --------------------------------------------------------------------------------------


def _colour_tables(a: np.ndarray, tf, interior_slab: np.ndarray) -> np.ndarray:
    """Colour index (uint8) of one slab of interior voxels."""
    if isinstance(tf, RegionBoundary):
        return np.zeros(interior_slab.shape, np.uint8)
    lo, hi = tf.value_range
    if a.dtype == np.uint8 and (lo, hi) == (0.0, 255.0):
        return interior_slab.astype(np.uint8, copy=True)
    v = (interior_slab.astype(np.float32) - np.float32(lo)) * np.float32(255.0 / (hi - lo))
    return np.clip(np.rint(v), 0, 255).astype(np.uint8)


def _colour_lut(tf) -> np.ndarray:
    if isinstance(tf, RegionBoundary):
        return np.tile(np.asarray(tf.colour, np.float32), (256, 1))
    lo, hi = tf.value_range
    i = np.arange(256, dtype=np.float64)
    # (hi - lo) overflows only for ranges spanning float64's: then the (rounded) halves
    values = lo + i * (hi - lo) / 255.0 if math.isfinite(hi - lo) else lo + 2.0 * (i * (hi / 2 - lo / 2) / 255.0)
    surf = sorted(tf.surfaces, key=lambda s: s.value)
    xs = np.array([s.value for s in surf], np.float64)
    cols = np.array([s.colour for s in surf], np.float64)
    lut = np.stack([np.interp(values, xs, cols[:, c]) for c in range(3)], axis=1)
    return lut.astype(np.float32)


# Float data whose largest magnitude lies outside this range is classified scaled by a
# power of two (:func:`_safe_range`): float32 squared gradients overflow above 2^62
# (3 (2 * 2^62)^2 = 3 * 2^126 < 2^128, float32's limit), float64 data beyond float32's
# range cannot even be cast, and below 2^-60 the squared differences underflow.  Inside
# it nothing changes (a power-of-two scale is exact, so it would change no bit either).
FLOAT_SAFE_RANGE = (2.0**-60, 2.0**62)


def _scaled_tf(tf, k: int):
    """``tf`` for data multiplied by 2^k: values, ramps and gradient scales times 2^k,
    squared-gradient thresholds times 4^k, thicknesses (voxels) and opacities as they are."""

    def m(v):
        return float(np.ldexp(float(v), k))

    if isinstance(tf, RegionBoundary):
        return replace(
            tf,
            low=m(tf.low),
            high=m(tf.high),
            grad_scale=m(tf.grad_scale),
            min_density=m(tf.min_density),
            min_grad_sq=float(np.ldexp(float(tf.min_grad_sq), 2 * k)),
        )
    return replace(
        tf,
        surfaces=tuple(replace(c, value=m(c.value)) for c in tf.surfaces),
        value_range=(m(tf.value_range[0]), m(tf.value_range[1])),
    )


def _safe_range(a: np.ndarray, tf):
    """Float data and its transfer function scaled by the power of two 2^k that brings the
    largest magnitude (of the data and the transfer function's values) into [128, 256)
    when it lies outside :data:`FLOAT_SAFE_RANGE` (the
    opacities, colour indices and normal codes are ratios and directions: the same as the
    unscaled data's would be in exact arithmetic); anything else as it is."""
    if not np.issubdtype(a.dtype, np.floating) or not a.size:
        return a, tf
    # the transfer function's values count too: a ramp far above all the data (or data all
    # zero) must not overflow float32 either; the data then scales towards 0, and its
    # opacity is 0 as it would be unscaled
    values = (
        (tf.low, tf.high, tf.grad_scale)
        if isinstance(tf, RegionBoundary)
        else (*tf.value_range, *(c.value for c in tf.surfaces))
    )
    big = max(float(np.max(np.abs(a))), *(abs(float(v)) for v in values))
    if big == 0.0 or FLOAT_SAFE_RANGE[0] <= big <= FLOAT_SAFE_RANGE[1]:
        return a, tf
    k = 8 - int(np.frexp(big)[1])  # big = f 2^e, f in [0.5, 1): big 2^k in [128, 256)
    return np.ldexp(a.astype(np.float64), k), _scaled_tf(tf, k)


def _float32_safe(g: np.ndarray) -> np.ndarray:
    """Gradients of wide integer data (float64) scaled by a power of two (exact: the
    directions, so the normal codes, do not change) so that their squared lengths fit
    float32, which :func:`volren.shading.normal_codes` computes in."""
    if g.dtype != np.float64 or not g.size:
        return g
    big = float(np.abs(g).max())
    if big <= 2.0**60:
        return g
    return g * 2.0 ** (60 - math.ceil(math.log2(big)))


def _root(g2) -> np.ndarray:
    """float32 |gradient| from its square: float32 arithmetic as always, except for the
    float64 squares of wide integer data (:func:`_slab_gradients`), whose root is taken
    before the cast (their squares can exceed float32's range)."""
    if g2.dtype == np.float64:
        return np.sqrt(g2).astype(np.float32)
    return np.sqrt(g2.astype(np.float32))


def _opacity_region_default(f, g2, tf: RegionBoundary) -> np.ndarray:
    f = f.astype(np.float32)
    gmag = np.float32(0.5) * _root(g2)
    a_d = np.clip((f - np.float32(tf.low)) * np.float32(1.0 / (tf.high - tf.low)), 0, 1)
    a_g = np.minimum(gmag * np.float32(1.0 / tf.grad_scale), np.float32(1))
    a = a_d * a_g
    a[(f <= tf.min_density) | (g2 <= tf.min_grad_sq)] = 0
    return np.rint(a * np.float32(255)).astype(np.uint8)


def _opacity_iso(f, g2, tf: IsoContours) -> np.ndarray:
    f = f.astype(np.float32)
    gmag = np.float32(0.5) * _root(g2)  # halved: a derivative estimate
    flat = gmag == 0
    transparency = np.ones(f.shape, np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        for s in tf.surfaces:
            dist = np.abs(np.float32(s.value) - f)
            an = np.float32(s.opacity) * (1 - dist / (np.float32(s.thickness) * gmag))
            an = np.where(flat, np.where(dist == 0, np.float32(s.opacity), 0), an)
            transparency *= 1 - np.clip(an, 0, 1)
    a = 1 - transparency
    return np.rint(np.clip(a, 0, 1) * np.float32(255)).astype(np.uint8)


def classify(data, tf=None, c_reference: bool = False) -> Classified:
    """Classify and encode normals of the working volume of ``data``.

    ``data``: (nx, ny, nz) real array, each axis >= 3, no NaN/inf.  ``tf``: a
    :class:`RegionBoundary` (default :func:`default_ct_tf`) or :class:`IsoContours`.
    ``c_reference=True`` follows the C reference exactly (docs/c-reference.md): integer
    un-halved gradients, truncated integer ``|grad|``, its float32 tables and
    round-half-up, and its normal-code rules; it needs a RegionBoundary with integer
    ``low``, ``high``, ``grad_scale`` and integer data in 0 ... 255.

    Returns :class:`Classified` for the (nx-2, ny-2, nz-2) working volume.  Colours: for
    a RegionBoundary every ``colour_index`` is 0 and ``colour_lut`` is ``tf.colour``
    everywhere; for IsoContours ``colour_index`` is the 8-bit density (see
    :class:`IsoContours` ``value_range`` for non-uint8 data) and ``colour_lut[i]`` the
    piecewise-linear interpolation of the surfaces' colours over their isovalues at that
    density (constant beyond the first and last isovalue).  Vectorised over x-slabs; a
    256 x 256 x 226 volume takes about a second.
    """
    if tf is None:
        tf = default_ct_tf()
    if not isinstance(tf, (RegionBoundary, IsoContours)):
        raise TransferFunctionTypeError(f"tf must be a RegionBoundary or IsoContours, got {type(tf).__name__}")
    a = _validate(data)
    if c_reference:
        if not isinstance(tf, RegionBoundary):
            raise TransferFunctionError("c_reference mode exists only for the CT RegionBoundary transfer function")
        if not np.issubdtype(a.dtype, np.integer) or a.min() < 0 or a.max() > 255:
            raise TransferFunctionError("c_reference mode needs integer data in 0 ... 255 (8-bit)")
        lut, mag_index = _c_opacity_lut(tf)
    a, tf_scaled = _safe_range(a, tf)

    mx, my, mz = (s - 2 for s in a.shape)
    opacity = np.empty((mx, my, mz), np.uint8)
    codes = np.empty((mx, my, mz), np.uint16)
    cindex = np.empty((mx, my, mz), np.uint8)
    for x0 in range(0, mx, _SLAB):
        x1 = min(x0 + _SLAB, mx)
        gx, gy, gz = _slab_gradients(a, x0, x1)
        g2 = gx * gx + gy * gy + gz * gz
        f = a[x0 + 1 : x1 + 1, 1:-1, 1:-1]
        if c_reference:
            keep = (f > tf.min_density) & (g2 > tf.min_grad_sq)
            op = lut[f.astype(np.intp), mag_index[g2]]
            opacity[x0:x1] = np.where(keep, op, 0)
        elif isinstance(tf, RegionBoundary):
            opacity[x0:x1] = _opacity_region_default(f, g2, tf_scaled)
        else:
            opacity[x0:x1] = _opacity_iso(f, g2, tf_scaled)
        codes[x0:x1] = shading.normal_codes(_float32_safe(np.stack([gx, gy, gz], axis=-1)), c_reference=c_reference)
        cindex[x0:x1] = _colour_tables(a, tf_scaled, f)
    return Classified(
        opacity=opacity,
        normal_code=codes,
        colour_index=cindex,
        colour_lut=_colour_lut(tf),
        c_reference=bool(c_reference),
    )
