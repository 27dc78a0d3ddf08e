"""Matrix products whose results must be exact (counts, ranks) or decide against small margins,
and the kernel's float32 arithmetic as NumPy reproduces it on the host.

JAX's default matmul precision lets recent NVIDIA GPUs (Ampere and later) compute float32
products in TF32: operands rounded to a 10-bit mantissa.  A running count of 8,192 or more
elements then holds partial sums (up to 4,096) that TF32 cannot represent, and the ranks
come out wrong.  Every such product goes through :func:`exact_matmul`, which asks for
``Precision.HIGHEST`` (true float32 on every backend); XLA:CPU computes float32 products
the same way at any precision, so the CPU results are bit-identical.

The host replay of the march (:mod:`volren.replay`) runs the kernel's geometry in NumPy
float32 with the kernel's own code (``xp=np``), where XLA:CPU contracts ``c + a * b``
into one fused multiply-add and a product with a vector into a chain of them: :func:`fma`
(:func:`madd` in the argument order of the geometry's ``madd`` hooks) and
``exact_matmul(..., xp=np)`` give those roundings in NumPy; :func:`as_int32` its
saturating conversion to int32.
"""

from __future__ import annotations

from types import ModuleType
from typing import Any

import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.typing import ArrayLike

HIGHEST = lax.Precision.HIGHEST


def exact_matmul(a: ArrayLike, b: ArrayLike, xp: ModuleType = jnp) -> Any:
    """``a @ b`` (``jnp.matmul`` semantics) at float32 precision on every backend (no TF32).

    ``xp=np`` (``b`` a vector): the product as XLA:CPU computes it, a chain of fused
    multiply-adds over the last axis, ``a[..., 0] * b[0]`` first."""
    if xp is np:
        a, b = np.asarray(a), np.asarray(b)
        if b.ndim != 1 or a.shape[-1] != b.shape[0]:
            raise ValueError(f"exact_matmul(xp=np) takes a vector on the right, got {a.shape} @ {b.shape}")
        acc = a[..., 0] * b[0]
        for t in range(1, b.shape[0]):
            acc = fma(a[..., t], b[t], acc)
        return acc
    return jnp.matmul(a, b, precision=HIGHEST)


def fma(a: ArrayLike, b: ArrayLike, c: ArrayLike) -> np.ndarray:
    """NumPy float32 ``a * b + c`` with one rounding (XLA:CPU's fused multiply-add).

    The product of two float32 is exact in float64, so only the sum rounds twice (to
    float64, then float32); that differs from one rounding only on exact float32 ties
    of the float64 sum, which a test of the kernel's counters would show.
    """
    return (np.asarray(a, np.float64) * np.asarray(b, np.float64) + np.asarray(c, np.float64)).astype(np.float32)


def madd(c: ArrayLike, a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """``c + a * b`` with one rounding: :func:`fma` in the order of the ``madd`` hooks of
    :func:`volren.rays.pixel_rays` and :func:`volren.kernels.march.sample_positions`."""
    return fma(a, b, c)


def as_int32(x: Any, xp: ModuleType = jnp) -> Any:
    """Float to int32 as XLA converts: out-of-range values saturate (``+inf``: the largest
    int32), NaN gives 0.  (NumPy's own cast of such values is undefined.)"""
    if xp is np:
        x = np.asarray(x, np.float64)
        return np.where(np.isnan(x), 0, np.clip(x, -(2.0**31), 2.0**31 - 1)).astype(np.int32)
    return x.astype(jnp.int32)
