"""Trilinear resampling against SciPy, and exactness on linear fields."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from volren.kernels import tile_pixels, trilinear
from volren.scene import flat_xyz

SHAPE = (7, 6, 5)
_tri = jax.jit(trilinear, static_argnums=1)


def _points(rng, n, shape):
    return (rng.random((n, 3)) * (np.asarray(shape) - 1)).astype(np.float32)


def test_trilinear_matches_scipy():
    rng = np.random.default_rng(1)
    field = rng.random(SHAPE).astype(np.float32)
    pts = _points(rng, 4000, SHAPE)
    # include the far faces and corners, where the corner cell is clamped to n - 2
    pts[:8] = np.array([[x, y, z] for x in (0, 6) for y in (0, 5) for z in (0, 4)], np.float32)
    got = np.asarray(_tri(jnp.asarray(flat_xyz(field)), SHAPE, jnp.asarray(pts)))
    want = map_coordinates(field.astype(np.float64), pts.T.astype(np.float64), order=1)
    # 8 products of values in [0, 1) summed in float32: error below 8 ulp(1) plus the
    # rounding of the fractions (one ulp of coordinates < 8 times the field's slope <= 1)
    assert np.max(np.abs(got - want)) <= 16 * np.finfo(np.float32).eps


def test_trilinear_exact_on_linear_fields():
    x, y, z = np.meshgrid(*(np.arange(n, dtype=np.float64) for n in SHAPE), indexing="ij")
    field = 3.0 + 2.0 * x - 1.5 * y + 0.25 * z
    pts = _points(np.random.default_rng(2), 2000, SHAPE)
    got = np.asarray(_tri(jnp.asarray(flat_xyz(field.astype(np.float32))), SHAPE, jnp.asarray(pts)))
    p = pts.astype(np.float64)
    want = 3.0 + 2.0 * p[:, 0] - 1.5 * p[:, 1] + 0.25 * p[:, 2]
    # exact up to float32 rounding of a sum of 8 terms of magnitude <= 18
    assert np.max(np.abs(got - want)) <= 8 * 18 * np.finfo(np.float32).eps


@pytest.mark.parametrize("w,h,t", [(5, 5, 8), (17, 9, 4), (16, 16, 8)])
def test_tile_pixels_cover_image_once(w, h, t):
    tp = tile_pixels(w, h, t)
    inside = tp[tp < w * h]
    assert np.array_equal(np.sort(inside), np.arange(w * h))


def test_octree_lookup_by_slot_reads_the_same_cells():
    # the adaptive kernel reads a packet's (K, S) cells slot by slot (a ray's lanes
    # together): the same entries as lane by lane, in the packet's shape
    from volren.kernels.march import _empty_level

    rng = np.random.default_rng(3)
    table = jnp.asarray(rng.integers(-1, 8, 5000).astype(np.int8))
    cells = jnp.asarray(rng.integers(0, 5000, (4, 37)).astype(np.int32))
    by_lane = np.asarray(_empty_level(table, cells, False))
    by_slot = np.asarray(_empty_level(table, cells, True))
    assert by_slot.shape == (4, 37)
    np.testing.assert_array_equal(by_slot, np.asarray(table)[np.asarray(cells)])
    np.testing.assert_array_equal(by_lane, by_slot)
