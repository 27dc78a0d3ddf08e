"""The one-queue adaptive kernel (volren.kernels.adaptive) against the host-driven levels.

``render_adaptive`` traces every level in one queue per device, deciding splits as corners
finish; ``render_adaptive_levels`` runs one kernel call per level from the host.  They must
agree exactly: image, per-tile work and every array of the trace, whatever the region side,
threshold, device count or band layout (bands of one tile row put every pair of vertically
neighbouring tiles on different devices, and many rays are traced twice as halos)."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import need_data
from volren import RenderOptions, camera
from volren import adaptive as ad
from volren.tilework import COUNTERS as WORK


def assert_same_frame(a, b):
    assert np.array_equal(a.rgba, b.rgba)
    for k in WORK:
        assert np.array_equal(getattr(a.work, k), getattr(b.work, k)), k
    for k in ad.AdaptiveTrace._ARRAYS:
        assert np.array_equal(getattr(a.trace, k), getattr(b.trace, k)), k


@pytest.fixture(scope="module")
def view(head2_cref):
    return camera.orthographic(head2_cref.shape, 63, 20)


@need_data("head-scaleddown2.den")
@pytest.mark.parametrize(
    "wmax,devices,band_tiles", [(2, None, None), (4, None, None), (8, None, None), (4, 1, None), (4, None, 1)]
)
def test_queue_equals_host_driven_levels(head2_cref, view, wmax, devices, band_tiles):
    opts = RenderOptions(devices=devices)
    for threshold in (0.0, 16.0, 255.0):  # (traced: one compilation for the three)
        a = ad.AdaptiveOptions(wmax=wmax, threshold=threshold, compare=">=", band_tiles=band_tiles)
        fused = ad.render_adaptive(head2_cref, view, opts, a)
        host = ad.render_adaptive_levels(head2_cref, view, opts, a)
        assert_same_frame(fused, host)
        if threshold == 0:  # every pixel traced, each counted once
            assert fused.work.totals()["rays_traced"] == view.n_pixels


@need_data("head-scaleddown2.den")
def test_halo_rays_are_counted_once(head2_cref, view):
    """With bands of one tile row, rays on the band boundaries are traced by two devices;
    the frame's work and trace are those of one band layout or another alike."""
    a = ad.AdaptiveOptions(compare=">=", band_tiles=1)
    thin = ad.render_adaptive(head2_cref, view, adaptive=a)
    wide = ad.render_adaptive(head2_cref, view, adaptive=ad.AdaptiveOptions(compare=">="))
    assert_same_frame(thin, wide)
    assert thin.work.totals()["rays_traced"] == int(thin.trace.traced.sum())


@need_data("head-scaleddown2.den")
def test_default_mode_and_tile_order(head2, view):
    """The default mode (float64 box clip on the host, float pixels) and any tile order."""
    a = ad.AdaptiveOptions()
    host = ad.render_adaptive_levels(head2, view, adaptive=a)
    n = int(np.prod(host.work.grid))
    order = tuple(int(i) for i in np.random.default_rng(3).permutation(n))
    for opts in (RenderOptions(), RenderOptions(tile_order=order)):
        assert_same_frame(ad.render_adaptive(head2, view, opts, a), host)


def test_band_tiles_is_validated():
    for bad in (0, -1, 2.5):
        with pytest.raises((ValueError, TypeError)):
            ad.AdaptiveOptions(band_tiles=bad)
