"""13-bit normal codes and the shading look-up table (Nieh & Levoy 1992; docs/paper.md and docs/c-reference.md).

A voxel's surface normal ``n = -grad / |grad|`` is stored as a 13-bit code (6 bits each for the
quantised y and z components, 1 bit for the sign of x), and a per-view table of
:data:`TABLE_SIZE` shades (0-255 scale) is indexed by that code.  Contracts:

``normal_codes(grad (..., 3), c_reference) -> uint16 (...)``
    NumPy, host side.  Codes 0 ... 7937 for non-zero gradients; the zero gradient gets
    :data:`C_ZERO_NORMAL_CODE` (7879) in the C reference mode and :data:`ZERO_NORMAL_CODE`
    (8191) otherwise.
``code_normals(c_reference) -> (normals float32 (8192, 3), valid bool (8192,))``
    The vector each code stands for, in volume (x, y, z) space.
``shading_table(light, halfway, c_reference, ...) -> float32 (8192,)``
    Shade per code, in NumPy on the host: the renderer builds one table per view
    (:func:`volren.rendering.view_table`, 8,192 entries, microseconds) and passes it to the
    kernel as a traced input.
``light_vectors(view_rotation, ...)`` / ``light_vectors_c_reference(M4)`` -> ``(L, H)``
    Unit light and halfway vectors in volume space, float32 (3,) each.

Code layout (the C reference's ``TADDR``): for quantised components ``y, z`` in -31 ... 31
and ``xbit`` in {0, 1}, ``code = 3968 + (63 z + y) 2 + xbit``.  ``(63 z + y)`` is unique
for those ranges, so the 63 x 63 x 2 = 7,938 codes fill 0 ... 7937 exactly.  ``xbit = 1``
means ``n_x > 0`` and ``xbit = 0`` means ``n_x <= 0`` (the decoded ``n_x`` is then
``-sqrt(1 - n_y^2 - n_z^2)``, which is 0 for a normal in the y-z plane).

Two modes:

* ``c_reference=True`` reproduces SPLASH volrend bit for bit: y and z are *truncated*
  towards zero, the decoded vector is not renormalised, shades are rounded half up
  (``(int)(x + 0.5)``) and computed with the same float32 operations in the same order
  as the C code, its double-precision steps (``pow``, ``sqrt``) in float64.  (Under XLA,
  fused multiply-adds and the lack of float64 would change last bits, and a last bit can
  move a shade across a rounding boundary: about one entry in one table in a hundred views.
  Hence NumPy.)
* ``c_reference=False`` (default) rounds y and z to nearest, renormalises the decoded
  vector to unit length (rounding can give ``y^2 + z^2`` slightly above ``31^2``; those
  codes decode to ``n_x = 0`` and the (y, z) direction), keeps shades as floats and gives
  the zero gradient its own code whose entry is the ambient term.
"""

from __future__ import annotations

import numpy as np

TABLE_SIZE = 8192
"""Entries of the shading table (2^13); codes 0 ... 7937 are normals."""

N_CODES = 7938
"""Codes that stand for a normal: 63 * 63 * 2."""

NORM_SHIFT = 31
"""Quantisation scale: a unit component maps to -31 ... 31."""

CODE_OFFSET = 3968
"""Code of (z, y, xbit) = (0, 0, 0); the C reference's LOOKUP_HSIZE."""

ZERO_NORMAL_CODE = 8191
"""Default mode: code of a zero gradient; its table entry is the ambient term."""

C_ZERO_NORMAL_CODE = CODE_OFFSET + (63 * 31 + 2) * 2 + 1  # 7879
"""C reference mode: code of a zero gradient, (z, y, x) = (31, 2, 1); its entry is forced
to the ambient term (that (y, z) pair lies outside the unit disc, so no real normal uses it)."""

ZERO_GRAD_SQ = 1e-5
"""A gradient whose squared length is at most this counts as zero (the C reference's SMALL)."""

_RSHIFT = 1.0 / 31.0  # the C reference's NORM_RSHIFT, a double
_C_VALID_EPS = -2.0 * _RSHIFT * _RSHIFT  # C writes an entry only where 1 - nz^2 - ny^2 > this

_CHUNK = 1 << 20  # voxels per chunk in normal_codes: bounds float64 temporaries to ~8 MB


def encode(z, y, xbit):
    """Code of quantised components ``z, y`` (-31 ... 31) and ``xbit`` (0/1); works on arrays."""
    return CODE_OFFSET + (63 * np.asarray(z) + np.asarray(y)) * 2 + np.asarray(xbit)


