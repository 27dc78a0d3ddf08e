"""The default mode's box clip on the device, in float64: :func:`box_samples`.

:func:`volren.rays.box_samples` decides each ray's first and last sample inside the box
in float64 on the host (the float32 clip of the kernels can be one sample off on rays
nearly parallel to a face); over every pixel of a 424^2 frame that took 3-7 ms of NumPy a
frame.  Here the same float64 operations, in the same order, run as one small jitted
call with 64-bit types enabled for it alone (``jax.enable_x64``): the host computes only
the per-column and per-row terms of each ray's start (``w + h`` values an axis, with
NumPy's own roundings), the device the rest per pixel: one add, then subtractions,
divisions, maxima and minima, a product, ``ceil``/``floor``: no multiply feeding an add,
so no fused multiply-add can change a bit (tested against the NumPy function).  Its
result stays on the devices the frame runs on, as ``View.k_box``: no per-frame copy of
2 x P int32 from the host either.

Orthographic cameras on the device; a perspective camera's box stays on the host (its
ray directions take a norm, whose multiply-adds XLA may fuse).  Static: the image size
(one compilation per image shape, like the frame's kernel); the camera is traced.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from ..camera import PARALLEL_EPS, Camera
from . import executables
from .placement import replicated, spans_processes

# The box's rows are padded to a multiple of this many pixels (see box_inputs).
ROW_QUANTUM = 8


def row_stride(width: int) -> int:
    """Entries per image row of ``View.k_box``: ``width`` rounded up to :data:`ROW_QUANTUM`
    (pixel ``(i, j)`` at ``j * row_stride(width) + i``)."""
    return -(-int(width) // ROW_QUANTUM) * ROW_QUANTUM


def box_inputs(cam: Camera) -> tuple:
    """The traced float64 inputs of :func:`box_samples` for an orthographic camera:
    ``cols`` (3, W) ``origin + i * u`` per axis (W = :func:`row_stride`), ``rows`` (3, h)
    ``j * v``, and per axis
    ``span`` (3,) the ray's extent ``w * step * kmax``, ``enter`` and ``leave`` (3,) the
    box face a ray crosses first and last, ``hi`` (3,), ``parallel`` bool (3,); ``kmax``
    () float64.  (NumPy, as :func:`volren.rays.box_samples` computes them.)"""
    p = cam.params()
    fi, fj = np.arange(cam.width, dtype=np.float64), np.arange(cam.height, dtype=np.float64)
    cols = np.stack([p["origin"][a] + fi * p["u"][a] for a in range(3)])
    # rows of ROW_QUANTUM pixels: XLA:CPU vectorises the loop over a row only then (an odd
    # width took twice the time); the padding columns repeat the last one and are never read
    cols = np.pad(cols, ((0, 0), (0, row_stride(cam.width) - cam.width)), mode="edge")
    rows = np.stack([fj * p["v"][a] for a in range(3)])
    kmaxf = np.float64(p["kmax"])
    scale = p["step"] * kmaxf
    span = np.array([p["w"][a] * scale for a in range(3)], np.float64)
    hi = np.array([cam.volume_shape[a] - 1 for a in range(3)], np.float64)
    enter = np.where(span > 0, 0.0, hi)
    leave = np.where(span > 0, hi, 0.0)
    return cols, rows, span, enter, leave, hi, np.abs(span) < PARALLEL_EPS, kmaxf


def _clip(
    cols: jax.Array,
    rows: jax.Array,
    span: jax.Array,
    enter: jax.Array,
    leave: jax.Array,
    hi: jax.Array,
    parallel: jax.Array,
    kmaxf: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """``(k0, k1)`` int32 (h * W,) each: :func:`volren.rays.box_samples`' arithmetic per
    pixel (``W`` columns a row, :func:`row_stride`), except that a ray that misses has
    ``k1 = -1`` and any ``k0`` (the kernels read ``k0`` only where ``k1 >= 0``: a ray that
    does not miss has ``0 <= t0 <= t1``, so ``k1 >= 0``).  That keeps each result one
    vectorised loop over the pixels: ``k0`` needs only the entering divisions, ``k1`` the
    leaving ones and the miss test (every division), and neither waits for the other's
    divisions to be stored (XLA:CPU stored all six when both results used them, and
    computed each twice for a stacked result: 1.3-9 times slower)."""
    h, w = rows.shape[1], cols.shape[1]
    t0 = jnp.zeros((h, w), jnp.float64)
    t0_own = t0  # k0's own copy of the entering side (see below)
    t1 = jnp.ones((h, w), jnp.float64)
    drop = jnp.zeros((h, w), bool)
    for a in range(3):
        start = cols[a][None, :] + rows[a][:, None]
        # the same sum with its operands swapped (IEEE addition commutes: the same bits),
        # so that XLA does not share one stored array of divisions between k0 and k1
        start_own = rows[a][:, None] + cols[a][None, :]
        safe = jnp.where(parallel[a], 1.0, span[a])  # (a parallel axis bounds nothing)
        t0 = jnp.where(parallel[a], t0, jnp.maximum(t0, (enter[a] - start) / safe))
        t0_own = jnp.where(parallel[a], t0_own, jnp.maximum(t0_own, (enter[a] - start_own) / safe))
        t1 = jnp.where(parallel[a], t1, jnp.minimum(t1, (leave[a] - start) / safe))
        drop = drop | (parallel[a] & ((start < 0) | (start > hi[a])))
    # (a cast out of int32's range happens only on a ray that misses: t0 > 1 or t1 < 0)
    k0 = jnp.ceil(kmaxf * t0_own).astype(jnp.int32)
    k1 = jnp.where(drop | (t0 > t1), -1, jnp.floor(kmaxf * t1).astype(jnp.int32))
    return k0.reshape(-1), k1.reshape(-1)


@lru_cache(maxsize=8)
def _compiled(devs: tuple[jax.Device, ...]) -> Callable[..., tuple[jax.Array, jax.Array]]:
    """The jitted clip for ``devs``: on the first, then copied to the others when several
    (two CPU devices computing it each took 1.3-1.5 times as long as one and the copy;
    rows split between them and gathered, 1.5-2 times).  Devices of several processes
    each compute it (no array moves between processes)."""
    if spans_processes(devs):
        return jax.jit(_clip, out_shardings=(replicated(devs),) * 2)
    one = jax.sharding.SingleDeviceSharding(devs[0])
    jitted = jax.jit(_clip, out_shardings=(one, one))
    name = f"box-clip-on-{devs[0].id}"

    # (its executable kept whole: a new process does not trace it)
    def clip(*args: ArrayLike) -> tuple[jax.Array, jax.Array]:
        return executables.run(name, jitted, args)

    if len(devs) == 1:
        return clip
    return lambda *args: jax.device_put(clip(*args), replicated(devs))


def box_samples(cam: Camera, devs: Iterable[jax.Device]) -> tuple[jax.Array, jax.Array]:
    """``View.k_box`` of the default mode: ``(k0, k1)`` int32 (height * W,) each on
    ``devs`` (replicated; pixel ``(i, j)`` at ``j * W + i``, W = :func:`row_stride`), the
    first and last sample of each pixel's ray inside the box as
    :func:`volren.rays.box_samples` decides them (``k1 = -1``: the ray misses, ``k0``
    is then any value).  Orthographic cameras on the device; perspective ones on the
    host, then put there."""
    devs = tuple(devs)
    if cam.perspective:
        from ..rays import box_samples as host_box

        k: np.ndarray = host_box(cam).reshape(2, cam.height, cam.width)  # (then padded, flat)
        k = np.pad(k, ((0, 0), (0, 0), (0, row_stride(cam.width) - cam.width))).reshape(2, -1)
        return tuple(jax.device_put(k[i], replicated(devs)) for i in range(2))
    args = box_inputs(cam)
    with jax.enable_x64(True):
        return _compiled(devs)(*args)
