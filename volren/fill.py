"""The fill of an adaptive frame: untraced pixels by recursive midpoint interpolation.

For a region of side ``b`` at ``(x, y)``, each untraced point ``(x + j, y + i)``, ``i, j`` in
``{0, b/2, b}``, gets the bilinear blend of the region's 4 corner values, then each half-size
region is filled the same way from the values just written; a corner past the image edge is
replaced by the region's own first row or column.  On an unsplit region this is exactly
bilinear interpolation of its 4 corners.  The C reference's values are 8-bit and its blends
truncated to integers (``truncate``; docs/c-reference.md, "Adaptive sampling").
"""

from __future__ import annotations

import numpy as np


def region_corners(xy: np.ndarray, b: int, width: int, height: int):
    """(R, 4) corner pixel indices of regions at xy (R, 2) of side b; -1 outside the image."""
    x, y = xy[:, 0:1], xy[:, 1:2]
    cx = np.concatenate([x, x + b, x, x + b], axis=1)
    cy = np.concatenate([y, y, y + b, y + b], axis=1)
    inside = (cx < width) & (cy < height)
    return np.where(inside, cy * width + cx, -1)


def _odd_neighbours(a: np.ndarray, axis: int):
    """For the odd positions along ``axis``: the entries before and after them, the one
    after the last replaced by the one before it when the axis ends there (the region's
    own first row or column stands for a corner past the image edge)."""
    n = a.shape[axis]
    m = n // 2  # odd positions 1, 3, ..., 2m - 1
    take = lambda sl: a[(slice(None),) * axis + (sl,)]  # noqa: E731
    before = take(slice(0, 2 * m - 1, 2))
    if 2 * m < n:
        after = take(slice(2, 2 * m + 1, 2))
    else:  # the last odd position is the axis's last entry
        after = np.concatenate([take(slice(2, 2 * m - 1, 2)), take(slice(2 * m - 2, 2 * m - 1))], axis=axis)
    return before, after


def fill(
    values: np.ndarray, traced: np.ndarray, wmax: int, truncate: bool = False, inplace: bool = False
) -> np.ndarray:
    """Recursive midpoint interpolation of untraced pixels (see the module docstring).

    ``values`` (h, w, C) float, meaningful where ``traced`` (h, w); returns a filled copy
    (float64).

    Level by level (region side ``b = wmax ... 2``, half side ``s = b / 2``), the points
    of all regions at once form the grid of pixels at multiples of ``s``: corners at even
    grid indices (known from the level above), edge midpoints (one odd index) get the mean
    of their two corners, centres the mean of four; a corner past the image edge is the
    region's own first row or column.  These are the bilinear blends at (1/2, 0),
    (0, 1/2) and (1/2, 1/2).  Only untraced points are written.  (Strided views of the
    grid: every blend of a level is computed before any is written.)
    """
    ok = inplace and isinstance(values, np.ndarray) and values.dtype == np.float64
    out = values if ok else np.array(values, np.float64)
    known = np.array(traced, bool)
    b = wmax
    while b >= 2:
        s = b // 2
        g = out[::s, ::s]  # views: writes go to `out`
        kg = known[::s, ::s]
        gy, gx = kg.shape
        blends = []
        # (in-place arithmetic: the same operations, in the same order, as 0.5 * (x0 + x1)
        # and 0.25 * (a00 + a01 + a10 + a11), without their temporaries)
        if gx > 1:  # midpoints of horizontal edges: even row, odd column
            x0, x1 = _odd_neighbours(g[0::2], 1)
            v = np.add(x0, x1)
            v *= 0.5
            blends.append(((slice(0, None, 2), slice(1, None, 2)), v))
        if gy > 1:  # midpoints of vertical edges: odd row, even column
            y0, y1 = _odd_neighbours(g[:, 0::2], 0)
            v = np.add(y0, y1)
            v *= 0.5
            blends.append(((slice(1, None, 2), slice(0, None, 2)), v))
        if gx > 1 and gy > 1:  # centres
            r0, r1 = _odd_neighbours(g, 0)
            a00, a01 = _odd_neighbours(r0, 1)
            a10, a11 = _odd_neighbours(r1, 1)
            v = np.add(a00, a01)
            v += a10
            v += a11
            v *= 0.25
            blends.append(((slice(1, None, 2), slice(1, None, 2)), v))
        for idx, v in blends:
            if truncate:  # C's (int) of a non-negative blend of integer values
                v += 1e-9
                np.floor(v, out=v)
            np.copyto(g[idx], v, where=~kg[idx][..., None])
            kg[idx] = True
        b = s
    return out
