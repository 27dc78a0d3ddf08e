"""The C program's pyramid walk, counted from a frame's access trace: the compute cost model's
octree units (:mod:`dashsim.costs`).

``Trace_Ray`` (SPLASH volrend, raytrace.c) walks the binary pyramid from level
``pyr_highest_level`` (5) down to ``pyr_lowest_level`` (2), one iteration of its
``while (1)`` loop per pyramid bit it reads; inside an occupied level-2 box it reads the
level-0 bit of every sample position, and interpolates the positions whose bit is set.
volren's access trace (:mod:`volren.access_trace`) lists exactly those reads, ray by ray,
in the program's order, so the loop iterations can be counted from it (the kernel's own
``cells_visited`` / ``cells_skipped`` count its descents from the root at every leap, a
different walk, and are not used here):

``descents``
    pyramid reads at a level above the lowest whose next read (same ray) is one level
    lower: the bit was set, so the loop stays at the position and drops a level
    (``level--; continue``);
``box_steps``
    every other read at levels 2-5: the loop computes the box's far boundary on three axes
    (``jump[]``, ``min_jump``) and either steps to the next box (``next_box``: the next
    voxel, its integer coordinates, the pop-up test) or, in an occupied level-2 box, sets
    up the span of sample positions first;
``positions``
    level-0 reads: one iteration of the span loop (the position's integer coordinates, the
    level-0 bit, the step to the next position); ``samples`` (the kernel's counter) are
    the positions among them that are interpolated.

Counts are per ray (:func:`ray_walk`, in the trace's ray order), per tile of a frame
(:func:`tile_walk`) and per pixel (:func:`pixel_walk`, for an adaptive frame's rays).  A
frame without an access trace, or whose layout does not give the pyramid's levels, has
no walk counts (zeros): the walk's cost is then not charged.
"""

from __future__ import annotations

import numpy as np

WALK_UNITS = ("descents", "box_steps", "positions")
PYR_LOWEST_LEVEL = 2  # option.c: pyr_lowest_level


def _zeros(n: int) -> dict[str, np.ndarray]:
    return {k: np.zeros(n, np.int64) for k in WALK_UNITS}


def ray_walk(trace) -> dict[str, np.ndarray]:
    """Per ray of ``trace`` (:class:`dashsim.accesses.AccessTrace`), int64 (R,) counts of
    each of :data:`WALK_UNITS` (see the module docstring); cached on the trace."""
    cache = getattr(trace, "_cache", None)
    if cache is not None and "walk" in cache:
        return cache["walk"]
    R = trace.rays
    lay = trace.layout
    if lay.octree_levels is None or "octree" not in lay.names:
        got = _zeros(R)
    else:
        lo, hi = lay.span("octree")
        a = np.asarray(trace.addresses, np.int64)
        level_base = lo + np.asarray(lay.octree_levels, np.int64)
        octree = (a >= lo) & (a < hi)
        lev = np.where(octree, np.searchsorted(level_base, a, side="right") - 1, -1)
        off = np.asarray(trace.offsets, np.int64)
        ray = np.repeat(np.arange(R, dtype=np.int64), (off[1:] - off[:-1]).astype(np.int64))
        nxt = np.empty_like(lev)
        nxt[:-1], nxt[-1:] = lev[1:], -1
        same = np.empty(len(ray), bool)
        same[:-1], same[-1:] = ray[1:] == ray[:-1], False
        box = lev >= PYR_LOWEST_LEVEL
        down = box & (lev > PYR_LOWEST_LEVEL) & same & (nxt == lev - 1)
        got = {
            "descents": np.bincount(ray[down], minlength=R),
            "box_steps": np.bincount(ray[box & ~down], minlength=R),
            "positions": np.bincount(ray[lev == 0], minlength=R),
        }
        got = {k: v.astype(np.int64) for k, v in got.items()}
    if cache is not None:
        cache["walk"] = got
    return got


def tile_walk(work) -> dict[str, np.ndarray]:
    """Per tile of ``work`` (a :class:`dashsim.work.FrameWork`), (tiles_y, tiles_x) int64
    sums of its rays' walk counts (zeros without a trace)."""
    ty, tx = work.grid
    trace = getattr(work, "accesses", None)
    if trace is None:
        return {k: np.zeros((ty, tx), np.int64) for k in WALK_UNITS}
    cache = getattr(trace, "_cache", None)
    key = ("tile_walk", work.tile, ty, tx)
    if cache is not None and key in cache:
        return cache[key]
    per_ray = ray_walk(trace)
    pix = np.asarray(trace.pixel, np.int64)
    y, x = pix // trace.width, pix % trace.width
    t = (y // work.tile) * tx + x // work.tile
    got = {k: np.bincount(t, weights=v, minlength=ty * tx).astype(np.int64).reshape(ty, tx) for k, v in per_ray.items()}
    if cache is not None:
        cache[key] = got
    return got


def pixel_walk(trace, height: int, width: int) -> dict[str, np.ndarray]:
    """Per pixel, (height, width) int64 walk counts of the ray traced there (zeros elsewhere,
    and everywhere without a trace); a pixel traced by several of the trace's rays sums them."""
    if trace is None:
        return {k: np.zeros((height, width), np.int64) for k in WALK_UNITS}
    per_ray = ray_walk(trace)
    pix = np.asarray(trace.pixel, np.int64)
    return {
        k: np.bincount(pix, weights=v, minlength=height * width).astype(np.int64).reshape(height, width)
        for k, v in per_ray.items()
    }


def totals(work) -> dict[str, int]:
    """The frame's walk counts summed (``work``: a FrameWork, or anything with ``accesses``)."""
    trace = getattr(work, "accesses", None)
    if trace is None:
        return {k: 0 for k in WALK_UNITS}
    return {k: int(v.sum()) for k, v in ray_walk(trace).items()}
