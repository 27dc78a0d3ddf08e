"""Physical spacing: the default mode renders anisotropic voxels in physical units
(resampled to cubic voxels in ``prepare``); the C-reference mode keeps voxel index space."""

from __future__ import annotations

import numpy as np
import pytest

import volren
from volren.volume import Volume, isotropic

# One object: a ball of radius 9 and a bar along +x, in a box of 30 x 30 x 30 physical
# units.  "aniso" samples it every 1 x 1 x 2 units (31 x 31 x 16 voxels), "iso" every unit
# (31 x 31 x 31).  Rendered from the same view, the two images must agree: without the
# spacing the anisotropic one would be squashed 2x along z.
EXTENT = 30.0


def _object(spacing) -> Volume:
    n = [int(round(EXTENT / s)) + 1 for s in spacing]
    x, y, z = np.meshgrid(*[np.arange(k) * s - EXTENT / 2 for k, s in zip(n, spacing)], indexing="ij")
    r = np.sqrt(x**2 + y**2 + z**2)
    ball = np.clip(9.0 - r, 0, 1)
    bar = ((np.abs(y) < 2.5) & (np.abs(z) < 2.5) & (x > 8) & (x < 14)).astype(float)
    data = np.rint(200 * np.maximum(ball, bar)).astype(np.uint8)
    return Volume(data, spacing=spacing, name="obj")


@pytest.fixture(scope="module")
def scenes():
    return volren.prepare(_object((1.0, 1.0, 2.0))), volren.prepare(_object((1.0, 1.0, 1.0)))


def test_isotropic_grid():
    v = _object((1.0, 1.0, 2.0))
    iso = isotropic(v)
    assert iso.shape == (31, 31, 31) and iso.spacing == (1.0, 1.0, 1.0) and iso.data.dtype == np.uint8
    # voxel planes that coincide with input ones keep their values exactly
    np.testing.assert_array_equal(iso.data[:, :, ::2], v.data)
    assert isotropic(iso) is iso  # cubic voxels: nothing to do
    # the voxel count is bounded: 1 x 1 x 8 grows at most 2x
    w = isotropic(Volume(np.zeros((10, 10, 10), np.uint8), spacing=(1, 1, 8)))
    assert w.data.size <= 2 * 1000 and w.spacing[0] > 1


def test_anisotropic_renders_like_isotropic(scenes):
    aniso, iso = scenes
    assert aniso.shape == iso.shape == (29, 29, 29)
    assert aniso.voxel == iso.voxel == (1.0, 1.0, 1.0)
    cam = volren.orthographic(iso.shape, 90, -36, size=40)
    a = volren.render(aniso, cam).rgba[..., 0]
    b = volren.render(iso, cam).rgba[..., 0]
    sa, sb = a > 0.05, b > 0.05
    assert sb.sum() > 120
    # same silhouette to within a pixel's rim, same brightness on average
    assert np.count_nonzero(sa ^ sb) <= 0.06 * sb.sum()
    assert abs(a.mean() - b.mean()) <= 0.1 * b.mean()
    # the squashed object (spacing ignored) has half the depth: its own working volume
    flat = volren.volume.isotropic(Volume(aniso.volume.data, name="flat"))
    assert flat.shape == (31, 31, 16)


def test_c_reference_keeps_voxel_space():
    v = _object((1.0, 1.0, 2.0))
    s = volren.prepare(v, c_reference=True)
    assert s.shape == (29, 29, 14) and s.voxel == (1.0, 1.0, 1.0)


def test_spacing_is_part_of_the_cache_key():
    v = _object((1.0, 1.0, 2.0))
    a = volren.prepare(v)
    b = volren.prepare(Volume(v.data, spacing=(1.0, 1.0, 1.0)))
    assert a.shape != b.shape


def test_datasets_carry_their_spacing():
    from tests.conftest import have_data

    if not have_data("head-scaleddown2.den"):
        pytest.skip("shared data absent")
    assert volren.dataset("head-scaleddown2").spacing == (1.0, 1.0, 2.0)
    assert volren.dataset("head-scaleddown4").spacing == (1.0, 1.0, 2.0)