def decode(code):
    """Inverse of :func:`encode` for codes 0 ... 7937: returns ``(z, y, xbit)`` int arrays."""
    c = np.asarray(code, dtype=np.int64) - CODE_OFFSET
    xbit = np.mod(c, 2)
    zy = (c - xbit) // 2  # = 63 z + y with y in -31 ... 31
    z = np.floor_divide(zy + 31, 63)
    y = zy - 63 * z
    return z, y, xbit


# --------------------------------------------------------------------------------------
# normal codes (host side)
# --------------------------------------------------------------------------------------


def normal_codes(grad, c_reference: bool = False) -> np.ndarray:
    """13-bit normal codes of gradient vectors.

    ``grad``: array (..., 3) of gradient components (x, y, z), any real dtype; the normal
    is ``-grad / |grad|`` with ``|grad|`` the length of the vectors given (halved or
    un-halved makes no difference except for the zero threshold :data:`ZERO_GRAD_SQ`; the
    classifier passes un-halved integer differences, as the C reference does).

    For ``|grad|^2 > 1e-5``: ``s = -31 / |grad|``; ``xbit = s g_x > 0``; ``y = q(s g_y)``,
    ``z = q(s g_z)`` with ``q`` = truncation towards zero (``c_reference=True``, computed
    in float64 like the C code's doubles) or round to nearest, ties to even
    (``np.rint``, float32).  Zero gradients get :data:`C_ZERO_NORMAL_CODE` or
    :data:`ZERO_NORMAL_CODE`.  Returns uint16 of shape ``grad.shape[:-1]``.
    """
    g = np.asarray(grad)
    if g.ndim < 1 or g.shape[-1] != 3:
        raise ValueError(f"normal_codes: grad must have shape (..., 3), got {g.shape}")
    if not (np.issubdtype(g.dtype, np.integer) or np.issubdtype(g.dtype, np.floating)):
        raise TypeError(f"normal_codes: grad must be integer or float, got {g.dtype}")
    flat = g.reshape(-1, 3)
    out = np.empty(flat.shape[0], dtype=np.uint16)
    work = np.float64 if c_reference else np.float32
    zero_code = C_ZERO_NORMAL_CODE if c_reference else ZERO_NORMAL_CODE
    for i0 in range(0, flat.shape[0], _CHUNK):
        part = flat[i0 : i0 + _CHUNK].astype(work)
        gx, gy, gz = part[:, 0], part[:, 1], part[:, 2]
        mag2 = gx * gx + gy * gy + gz * gz
        nonzero = mag2 > ZERO_GRAD_SQ
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.where(nonzero, -float(NORM_SHIFT) / np.sqrt(mag2), 0).astype(work)
        sy, sz = gy * s, gz * s
        if c_reference:
            qy, qz = np.trunc(sy), np.trunc(sz)  # C's (int) cast of a double
        else:
            qy, qz = np.rint(sy), np.rint(sz)
        xbit = (gx * s > 0).astype(np.int32)
        code = CODE_OFFSET + (63 * qz.astype(np.int32) + qy.astype(np.int32)) * 2 + xbit
        out[i0 : i0 + _CHUNK] = np.where(nonzero, code, zero_code)
    return out.reshape(g.shape[:-1])


# --------------------------------------------------------------------------------------
# decoding
# --------------------------------------------------------------------------------------


def _code_components_np(c_reference: bool):
    """NumPy float32 (n_x, n_y, n_z, sign, valid) per code 0 ... 8191 (constants).

    In the C reference mode the values are computed exactly as the C code does:
    ``n_z = (float)(z * (1/31.0))``, ``mag = (float)(1.0 - (float)(n_z n_z) - (float)(n_y n_y))``
    and ``n_x = (float)sqrt(mag)`` clamped at 0; an entry is written only where
    ``mag > -2/31^2``.
    """
    codes = np.arange(TABLE_SIZE)
    z, y, xbit = decode(np.minimum(codes, N_CODES - 1))
    nz = (z.astype(np.float64) * _RSHIFT).astype(np.float32)
    ny = (y.astype(np.float64) * _RSHIFT).astype(np.float32)
    mag = (1.0 - (nz * nz).astype(np.float64) - (ny * ny).astype(np.float64)).astype(np.float32)
    nx = np.sqrt(np.maximum(mag, np.float32(0))).astype(np.float32)
    sign = np.where(xbit == 1, np.float32(1), np.float32(-1))
    in_range = codes < N_CODES
    if c_reference:
        valid = in_range & (mag > _C_VALID_EPS) & (codes != C_ZERO_NORMAL_CODE)
    else:
        valid = in_range.copy()
    return nx, ny, nz, sign, valid


