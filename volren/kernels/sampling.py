"""Trilinear resampling: the corner cell of a sample, its 8 weights, the packed-voxel
gathers of a packet of samples, opacity and shade (x colour) per lane."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from types import ModuleType
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .types import Config, f32

if TYPE_CHECKING:  # (annotations only: march imports this module)
    from .types import March, Packet


# Trilinear corners (dz, dy, dx), in the order of corner_offsets and _weights.
CORNERS = tuple((dz, dy, dx) for dz in (0, 1) for dy in (0, 1) for dx in (0, 1))


def corner_offsets(mx: int, my: int) -> np.ndarray:
    """int32 (8,): each corner's offset from its cell's voxel in a flat (x fastest) volume."""
    return np.array([dz * mx * my + dy * mx + dx for dz, dy, dx in CORNERS], np.int32)


def corner_weights(fr: Sequence[jax.Array]) -> list[jax.Array]:
    """Trilinear weights of the 8 corners, in CORNERS order, for fractions (fx, fy, fz)."""
    wx = (1.0 - fr[0], fr[0])
    wy = (1.0 - fr[1], fr[1])
    wz = (1.0 - fr[2], fr[2])
    return [wz[dz] * wy[dy] * wx[dx] for dz, dy, dx in CORNERS]


def corner_cell(
    points: Sequence[Any], clamp_hi: Any, vol_shape: Sequence[int], xp: ModuleType = jnp
) -> tuple[list[Any], list[Any], list[Any]]:
    """Clamp sample points (per-axis arrays) and find their corner cell and fractions.

    Coordinates are clamped to ``[0, clamp_hi]``; the corner cell is ``min(floor, n - 2)``
    so a point on a far face interpolates exactly (fraction 1).  Returns the clamped
    points, the cell (per-axis int32) and the fractions.  (``xp=np``: the host replay's,
    :mod:`volren.replay`.)
    """
    pc = [xp.clip(points[ax], 0.0, clamp_hi[ax]) for ax in range(3)]
    i0 = [xp.minimum(xp.floor(pc[ax]).astype(xp.int32), vol_shape[ax] - 2) for ax in range(3)]
    fr = [pc[ax] - i0[ax].astype(pc[ax].dtype) for ax in range(3)]
    return pc, i0, fr


def trilinear(values: jax.Array, shape: tuple[int, int, int], points: jax.Array) -> jax.Array:
    """Trilinear interpolation of a flat (x fastest) float field at points (B, 3).

    The same clamp, corner and weight rules as the kernels (:func:`corner_cell`,
    :func:`corner_weights`), with the clamp at the box ``[0, n-1]``.
    """
    mx, my, mz = shape
    pts = [points[:, ax] for ax in range(3)]
    _, i0, fr = corner_cell(pts, [mx - 1.0, my - 1.0, mz - 1.0], shape)
    base = (i0[2] * my + i0[1]) * mx + i0[0]
    return _sum(w * values[base + int(off)] for w, off in zip(corner_weights(fr), corner_offsets(mx, my)))


def _sum(terms: Iterable[jax.Array]) -> jax.Array:
    """``0.0 + t0 + t1 + ...`` left to right, each term computed as it is added: the order
    these sums always had (from a float zero: -0.0 terms sum to +0.0)."""
    it = iter(terms)
    out = 0.0 + next(it)
    for t in it:
        out = out + t
    return out


_PAIR = lax.GatherDimensionNumbers(offset_dims=(1,), collapsed_slice_dims=(), start_index_map=(0,))


def _gather_pairs(values: jax.Array, index: jax.Array) -> jax.Array:
    """``(values[index], values[index + 1])`` as (N, 2): one gather of 2-element slices,
    about half the cost of two scalar gathers on XLA:CPU (one index computation)."""
    return lax.gather(values, index[:, None], _PAIR, slice_sizes=(2,), mode=lax.GatherScatterMode.PROMISE_IN_BOUNDS)


def resample(pk: Packet, m: March, cfg: Config) -> tuple[jax.Array, list[jax.Array]]:
    """Trilinear opacity and shade (x colour) of every lane, depth-cued and step-corrected.

    Returns ``(a_s, c_s)``: opacity (K, S) and ``channels`` colour arrays (K, S) on the
    0-255 scale (premultiplied by opacity), before compositing."""
    mx, my, _ = cfg.vol_shape
    a_acc: jax.Array | float = 0.0
    c_acc: list[jax.Array | float] = [0.0] * cfg.channels
    shape = pk.base.shape
    base = pk.base.reshape(-1)
    weights = corner_weights(pk.fr)
    offsets = corner_offsets(mx, my)
    if cfg.mip:  # the data value, trilinear, 0-255 scale (no shading, no opacity)
        pairs = (_gather_pairs(m.values, base + int(offsets[n])) for n in range(0, 8, 2))
        value = _sum(
            weights[n + x] * pair[:, x].reshape(shape).astype(f32)
            for n, pair in zip(range(0, 8, 2), pairs)
            for x in range(2)
        )
        return jnp.ones_like(value), [value] * cfg.channels
    for n in range(0, 8, 2):  # corners n and n + 1 differ only in x: one gather of 2 voxels
        pair = _gather_pairs(m.packed, base + int(offsets[n]))
        for x in range(2):
            v = pair[:, x].reshape(shape)
            wa = weights[n + x] * (v & 255).astype(f32)
            a_acc = a_acc + wa
            ws = wa * m.table.at[(v >> 8) & 8191].get(mode="promise_in_bounds")
            if cfg.coloured:
                ci = (v >> 21) & 255
                for ch in range(3):
                    c_acc[ch] = c_acc[ch] + ws * m.colour_rows[ch][ci]
            else:
                c_acc[0] = c_acc[0] + ws
    a_s = jnp.minimum(a_acc / 255.0, m.a_max)
    cue_f = (1.0 - m.cue_k * pk.kf) / 255.0
    c_s = [c * cue_f for c in c_acc]

    def corrected(a: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Opacity for a step other than 1 voxel, and the colour factor."""
        # -expm1(step log1p(-a)), not 1 - (1 - a)^step: that cancels to an absolute error of an
        # ulp of 1 (2^-24), large against the tiny opacities of small steps
        a_corr = -jnp.expm1(m.step * jnp.log1p(-jnp.clip(a, 0.0, 1.0)))
        return a_corr, jnp.where(a > 0, a_corr / jnp.where(a > 0, a, 1.0), 0.0)

    # a branch on the traced step, so the power is not paid at the default 1 voxel
    a_s, scale = lax.cond(m.unit_step, lambda a: (a, jnp.ones_like(a)), corrected, a_s)
    return a_s, [c * scale for c in c_s]
