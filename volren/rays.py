"""A camera's rays: their set-up and their clip to the volume box, over an array module.

Written once for NumPy and jax.numpy (``xp``): float64 NumPy is the reference
(:func:`ray_setup`, :mod:`volren.reference`), jax.numpy inside jit the kernel's own
set-up (:func:`pixel_ray_axes`, :mod:`volren.kernels.march`), float32 NumPy with fused
multiply-adds the host replay's (:mod:`volren.replay`).  :func:`box_samples` is the
default mode's per-frame box clip in float64.  Sample ``k`` of a ray lies at
``start + k * step * dir`` (:mod:`volren.camera`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .camera import PARALLEL_EPS

if TYPE_CHECKING:
    from .camera import Camera


def ray_setup(cam: Camera, xp=np, dtype=None):
    """Per-pixel rays and sample ranges, for every pixel in scan-line order.

    Returns ``start (P, 3)``, ``dir (P, 3)`` unit, ``k0 (P,)``, ``k1 (P,)`` (int32, the
    first and last sample index inside the box ``[0, n-1]^3``; ``k0 > k1`` means the ray
    misses) with P = width * height.  See :func:`pixel_rays`.
    """
    j, i = np.divmod(np.arange(cam.n_pixels), cam.width)
    return pixel_rays(cam.params(), i, j, cam.volume_shape, xp, dtype or xp.float64)


def box_samples(cam: Camera) -> np.ndarray:
    """int32 (2, P): the first and last sample index inside the box of every pixel's ray
    (scan-line order), decided in float64 from the float64 camera, as the reference
    (:func:`ray_setup`) decides it.  The kernel's own float32 clipping can be off by one
    sample on rays nearly parallel to a face (direction (1e-4, 0, 1): a sample a hair
    outside the box, clamped onto its face, added opacity); the default mode uses these."""
    # ray_setup's float64 arithmetic, operation for operation (so the same k0, k1: tested),
    # on rows + columns broadcast to (h, w); for orthographic rays (one direction) the slab's
    # entry and exit are chosen by the direction's sign: it runs every frame, and the
    # (P, 3) temporaries of the general code took ~7x the time
    p = cam.params()
    h, w = cam.height, cam.width
    fi, fj = np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64)[:, None]
    if cam.perspective:
        start, d = _ray_line_axes(p, fi, fj, np, np.float64)
        k0, k1 = _clip_axes(start, d, np.float64(p["step"]), p["kmax"], cam.volume_shape, np)
        return np.stack([k0.reshape(-1), k1.reshape(-1)]).astype(np.int32)
    start = [(p["origin"][a] + fi * p["u"][a]) + fj * p["v"][a] for a in range(3)]  # (h, w) each
    kmaxf = np.float64(p["kmax"])
    scale = p["step"] * kmaxf
    t0 = np.zeros((h, w))
    t1 = np.ones((h, w))
    drop = np.zeros((h, w), bool)
    for a in range(3):
        hi = np.float64(cam.volume_shape[a] - 1)
        span = p["w"][a] * scale
        if abs(span) < PARALLEL_EPS:  # the slab bounds nothing; rays outside it miss
            drop |= (start[a] < 0) | (start[a] > hi)
            continue
        enter, leave = (0.0, hi) if span > 0 else (hi, 0.0)
        np.maximum(t0, (enter - start[a]) / span, out=t0)
        np.minimum(t1, (leave - start[a]) / span, out=t1)
    k0 = np.ceil(kmaxf * t0).astype(np.int32).reshape(-1)
    k1 = np.floor(kmaxf * t1).astype(np.int32).reshape(-1)
    dropped = (drop | (t0 > t1)).reshape(-1)
    return np.stack([np.where(dropped, 0, k0), np.where(dropped, -1, k1)]).astype(np.int32)


def pixel_rays(p: dict, i, j, volume_shape, xp=np, dtype=None, madd=None):
    """Rays of pixels ``(i, j)`` (column, row arrays) for camera params ``p``.

    Works with NumPy (float64: the reference) and with jax.numpy inside jit (float32,
    ``p`` traced).  The sample range is the C reference's clipping: the ray's parametric
    interval over samples ``0 ... kmax`` is cut to the box per axis, an axis whose extent
    along the whole ray is below 1e-5 is skipped (or the ray dropped when its start lies
    outside that slab), samples run from ceil of the entry to floor of the exit.
    Returns ``start (P, 3)``, ``d (P, 3)``, ``k0 (P,)``, ``k1 (P,)``.

    ``madd(c, a, b)``: how ``c + a * b`` is computed (default: as written).  The kernel's
    rays in NumPy float32 pass :func:`volren.kernels.exact.fma`'s one rounding, the fused
    multiply-add XLA:CPU contracts each such sum into (the host replay, :mod:`volren.replay`).
    """
    start, d, k0, k1 = pixel_ray_axes(p, i, j, volume_shape, xp, dtype, madd)
    return xp.stack(start, axis=1), xp.stack(d, axis=1), k0, k1


def pixel_ray_axes(p: dict, i, j, volume_shape, xp=np, dtype=None, madd=None):
    """:func:`pixel_rays` axis by axis: ``start`` and ``d`` as 3-tuples of (P,) arrays.

    (The kernel's form: per-axis arrays fuse into a few element-wise loops under XLA, where
    (P, 3) arrays and reductions over their last axis cost several times more.)"""
    start, d = _ray_line_axes(p, i, j, xp, dtype, madd)
    k0, k1 = _clip_axes(start, d, xp.asarray(p["step"], start[0].dtype), p["kmax"], volume_shape, xp)
    return start, d, k0, k1


def plain_madd(c, a, b):
    """``c + a * b`` as written (jax.numpy: XLA:CPU contracts it into a fused multiply-add;
    NumPy float64: the reference)."""
    return c + a * b


def _ray_line_axes(p: dict, i, j, xp=np, dtype=None, madd=None):
    dtype = dtype or xp.float64
    madd = madd or plain_madd
    origin, u, v, w, eye = (xp.asarray(p[k], dtype) for k in ("origin", "u", "v", "w", "eye"))
    fi, fj = xp.asarray(i, dtype), xp.asarray(j, dtype)
    # (each operand in the order of the sum as written: so the kernel traces it as before)
    start = tuple(madd(madd(origin[a], fi, u[a]), fj, v[a]) for a in range(3))  # origin + i u + j v
    toward = tuple(start[a] - eye[a] for a in range(3))
    norm = xp.sqrt(madd(madd(toward[0] * toward[0], toward[1], toward[1]), toward[2], toward[2]))
    persp = xp.asarray(p["persp"], dtype) > 0
    safe = xp.where(norm > 0, norm, 1)
    d = tuple(xp.where(persp, toward[a] / safe, w[a]) for a in range(3))
    return start, d


def clip_to_box(start, d, step, kmax, volume_shape, xp=np):
    """First and last integer sample index of each ray inside ``[0, n-1]^3`` (see pixel_rays).

    ``start``, ``d``: (P, 3) arrays."""
    return _clip_axes(
        tuple(start[:, a] for a in range(3)), tuple(d[:, a] for a in range(3)), step, kmax, volume_shape, xp
    )


def _clip_axes(start, d, step, kmax, volume_shape, xp=np):
    """:func:`clip_to_box` on per-axis arrays (3-tuples of (P,) arrays)."""
    dt = start[0].dtype
    kmaxf = xp.asarray(kmax, dt)
    t0, t1, drop = xp.asarray(0.0, dt), xp.asarray(1.0, dt), False
    for a in range(3):
        hi = xp.asarray(volume_shape[a] - 1, dt)
        span = d[a] * (step * kmaxf)  # extent of the whole ray along the axis
        parallel = xp.abs(span) < PARALLEL_EPS
        safe = xp.where(parallel, 1.0, span)
        ta = (0 - start[a]) / safe
        tb = (hi - start[a]) / safe
        t0 = xp.maximum(t0, xp.where(parallel, -xp.inf, xp.minimum(ta, tb)))
        t1 = xp.minimum(t1, xp.where(parallel, xp.inf, xp.maximum(ta, tb)))
        drop = drop | (parallel & ((start[a] < 0) | (start[a] > hi)))
    k0 = xp.ceil(kmaxf * t0).astype(xp.int32)
    k1 = xp.floor(kmaxf * t1).astype(xp.int32)
    drop = drop | (t0 > t1)
    return xp.where(drop, 0, k0), xp.where(drop, -1, k1)