def code_normals(c_reference: bool = False):
    """The normal each code stands for.

    Returns ``(normals, valid)``: ``normals`` float32 (8192, 3) in volume (x, y, z) order,
    ``valid`` bool (8192,).  For each (z, y): ``n_z = z/31``, ``n_y = y/31``,
    ``n_x = sqrt(max(1 - n_z^2 - n_y^2, 0))``; code ``+1`` gets ``+n_x`` and ``+0`` gets ``-n_x``.

    ``c_reference=True``: the vector is *not* renormalised (as in the C reference; it is
    short by up to 1/31 where n_x = 0 applies); ``valid`` marks the entries the C code
    shades (``1 - n_z^2 - n_y^2 > -2/31^2``), excluding its zero-normal code.
    ``c_reference=False``: the vector is renormalised to unit length (so rounding's
    off-disc codes shade as the in-plane direction they approximate); all 7,938 codes are
    valid.  Codes 7938 ... 8191 are never valid and decode to 0.
    """
    nx, ny, nz, sign, valid = _code_components_np(c_reference)
    n = np.stack([sign * nx, ny, nz], axis=1).astype(np.float32)
    if not c_reference:
        length = np.sqrt(np.sum(n.astype(np.float64) ** 2, axis=1))
        n = (n / np.where(length > 0, length, 1.0)[:, None]).astype(np.float32)
    n[~valid] = 0
    return n, valid


# --------------------------------------------------------------------------------------
# shading table
# --------------------------------------------------------------------------------------


def _round_half_up(x):
    """``(int)(x + 0.5)`` for x >= 0 without the float32 rounding of ``x + 0.5``."""
    f = np.floor(x)
    return f + (x - f >= 0.5).astype(x.dtype)


def _shading_table_c_np(L, H, ambient, diffuse, specular, exponent):
    """The C reference's Pre_Shade in NumPy: float32 operations in the C code's order, its
    one double step (``pow``) in float64, NINT half up."""
    f32 = np.float32
    L = np.asarray(L, np.float32).reshape(3)
    H = np.asarray(H, np.float32).reshape(3)
    nx, ny, nz, sign, valid = _code_components_np(True)
    # dpartial1 +/- dpartial2 exactly as in the C code (each operation rounds to float32)
    d1 = nz * L[2] + ny * L[1]
    d2 = nx * L[0]
    s1 = nz * H[2] + ny * H[1]
    s2 = nx * H[0]
    nl = np.where(sign > 0, d1 + d2, d1 - d2)
    nh = np.where(sign > 0, s1 + s2, s1 - s2)
    dif_term = np.maximum(nl, f32(0))
    spec_base = np.maximum(nh, f32(0))
    spec_pow = np.power(spec_base.astype(np.float64), float(exponent)).astype(f32)  # (float)pow(double)
    colour = (f32(ambient) + dif_term * f32(diffuse)) + spec_pow * f32(specular)
    colour = _round_half_up(np.minimum(colour, f32(255)))
    # the C stores (int)ambient_color at its zero-normal code; other unwritten entries
    # are never indexed, ambient keeps them harmless
    return np.where(valid, colour, f32(int(ambient))).astype(f32)


