"""Adaptive image sampling: exactness at threshold 0, single tracing, bilinear fill,
determinism, the C reference's ray count, and error against full sampling."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import need_data
from volren import RenderOptions, camera, render
from volren import adaptive as ad
from volren.images import error_stats


def _bilinear_image(h, w, rng):
    """A random function a + b x + c y + d x y sampled on the pixel grid, (h, w, 3)."""
    y, x = np.mgrid[0:h, 0:w].astype(float)
    coef = rng.normal(size=(4, 3))
    return coef[0] + coef[1] * x[..., None] + coef[2] * y[..., None] + coef[3] * (x * y)[..., None]


@pytest.mark.parametrize("wmax", [2, 4, 8])
def test_fill_is_exact_on_bilinear_images(wmax):
    rng = np.random.default_rng(wmax)
    h, w = 2 * wmax + 1, 3 * wmax + 1  # every region lies inside the image
    img = _bilinear_image(h, w, rng)
    traced = np.zeros((h, w), bool)
    traced[::wmax, ::wmax] = True  # corners only: nothing split
    np.testing.assert_allclose(ad.fill(img, traced, wmax), img, atol=1e-9)
    traced |= rng.random((h, w)) < 0.2  # any extra traced pixels (split regions) too
    np.testing.assert_allclose(ad.fill(img, traced, wmax), img, atol=1e-9)


def test_fill_keeps_traced_pixels_and_extends_at_the_edge():
    img = np.arange(6 * 7, dtype=float).reshape(6, 7, 1)
    traced = np.zeros((6, 7), bool)
    traced[::4, ::4] = True
    out = ad.fill(img, traced, 4)
    assert np.array_equal(out[traced], img[traced])
    # column 5, 6 lie past the last corner column 4: its values are extended, not invented
    np.testing.assert_allclose(out[0, 5:, 0], img[0, 4, 0])


def test_options_are_validated():
    for bad in (dict(wmax=3), dict(wmax=0), dict(threshold=-1), dict(compare="<"), dict(metric="x")):
        with pytest.raises(ValueError):
            ad.AdaptiveOptions(**bad)


@pytest.fixture(scope="module")
def head2_view(head2):
    return camera.orthographic(head2.shape, 90, -36)


@need_data("head-scaleddown2.den")
def test_threshold_zero_is_the_nonadaptive_image(head2, head2_view):
    full = render(head2, head2_view)
    f = ad.render_adaptive(head2, head2_view, adaptive=ad.AdaptiveOptions(threshold=0))
    assert np.array_equal(f.rgba, full.rgba)
    assert f.work.totals()["rays_traced"] == head2_view.n_pixels
    assert f.work.totals()["samples"] == full.work.totals()["samples"]


@need_data("head-scaleddown2.den")
def test_each_pixel_traced_at_most_once(head2, head2_view, monkeypatch):
    masks = []
    real = ad.trace_pixels

    def spy(scene, cam, options, mask):
        masks.append(np.asarray(mask, bool).copy())
        return real(scene, cam, options, mask)

    monkeypatch.setattr(ad, "trace_pixels", spy)
    f = ad.render_adaptive_levels(head2, head2_view)
    total = np.sum([m.sum() for m in masks])
    union = np.any(masks, axis=0)
    assert total == union.sum() == f.work.totals()["rays_traced"]  # disjoint levels
    assert np.array_equal(union, f.trace.traced)
    assert len(masks) == 3  # wmax 4: levels of side 4, 2, 1 (one kernel call each)


@need_data("head-scaleddown2.den")
@pytest.mark.parametrize("cref,wmax", [(False, 4), (True, 4), (False, 8)])
def test_fused_levels_equal_host_driven_levels(head2, head2_cref, head2_view, cref, wmax):
    """The one-call adaptive kernel against the host-driven reference, one call per level
    (wmax 8: four levels, so the kernel's per-level pixel patterns skip pixels two levels up)."""
    scene = head2_cref if cref else head2
    a = ad.AdaptiveOptions(compare=">=" if cref else ">", wmax=wmax)
    assert scene.shape == head2_view.volume_shape
    fused = ad.render_adaptive(scene, head2_view, adaptive=a)
    host = ad.render_adaptive_levels(scene, head2_view, adaptive=a)
    assert np.array_equal(fused.rgba, host.rgba)
    assert fused.work.totals() == host.work.totals()
    for k in ad.AdaptiveTrace._ARRAYS:
        assert np.array_equal(getattr(fused.trace, k), getattr(host.trace, k)), k
    # every traced pixel was traced by exactly one level
    assert np.array_equal(fused.trace.traced_level >= 0, fused.trace.traced)


@need_data("head-scaleddown2.den")
def test_image_independent_of_tile_order_and_batch(head2, head2_view):
    base = ad.render_adaptive(head2, head2_view)
    n = int(np.prod(base.work.grid))
    order = tuple(np.random.default_rng(5).permutation(n))
    for opts in (RenderOptions(tile_order=order), RenderOptions(batch_tiles=1)):
        other = ad.render_adaptive(head2, head2_view, opts)
        assert np.array_equal(base.rgba, other.rgba)
        assert np.array_equal(base.trace.traced, other.trace.traced)


@need_data("head-scaleddown2.den")
def test_error_against_full_sampling_and_tilework(head2, head2_view):
    full = render(head2, head2_view)
    f = ad.render_adaptive(head2, head2_view)
    t = f.work.totals()
    e = error_stats(f.rgba[..., :3], full.rgba[..., :3])
    print(
        f"\nadaptive head-scaleddown2 (paper rule, > 16): {t['rays_traced']} of {t['rays_cast']} rays "
        f"({100 * t['rays_traced'] / t['rays_cast']:.1f}%), mean dE00 {e['ciede2000_mean']:.3f}, "
        f"p99 {e['ciede2000_p99']:.3f} against full sampling"
    )
    assert np.array_equal(f.work.rays_cast, f.work.rays_traced + f.work.pixels_interpolated)
    assert t["rays_traced"] < 0.25 * t["rays_cast"]
    # interpolation blurs edges finer than a region: allow visible but small differences
    assert e["ciede2000_mean"] <= 0.5 and e["ciede2000_p99"] <= 8.0
    # the record is consistent: every traced pixel is a corner of an examined region
    tr = f.trace
    corners = tr.region_corners[tr.region_corners >= 0]
    assert np.array_equal(np.unique(corners), np.flatnonzero(tr.traced.ravel()))
    # every split region has its 4 children (those starting inside the image)
    kids = np.bincount(tr.region_parent[tr.region_parent >= 0], minlength=len(tr.region_size))
    assert np.all(kids[~tr.region_split] == 0) and np.all(kids[tr.region_split] >= 1)


@need_data("head-scaleddown2.den")
def test_trace_round_trip(head2, head2_view, tmp_path):
    tr = ad.render_adaptive(head2, head2_view).trace
    tr.save(tmp_path / "t.npz")
    back = ad.AdaptiveTrace.load(tmp_path / "t.npz")
    for k in ad.AdaptiveTrace._ARRAYS:
        assert np.array_equal(getattr(tr, k), getattr(back, k))


@need_data("head-scaleddown2.den")
def test_c_reference_adaptive_rays(head2_cref):
    """docs/c-reference.md, Counts: the C reference traces 4,811 rays (an independent replay 4,815)."""
    cam = camera.orthographic(head2_cref.shape, 90, -36)
    f = ad.render_adaptive(head2_cref, cam, adaptive=ad.AdaptiveOptions(compare=">="))
    rays = f.work.totals()["rays_traced"]
    print(f"\nC-reference adaptive head-scaleddown2: {rays} rays traced (C: 4811, {100 * (rays / 4811 - 1):+.2f}%)")
    assert abs(rays - 4811) <= 0.01 * 4811


@need_data("head-scaleddown2.den")
@pytest.mark.slow
def test_head_adaptive_ray_ratio():
    """The head (256 x 256 x 226, 423 x 423): the paper traces 13% (21,723 of 173,056), the
    C reference 24,581 of 178,929 (and 353,144 samples)."""
    from volren import prepare
    from volren.volume import dataset

    scene = prepare(dataset("head"), c_reference=True)
    f = ad.render_adaptive(scene, camera.orthographic(scene.shape, 90, -36), adaptive=ad.AdaptiveOptions(compare=">="))
    t = f.work.totals()
    print(
        f"\nhead adaptive (C rules): {t['rays_traced']} of {t['rays_cast']} rays "
        f"({100 * t['rays_traced'] / t['rays_cast']:.1f}%; C: 24581), {t['samples']} samples (C: 353144)"
    )
    assert t["rays_cast"] == 178929
    assert abs(t["rays_traced"] - 24581) <= 0.01 * 24581
    assert abs(t["samples"] - 353144) <= 0.01 * 353144
