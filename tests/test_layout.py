"""The devices' tile-major pixel layouts and the prefix counts the kernels compact with."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from volren import kernels as K


def _cfg(w, h, tile, n_dev):
    return K.Config(
        width=w,
        height=h,
        tile=tile,
        slots=8,
        vol_shape=(4, 4, 4),
        top=2,
        coloured=False,
        block_size=2,
        footprint=1,
        n_dev=n_dev,
    )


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
            assert np.array_equal(lay[d, j * tile * tile : (j + 1) * tile * tile], tiles[t])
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


@pytest.mark.parametrize(
    "w,h,tile,n_dev,bt,wmax",
    [(23, 17, 8, 2, 1, 4), (23, 17, 8, 2, 2, 8), (9, 30, 4, 3, 1, 2), (16, 16, 8, 1, 2, 8), (41, 35, 8, 2, 3, 4)],
)
def test_bands_own_every_pixel_once_and_hold_the_next_row(w, h, tile, n_dev, bt, wmax):
    """The adaptive band layout: each image pixel is one device's own pixel exactly once;
    each band's halo row is the first row of the band below; every region's corners lie in
    its own band (halo row included), at the local index of that pixel."""
    from volren.kernels.bands import bands

    bd = bands(w, h, tile, n_dev, bt, wmax)
    flat = bd.pixel.reshape(-1)
    owner = bd.owner_index()
    assert np.array_equal(flat[owner], np.arange(w * h))
    vals = np.random.default_rng(w).random((flat.size, 3))  # own_rows: the same rows as the owner index's gather
    assert np.array_equal(bd.own_rows(vals), vals[owner]) and np.array_equal(bd.own_rows(vals[:, 0]), vals[owner, 0])
    assert not np.may_share_memory(bd.own_rows(vals), vals)
    rows = np.arange(flat.size).reshape(n_dev, bd.nb, bd.band_h + 1, bd.row)
    own = np.zeros(flat.size, bool)
    own[rows[:, :, : bd.band_h].reshape(-1)] = True
    assert np.bincount(flat[own][flat[own] < w * h], minlength=w * h).tolist() == [1] * (w * h)
    h_rows, h_pix = bd.halo_index()
    assert np.array_equal(flat[h_rows], h_pix) and np.all(h_pix // w % bd.band_h == 0) and np.all(h_pix >= w)
    for lv in bd.levels:
        ok = lv.corners < bd.n_local
        for d in range(n_dev):
            cy, cx = np.divmod(bd.pixel[d][lv.corners[d][ok[d]]], w)
            assert np.all((cy % lv.b == 0) & (cx % lv.b == 0))
        # every in-image grid point of a band is a corner, and nothing outside the image
        npts = sum(
            int(
                np.count_nonzero(
                    (bd.pixel[d] < w * h)
                    & (np.arange(bd.n_local) // bd.row % (bd.band_h + 1) % lv.b == 0)
                    & (np.arange(bd.n_local) % bd.row % lv.b == 0)
                )
            )
            for d in range(n_dev)
        )
        assert np.count_nonzero(ok) == npts


def test_halo_rows_merge_each_ray_once():
    """A pixel traced only as the halo of the band above takes that band's row; one traced
    by its own band keeps its own (the values are equal: a ray's value does not depend on
    who traced it)."""
    from volren.kernels.adaptive import merge_halo
    from volren.kernels.bands import bands

    w, h = 16, 16
    bd = bands(w, h, 8, 2, 1, 4)
    n = bd.n_dev * bd.n_local
    traced = np.zeros(n, bool)
    vals = np.full(n, -1.0)
    h_rows, h_pix = bd.halo_index()
    traced[h_rows[:3]] = True  # three halo pixels of the top band ...
    vals[h_rows[:3]] = 7.0
    own = bd.owner_index()
    traced[own[h_pix[1]]] = True  # ... one of them also traced by its own band
    vals[own[h_pix[1]]] = 7.0
    t, v, halo_only = merge_halo(bd, traced, vals)
    assert sorted(halo_only.tolist()) == sorted([h_pix[0], h_pix[2]])
    assert np.array_equal(np.flatnonzero(t), np.sort(h_pix[:3])) and np.all(v[h_pix[:3]] == 7.0)