def shading_table(
    light,
    halfway,
    c_reference: bool = False,
    ambient: float = 30.0,
    diffuse: float = 100.0,
    specular: float = 130.0,
    exponent=10,
):
    """Shade (0-255 scale) for every normal code, float32 (8192,).

    ``shade = min(ambient + diffuse max(n.L, 0) + specular max(n.H, 0)^exponent, 255)``
    with ``light`` L and ``halfway`` H unit 3-vectors in volume (x, y, z) space (from
    :func:`light_vectors` or :func:`light_vectors_c_reference`) and ``n`` from
    :func:`code_normals`.  Invalid codes, unused codes and the zero-normal code get
    ``ambient``.

    ``c_reference=True``: the dot products are formed as the C code does,
    ``(n_z L_z + n_y L_y) +/- n_x L_x`` in float32, the power as ``(float)pow(double)``,
    the sum in float32, and the clamped result rounded half up to an integer (still
    returned as float32).  ``c_reference=False``: unit normals, float result.
    """
    f32 = np.float32
    if c_reference:
        return _shading_table_c_np(light, halfway, ambient, diffuse, specular, exponent)
    L = np.asarray(light, dtype=np.float32).reshape(3)
    H = np.asarray(halfway, dtype=np.float32).reshape(3)
    n, valid = code_normals(c_reference=False)
    nl = n[:, 0] * L[0] + n[:, 1] * L[1] + n[:, 2] * L[2]
    nh = n[:, 0] * H[0] + n[:, 1] * H[1] + n[:, 2] * H[2]
    spec_pow = np.power(np.maximum(nh, f32(0)), f32(exponent))
    colour = (f32(ambient) + np.maximum(nl, f32(0)) * f32(diffuse)) + spec_pow * f32(specular)
    colour = np.minimum(colour, f32(255))
    return np.where(valid, colour, f32(ambient)).astype(np.float32)


# --------------------------------------------------------------------------------------
# light vectors
# --------------------------------------------------------------------------------------


def _normalize(v):
    return v / np.sqrt(np.sum(v * v))


def light_vectors(view_rotation, light_view=(0.5, 0.7, -1.0), eye_view=(0.0, 0.0, -1.0)):
    """Light and halfway vectors in volume space, rotation only (the correct renderer).

    ``view_rotation``: (3, 3) rotation, or a (4, 4) row-vector matrix whose upper-left
    3 x 3 block is used; rows are the image axes, ``p_volume = p_image @ R``, so a
    view-space direction ``d`` maps to ``d @ R``.  ``light_view`` and ``eye_view`` are
    directions in view space (towards the light, towards the eye).  Returns float32
    ``(L, H)``: ``L = normalize(normalize(light_view) @ R)``, ``E = normalize(eye_view @ R)``,
    ``H = normalize(L + E)``.
    """
    R = np.asarray(view_rotation, dtype=np.float32)[:3, :3]
    lv = _normalize(np.asarray(light_view, dtype=np.float32))
    ev = np.asarray(eye_view, dtype=np.float32)
    L = _normalize(lv @ R)
    E = _normalize(ev @ R)
    H = _normalize(L + E)
    return L.astype(np.float32), H.astype(np.float32)


def _c_normalize(v):
    """C's ``inv = 1.0/sqrt(x*x + y*y + z*z); v *= inv``: float32 sums and products, the
    square root and reciprocal in double, cast to float."""
    ss = (v[0] * v[0] + v[1] * v[1]) + v[2] * v[2]
    inv = np.float32(1.0 / np.sqrt(np.float64(ss)))
    return (v * inv).astype(np.float32)


def _c_transform_point(p, M):
    """C's Transform_Point: ``x*M[0][j] + y*M[1][j] + z*M[2][j] + M[3][j]`` in float32."""
    return np.array([((p[0] * M[0, j] + p[1] * M[1, j]) + p[2] * M[2, j]) + M[3, j] for j in range(3)], np.float32)


def _light_vectors_c_np(M4):
    M = np.asarray(M4, np.float32)
    L0 = _c_normalize(np.array([0.5, 0.7, -1.0], np.float32))
    E0 = np.array([0.0, 0.0, -1.0], np.float32)
    L = _c_normalize(_c_transform_point(L0, M))
    E = _c_normalize(_c_transform_point(E0, M))
    H = _c_normalize((L + E).astype(np.float32))
    return L, H


def light_vectors_c_reference(M4):
    """The C reference's light and halfway vectors (its quirk), float32 (3,) each.

    The C code treats the normalised light direction ``L0 = normalize(0.5, 0.7, -1)`` and
    the eye vector ``E0 = (0, 0, -1)`` as *points* (w = 1) and transforms them by the
    whole 4 x 4 row-vector view matrix ``M4`` (translation included), then normalises:
    ``L = normalize((L0, 1) @ M4)[:3]``, ``E = normalize((E0, 1) @ M4)[:3]``,
    ``H = normalize(L + E)``.  Note that L0 is normalised *before* the transform, as the
    C code's Init_Lighting does, which matters because the translation does not scale.
    Arithmetic follows the C code: float32 in its order, square roots in double.
    """
    if tuple(np.shape(M4)) != (4, 4):
        raise ValueError(f"light_vectors_c_reference: M4 must be 4 x 4, got {np.shape(M4)}")
    return _light_vectors_c_np(M4)
