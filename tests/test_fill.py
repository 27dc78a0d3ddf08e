"""The recursive midpoint fill (volren.fill.fill) against its straightforward reference."""

import numpy as np
import pytest

from volren.fill import fill


def fill_reference(values, traced, wmax, truncate=False):
    """The fill with explicit index arrays per level (the first implementation)."""
    out = np.array(values, np.float64)
    known = np.array(traced, bool)
    b = wmax
    while b >= 2:
        s = b // 2
        g = out[::s, ::s]
        kg = known[::s, ::s]
        gy, gx = kg.shape

        def nb(idx, n):
            return np.where(idx + 1 < n, idx + 1, idx - 1)

        ox, oy = np.arange(1, gx, 2), np.arange(1, gy, 2)
        ex, ey = np.arange(0, gx, 2), np.arange(0, gy, 2)
        blends = []
        if len(ox):
            blends.append((np.ix_(ey, ox), 0.5 * (g[np.ix_(ey, ox - 1)] + g[np.ix_(ey, nb(ox, gx))])))
        if len(oy):
            blends.append((np.ix_(oy, ex), 0.5 * (g[np.ix_(oy - 1, ex)] + g[np.ix_(nb(oy, gy), ex)])))
        if len(ox) and len(oy):
            y0, y1, x0, x1 = oy - 1, nb(oy, gy), ox - 1, nb(ox, gx)
            blends.append(
                (np.ix_(oy, ox), 0.25 * (g[np.ix_(y0, x0)] + g[np.ix_(y0, x1)] + g[np.ix_(y1, x0)] + g[np.ix_(y1, x1)]))
            )
        for idx, v in blends:
            if truncate:
                v = np.floor(v + 1e-9)
            todo = ~kg[idx]
            g[idx] = np.where(todo[..., None], v, g[idx])
            kg[idx] = True
        b = s
    return out


@pytest.mark.parametrize("h, w", [(1, 1), (1, 7), (6, 1), (9, 9), (8, 8), (13, 10), (17, 32), (186, 186)])
@pytest.mark.parametrize("wmax", [2, 4, 8])
@pytest.mark.parametrize("truncate", [False, True])
def test_fill_equals_its_reference_bit_for_bit(h, w, wmax, truncate):
    rng = np.random.default_rng(h * 1000 + w * 10 + wmax)
    values = rng.integers(0, 256, (h, w, 4)).astype(np.float64) if truncate else rng.random((h, w, 4))
    traced = np.zeros((h, w), bool)
    traced[::wmax, ::wmax] = True
    traced |= rng.random((h, w)) < 0.2  # some finer levels traced too
    got = fill(values, traced, wmax, truncate)
    ref = fill_reference(values, traced, wmax, truncate)
    assert got.tobytes() == ref.tobytes()
