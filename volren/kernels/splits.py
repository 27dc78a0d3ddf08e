"""The adaptive kernel's split decisions: a round decides the regions whose corners are known.

:func:`decide` is one round (the colour rule of :class:`volren.kernels.SplitRule` over each
ready region's four corner rays, levels from the top); :func:`gather_list` lists the
children's new corners in order; :func:`want_points` and :func:`list_size` size those lists.
:mod:`volren.kernels.adaptive` runs the rounds between iterations of its ray pool.
"""

from __future__ import annotations

from collections.abc import Iterable
from functools import reduce as functools_reduce

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .bands import Bands
from .layout import prefix_count
from .march import fence
from .types import ROW_EARLY, SETUP_CHUNK, Config, SplitRule, f32, pool_size

# What a round reads of this device's band layout: per level but the last, (regions, corners,
# mid_v, mid_h, centre), then the child corner points of every level (:func:`want_points`).
LayoutArrays = tuple[list[tuple[jax.Array, ...]], tuple[jax.Array, ...]]


def chunk_size(m: int) -> int:
    """Rays set up per step for a list of ``m``: :data:`volren.kernels.types.SETUP_CHUNK`, or
    ``m`` rounded up to the pool quantum if shorter."""
    return min(SETUP_CHUNK, pool_size(m))


def gather_list(groups: Iterable[tuple[jax.Array, jax.Array]], size: int, fill: int) -> tuple[jax.Array, jax.Array]:
    """The flagged points of ``groups`` (pairs of (flags bool (G,), points int32 (G,))),
    in order, in one list of ``size`` (a multiple of the set-up chunk): ``(list, n)``.
    (Each group is scattered into the list at its own offset: concatenating the groups'
    flags first cost XLA:CPU more than the whole round.)"""
    out = jnp.full(size, fill, jnp.int32)
    n = jnp.int32(0)
    for flags, points in groups:
        rank = prefix_count(flags) - 1
        out = out.at[jnp.where(flags, n + rank, size)].set(points, mode="drop")
        n = n + rank[-1] + 1
    return out, n


def _quads(a: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """The four corners of each cell of a grid (..., R + 1, C + 1) -> 4 x (..., R, C)."""
    return a[..., :-1, :-1], a[..., :-1, 1:], a[..., 1:, :-1], a[..., 1:, 1:]


def _or_pairs(s: jax.Array, axis: int) -> jax.Array:
    """Entry ``i`` of the result: ``s[i - 1] | s[i]`` along ``axis`` (out-of-range: False);
    one longer than ``s`` along it (the edges shared by neighbouring regions)."""
    pad = [(0, 0)] * s.ndim
    pad[axis] = (1, 1)
    p = jnp.pad(s, pad)
    n = p.shape[axis]
    return lax.slice_in_dim(p, 0, n - 1, axis=axis) | lax.slice_in_dim(p, 1, n, axis=axis)


def examined(split_above: jax.Array, regions: jax.Array) -> jax.Array:
    """A level's examined regions: those whose parent (one level up) split, inside the image."""
    ry, rx = regions.shape[-2:]
    return jnp.repeat(jnp.repeat(split_above, 2, axis=-2), 2, axis=-1)[..., :ry, :rx] & regions


def _spread(v: jax.Array, valid: jax.Array, round8: jax.Array) -> jax.Array:
    """One channel's range (max - min) over the corners of each region (``valid``: the
    corners inside the image; ``round8``: of the 8-bit values)."""
    v = jnp.where(round8, jnp.floor(v + 0.5), v)
    hi = functools_reduce(jnp.maximum, _quads(jnp.where(valid, v, -jnp.inf)))
    lo = functools_reduce(jnp.minimum, _quads(jnp.where(valid, v, jnp.inf)))
    return hi - lo


def decide(
    out: jax.Array,
    regions_state: tuple[tuple[jax.Array, ...], tuple[jax.Array, ...]],
    rounds: jax.Array,
    rule: SplitRule,
    layout: LayoutArrays,
    cfg: Config,
) -> tuple[tuple[jax.Array, ...], tuple[jax.Array, ...], jax.Array, jax.Array]:
    """One round of split decisions: every examined, undecided region whose corner rays have
    all finished is decided, and the corners of the children of those that split, not
    queued yet, are listed.  Levels are visited from the top, so children whose corners
    are all known already are decided in the same round.  Returns ``(decided, split, idx,
    n)``: the new region states and the new corners, local pixels ``idx[:n]``.
    ``regions_state``: ``(decided, split)`` per level but the last (the queue's
    :class:`volren.kernels.adaptive.Work`); ``rounds``: the rounds run before (< 0: none).

    A corner is new when a region beside it splits in this round and none split before
    (the edge midpoints are shared by two regions): no look-up of the queued pixels.  It
    writes none of the frame's large arrays."""
    n_local = out.shape[0]
    col = lambda c: out[:, c]  # noqa: E731
    thr = jnp.asarray(rule.threshold, f32)
    ge = jnp.asarray(rule.ge, bool)
    round8 = jnp.asarray(rule.round8, bool)
    decided, split = list(regions_state[0]), list(regions_state[1])
    want: list[tuple[jax.Array, jax.Array]] = []
    levels, _ = layout
    # XLA:CPU fuses a producer into each of its consumers and recomputes it there: every
    # array read by several (the corner values, the decisions) is materialised first, or
    # the neighbour look-ups below recompute the gathers per element (a round took ~2 ms)
    known = rounds >= 0
    for lv, (regions, corners, mid_v, mid_h, centre) in enumerate(levels):
        valid = corners < n_local
        get = lambda a, corners=corners: a.at[corners].get(mode="fill", fill_value=0.0)  # noqa: E731
        vals = [get(col(c)) for c in range(cfg.channels)]
        finished, vals = fence((get(col(ROW_EARLY)) >= 0, vals), known)  # (outside the image: finished)
        pending = regions if lv == 0 else examined(split[lv - 1], regions)
        ready = pending & ~decided[lv] & functools_reduce(jnp.logical_and, _quads(finished))
        # the largest over channels, element-wise (no reduction over a last axis)
        diff = functools_reduce(jnp.maximum, (_spread(v, valid, round8) for v in vals))
        new = ready & ((thr <= 0) | jnp.where(ge, diff >= thr, diff > thr))
        ready, new = fence((ready, new), known)
        old = split[lv]
        decided[lv] = decided[lv] | ready
        split[lv] = old | new
        for pts, w in (
            (mid_v, _or_pairs(new, 2) & ~_or_pairs(old, 2)),
            (mid_h, _or_pairs(new, 1) & ~_or_pairs(old, 1)),
            (centre, new),
        ):
            want.append((fence((w & (pts < n_local)).reshape(-1), known), pts.reshape(-1)))
    idx, n = gather_list(want, list_size(sum(p.shape[0] for _, p in want)), n_local)
    return tuple(decided), tuple(split), idx, n


def list_size(m: int) -> int:
    """Entries of a list of up to ``m`` points: whole set-up chunks."""
    ch = chunk_size(m)
    return -(-m // ch) * ch


def want_points(bd: Bands) -> list[np.ndarray]:
    """Every child corner point of every level that splits, in groups (per level: the
    vertical edges' midpoints, the horizontal edges', the centres), each int32 (n_dev, .)
    in the order :func:`decide` counts them (``n_local`` outside the image)."""
    return [getattr(lv, k).reshape(bd.n_dev, -1) for lv in bd.levels[:-1] for k in ("mid_v", "mid_h", "centre")]
