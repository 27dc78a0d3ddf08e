"""The devices' tile-major pixel layouts and the prefix counts the kernels compact with."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from volren import kernels as K


def _cfg(w, h, tile, n_dev):
    return K.Config(width=w, height=h, tile=tile, slots=8, vol_shape=(4, 4, 4), top=2, coloured=False,
                    block_size=2, footprint=1, n_dev=n_dev)


@pytest.mark.parametrize("w,h,tile,n_dev", [(16, 16, 8, 1), (23, 17, 8, 2), (9, 30, 4, 3), (5, 3, 8, 2)])
def test_every_pixel_once_and_back_in_image_order(w, h, tile, n_dev):
    cfg = _cfg(w, h, tile, n_dev)
    lay = K.local_layout(w, h, tile, n_dev)
    assert lay.shape == (n_dev, cfg.n_local)
    real = lay[lay < w * h]
    assert np.array_equal(np.sort(real), np.arange(w * h))  # each pixel exactly once
    # device d holds the tiles t = j * n_dev + d
    tiles = K.tile_pixels(w, h, tile)
    for d in range(n_dev):
        for j, t in enumerate(range(d, len(tiles), n_dev)):
            assert np.array_equal(lay[d, j * tile * tile:(j + 1) * tile * tile], tiles[t])
    rows = np.where(lay < w * h, lay, -1).reshape(-1, 1) * np.array([[1, -1]])
    img = K.to_image(rows, cfg)
    assert img.shape == (h, w, 2)
    assert np.array_equal(img[..., 0], np.arange(w * h).reshape(h, w)) and np.array_equal(img[..., 1], -img[..., 0])


def test_tile_rows_back_on_the_tile_grid():
    w, h, tile, n_dev = 23, 17, 8, 2
    cfg = _cfg(w, h, tile, n_dev)
    t = np.arange(cfg.n_dev * cfg.local_tiles)
    global_tile = (t % cfg.local_tiles) * n_dev + t // cfg.local_tiles  # row r of device r // local_tiles
    grid = K.tiles_to_grid(global_tile, cfg)
    assert grid.shape == (3, 3) and np.array_equal(grid.reshape(-1), np.arange(9))


@pytest.mark.parametrize("n", [1, 7, 64, 65, 2048, 4097, 70001])
def test_prefix_count_is_the_running_count(n):
    mask = np.random.default_rng(n).random(n) < 0.3
    got = np.asarray(jax.jit(K.prefix_count)(jnp.asarray(mask)))
    assert got.dtype == np.int32 and np.array_equal(got, np.cumsum(mask))


def test_compact_keeps_order_and_fills():
    valid = jnp.asarray([False, True, True, False, True])
    out, n = K.compact(valid, jnp.asarray([10, 11, 12, 13, 14], jnp.int32), -1)
    assert out.tolist() == [11, 12, 14, -1, -1] and int(n) == 3


@pytest.mark.parametrize("tile,wmax", [(8, 4), (8, 8), (16, 4), (4, 1)])
def test_level_patterns_split_the_tile(tile, wmax):
    """The adaptive levels' within-tile pixels: level b holds the b-grid less the 2b-grid
    (the first level the whole wmax-grid); down to b = 1 they cover the tile once."""
    y, x = np.divmod(np.arange(tile * tile), tile)
    seen = np.zeros(tile * tile, int)
    b, first = wmax, True
    while b >= 1:
        pat = K.level_pattern(tile, b, first)
        assert np.all((x[pat] % b == 0) & (y[pat] % b == 0))
        seen[pat] += 1
        b, first = b // 2, False
    assert np.all(seen == 1)


@pytest.mark.parametrize("w,h,tile,n_dev,b", [(23, 17, 8, 2, 4), (23, 17, 8, 2, 2), (9, 30, 4, 3, 4), (16, 16, 8, 1, 8)])
def test_grid_rows_are_the_grid_pixels_of_each_device(w, h, tile, n_dev, b):
    lay = K.local_layout(w, h, tile, n_dev)
    src, dst = K.grid_rows(w, h, tile, n_dev, b)
    ry, rx = -(-h // b), -(-w // b)
    for d in range(n_dev):
        ok = src[d] < lay.shape[1]
        py, px = np.divmod(lay[d][src[d][ok]], w)
        assert np.all((py % b == 0) & (px % b == 0))
        assert np.array_equal(dst[d][ok], (py // b) * rx + px // b) and np.all(dst[d][~ok] == ry * rx)
        want = np.flatnonzero((lay[d] < w * h) & (lay[d] // w % b == 0) & (lay[d] % w % b == 0))
        assert np.array_equal(np.sort(src[d][ok]), want)  # every grid pixel of the device, once
