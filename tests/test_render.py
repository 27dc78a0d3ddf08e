"""Whole-frame checks of the optimized renderer: invariants, hand-counted work, the
early-termination bound, and agreement with the float64 reference."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from conftest import hand_classified, need_data
from volren import RenderOptions, camera, kernels, prepare, rays, render, scene_from_classified, shading
from volren.images import error_stats
from volren.phantoms import phantom_orientation
from volren.reference import render_reference

N = 5  # working volume of the hand-made scenes: 5 x 5 x 5 voxels


def axis_camera(w=(0.0, 0.0, 1.0)) -> camera.Camera:
    """Rays through integer (x, y) = pixel (i, j), starting at z = -2; samples k at z = k - 2."""
    w = np.asarray(w, float) / np.linalg.norm(w)
    return camera.Camera(
        width=N,
        height=N,
        origin=np.array([0.0, 0.0, -2.0]),
        u=np.array([1.0, 0, 0]),
        v=np.array([0, 1.0, 0]),
        w=w,
        rotation=np.eye(3),
        matrix=np.eye(4),
        volume_shape=(N, N, N),
        step=1.0,
        depth=8.0,
    )


def single_voxel_scene():
    op = np.zeros((N, N, N), np.uint8)
    op[2, 2, 2] = 255
    return scene_from_classified(hand_classified(op))


@pytest.mark.parametrize("skip_tiles", [True, False])
def test_counters_by_hand(skip_tiles):
    """One opaque voxel at (2, 2, 2); octree of 4^3 level-0 cells, top level 2.

    Occupied level-0 cells are {1, 2}^3 (the voxel's trilinear footprint); every level-1
    node holds one of them, so each empty level-0 cell is the largest empty cube around
    itself and every descent examines 3 nodes.  Every ray hits the box (samples k = 2 ... 6,
    z = 0 ... 4).  Rays with (i, j) in {1, 2}^2 interpolate the samples at z = 1 and z = 2
    (8 samples); the ray (2, 2) reaches opacity 1 at z = 2 and stops early there, after
    3 positions; every other ray visits all 5 positions.  Positions: 24 * 5 + 3 = 123;
    skips = 123 - 8 = 115; cells visited = 3 * 123 = 369.
    """
    scene = single_voxel_scene()
    assert scene.octree.top == 2
    f = render(scene, axis_camera(), RenderOptions(skip_tiles=skip_tiles))
    t = f.work.totals()
    assert (t["rays_cast"], t["rays_hit"], t["samples"]) == (25, 25, 8)
    assert (t["cells_visited"], t["cells_skipped"], t["rays_early"]) == (369, 115, 1)
    # the one visible pixel: ambient shade 30, depth cue 1 - 0.6 * 4 / 8 at sample k = 4
    expect = np.zeros((N, N, 4), np.float32)
    expect[2, 2] = [30 * 0.7 / 255] * 3 + [1.0]
    np.testing.assert_allclose(f.rgba, expect, atol=1e-6)


def test_empty_volume_renders_background():
    scene = scene_from_classified(hand_classified(np.zeros((N, N, N), np.uint8)))
    for octree in (True, False):
        f = render(scene, axis_camera((0.3, 0.2, 1.0)), RenderOptions(octree=octree, skip_tiles=octree))
        assert np.all(f.rgba == 0)
    assert f.work.totals()["samples"] > 0  # with the octree off, empty samples are interpolated
    f = render(scene, axis_camera((0.3, 0.2, 1.0)))
    assert f.work.totals()["samples"] == 0 and f.stats["tiles_seen"] == 0


def test_opaque_slab_stops_at_first_sample():
    scene = scene_from_classified(hand_classified(np.full((N, N, N), 255, np.uint8)))
    cam = axis_camera((0.3, 0.2, 1.0))
    f = render(scene, cam)
    _, _, k0, k1 = rays.ray_setup(cam)
    hit = k0 <= k1
    t = f.work.totals()
    assert t["samples"] == hit.sum() == t["rays_hit"]
    assert t["rays_early"] == np.sum(hit & (k0 < k1))
    alpha = f.rgba[..., 3].reshape(-1)
    np.testing.assert_allclose(alpha[hit], 1.0, atol=1e-6)
    assert np.all(alpha[~hit] == 0)


def test_orientation_phantom_axes():
    """1 cube on +x, 2 on +y, 3 on +z: seen along +z and along +x (image x right, y down)."""
    scene = prepare(phantom_orientation((64, 64, 64)))
    c = (camera.reference_side(scene.shape) - 1) / 2

    def blobs(rotation):
        f = render(scene, camera.orthographic(scene.shape, rotation=rotation))
        lab, n = ndimage.label(f.rgba[..., 3] > 0.5)
        cy_cx = np.array(ndimage.center_of_mass(np.ones_like(lab), lab, range(1, n + 1)))
        right = np.sum((cy_cx[:, 1] > c + 3) & (abs(cy_cx[:, 0] - c) < 3))
        down = np.sum((cy_cx[:, 0] > c + 3) & (abs(cy_cx[:, 1] - c) < 3))
        return n, right, down

    assert blobs(np.eye(3)) == (4, 1, 2)  # along +z: x right, y down, the z cubes overlap
    assert blobs(np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0.0]])) == (6, 2, 3)  # along +x


@need_data("head-scaleddown2.den")
def test_c_reference_counts(head2_cref):
    """docs/c-reference.md, Counts: 186 x 186, 34,596 rays, 51,453 samples (1%), 4,947 non-black, brightest 178."""
    f = render(head2_cref, camera.orthographic(head2_cref.shape, 90, -36))
    t = f.work.totals()
    px = f.pixels8()
    print(
        f"\nC-reference mode: {px.shape}, rays {t['rays_cast']}, samples {t['samples']} "
        f"(C: 51453, {100 * (t['samples'] / 51453 - 1):+.3f}%), non-black {np.sum(px > 0)}, max {px.max()}"
    )
    assert px.shape == (186, 186) and t["rays_cast"] == 34596
    assert abs(t["samples"] - 51453) <= 0.01 * 51453
    assert np.sum(px > 0) == 4947 and px.max() == 178


@need_data("head-scaleddown2.den")
def test_octree_changes_no_pixel(head2):
    cam = camera.orthographic(head2.shape, 90, -36)
    on = render(head2, cam)
    off = render(head2, cam, RenderOptions(octree=False, skip_tiles=False))
    # a sample in an empty cell adds exactly 0 to colour and opacity, so skipping it is exact
    assert np.max(np.abs(on.rgba - off.rgba)) <= 1e-6
    assert on.work.totals()["samples"] < off.work.totals()["samples"]


@need_data("head-scaleddown2.den")
def test_early_termination_bound(head2):
    """Bound: a ray stopped at opacity a_t leaves transmittance 1 - a_t; later samples add
    sum(c_s T_s) <= s_max * sum(a_s T_s) <= s_max * (1 - a_t) of colour (s_max the largest
    shade, 0-1 scale) and at most 1 - a_t of opacity.  So per pixel
    |colour_full - colour_ert| <= (1 - a_t) * s_max and 0 <= a_full - a_t <= 1 - a_t < 0.05."""
    cam = camera.orthographic(head2.shape, 90, -36)
    ert = render(head2, cam)
    full = render(head2, cam, RenderOptions(early_stop=False))
    s_max = float(np.max(shading.shading_table(*shading.light_vectors(cam.rotation)))) / 255
    slack = 1e-5  # float32 compositing
    a_t = ert.rgba[..., 3]
    stopped = a_t > 0.95
    # rays that pass the cutoff on their last sample are not "stopped early"
    assert stopped.sum() >= ert.work.totals()["rays_early"] > 0.9 * stopped.sum()
    dc = np.abs(full.rgba[..., :3] - ert.rgba[..., :3]).max(axis=-1)
    assert np.all(dc <= (1 - a_t) * s_max + slack)
    da = full.rgba[..., 3] - a_t
    assert np.all(da >= -slack) and np.all(da <= 1 - a_t + slack)
    assert np.all(da[~stopped] <= slack)  # rays that did not stop are untouched


@need_data("head-scaleddown2.den")
@pytest.mark.parametrize(
    "opts",
    [
        dict(tile=4, batch_tiles=16),
        dict(tile=16, batch_tiles=2),
        dict(batch_tiles=1),
        dict(tile_order="shuffled"),
        dict(devices=1),
        dict(packet=1),
        dict(packet=7),
    ],
)
def test_image_independent_of_tiling_batching_order(head2, opts):
    cam = camera.orthographic(head2.shape, 75, -20)
    base = render(head2, cam)
    if opts.get("tile_order") == "shuffled":
        n = int(np.prod(base.work.grid))
        opts = dict(tile_order=tuple(np.random.default_rng(3).permutation(n)))
    other = render(head2, cam, RenderOptions(**opts))
    assert np.array_equal(base.rgba, other.rgba)
    t, u = base.work.totals(), other.work.totals()
    assert t["samples"] == u["samples"] and t["rays_hit"] == u["rays_hit"]
    if opts.get("tile", 8) == 8:  # same tiles: the same work per tile, however it is split
        for k in ("samples", "cells_visited", "cells_skipped", "rays_early", "rays_hit"):
            assert np.array_equal(getattr(base.work, k), getattr(other.work, k)), k


@need_data("head-scaleddown2.den")
def test_against_float64_reference(head2):
    cam = camera.orthographic(head2.shape, 90, -36)
    ref = render_reference(head2, cam)
    dense = render(head2, cam, RenderOptions(octree=False, early_stop=False, skip_tiles=False))
    # same samples, float32 against float64: sums of <= 185 samples of colour <= 1
    assert np.max(np.abs(dense.rgba - ref)) <= 1e-4
    opt = render(head2, cam)
    e = error_stats(opt.rgba[..., :3], ref[..., :3])
    ref_half = render_reference(head2, cam, step=0.5)
    fine = error_stats(opt.rgba[..., :3], ref_half[..., :3])
    # the kernel's opacity correction for other steps, against the reference's
    dense_half = render(head2, cam, RenderOptions(step=0.5, octree=False, early_stop=False, skip_tiles=False))
    assert np.max(np.abs(dense_half.rgba - ref_half)) <= 1e-4
    print(
        f"\nhead-scaleddown2 vs float64 reference step 1: mean dE00 {e['ciede2000_mean']:.3f}, "
        f"p99 {e['ciede2000_p99']:.3f}; vs step 0.5: mean {fine['ciede2000_mean']:.3f}, "
        f"p99 {fine['ciede2000_p99']:.3f}"
    )
    # early termination is the only difference at equal steps: far below a visible difference
    assert e["ciede2000_mean"] <= 0.25 and e["ciede2000_p99"] <= 2.0
    # the 1-voxel step's discretisation error against a finer integral stays small
    assert fine["ciede2000_mean"] <= 0.5 and fine["ciede2000_p99"] <= 4.0


@need_data("head-scaleddown2.den")
def test_perspective_against_reference(head2):
    n = np.asarray(head2.shape, float)
    cam = camera.look_at(head2.shape, eye=(n - 1) / 2 + np.array([0, -2.5 * n[0], 0.3 * n[2]]), size=64, fov=35)
    opt = render(head2, cam)
    ref = render_reference(head2, cam)
    assert opt.rgba[..., 3].max() > 0.9  # the head is in view
    e = error_stats(opt.rgba[..., :3], ref[..., :3])
    assert e["ciede2000_mean"] <= 0.25 and e["ciede2000_p99"] <= 2.0


@need_data("head-scaleddown2.den")
def test_new_view_recompiles_nothing(head2):
    render(head2, camera.orthographic(head2.shape, 90, -36))
    before = kernels.render_frame._cache_size()
    for cam, opts in [
        (camera.orthographic(head2.shape, 93, -36), RenderOptions()),
        (camera.orthographic(head2.shape, 90, -30), RenderOptions(cutoff=0.5)),
        (camera.orthographic(head2.shape, 60, 10), RenderOptions(octree=False, step=0.5)),
    ]:
        render(head2, cam, opts)
    assert kernels.render_frame._cache_size() == before


@need_data("1ubi.pdb")
def test_density_map_against_reference():
    from volren.volume import Volume, dataset

    ubi = dataset("1ubi")
    # in voxel geometry (unit spacing; physical spacing has tests of its own): the
    # 300 x 300 x 91 grid, not its 232 x 245 x 275 cubic resampling, keeps the test fast
    scene = prepare(Volume(ubi.data, name=ubi.name, kind=ubi.kind))
    assert scene.coloured
    cam = camera.orthographic(scene.shape, 90, -36, size=96)
    opt = render(scene, cam)
    ref = render_reference(scene, cam)
    rgb = opt.rgba[..., :3]
    assert np.ptp(rgb.reshape(-1, 3).mean(axis=0)) > 0 or np.max(np.ptp(rgb, axis=-1)) > 0.01  # in colour
    e = error_stats(rgb, ref[..., :3])
    print(f"\n1ubi density map vs float64 reference: mean dE00 {e['ciede2000_mean']:.3f}, p99 {e['ciede2000_p99']:.3f}")
    assert e["ciede2000_mean"] <= 0.25 and e["ciede2000_p99"] <= 2.0


@need_data("head-scaleddown2.den")
def test_perspective_memory_is_bounded_by_the_image(head2_cref):
    """Perspective views project no blocks: the kernel's temporaries grow with the pixels
    (about 100 bytes each: rays, queue, output rows), not with the pixel spacing."""
    from volren.rendering import kernel_inputs

    n = np.asarray(head2_cref.shape, float)
    cam = camera.look_at(head2_cref.shape, eye=(n - 1) / 2 + np.array([0, -2.5 * n[0], 0.3 * n[2]]), size=256, fov=35)
    k = kernel_inputs(head2_cref, cam, RenderOptions())
    mem = kernels.render_frame.lower(k.scene, k.view, k.pixel_mask, k.cfg).compile().memory_analysis()
    assert k.cfg.footprint == 1
    assert mem.temp_size_in_bytes <= 160 * cam.n_pixels + (4 << 20)


@need_data("head-scaleddown4.den")
def test_maximum_intensity_projection_against_reference():
    """MIP takes every sample of the box (no octree, no early stop): the kernel's maximum
    equals the float64 one up to float32 interpolation (8 weighted terms of <= 255)."""
    from volren import Volume, dataset
    from volren.reference import render_mip_reference

    vol = dataset("head-scaleddown4")
    scene = prepare(Volume(vol.data, name=vol.name, kind=vol.kind))  # voxel geometry: small and fast
    cam = camera.orthographic(scene.shape, 70, -20)
    mip = render(scene, cam, RenderOptions(mode="mip"))
    ref = render_mip_reference(scene, cam)
    assert np.array_equal(mip.rgba[..., 3] > 0, ref[..., 3] > 0)
    # float32: 16 roundings of terms <= 255 in the trilinear sum, and sample positions off
    # by ~2 ulp of the largest coordinate per axis, which moves a trilinear value by at
    # most 255 per voxel along each of 3 axes; on the 0-1 scale
    tol = (16 + 3 * 2 * max(scene.shape)) * 2.0**-24
    assert np.max(np.abs(mip.rgba - ref)) <= tol
    assert mip.rgba[..., 0].max() > 0.5  # bone is bright
    # every sample inside the box is taken: more than the composite frame interpolates
    assert mip.work.totals()["samples"] > render(scene, cam).work.totals()["samples"]
    with pytest.raises(ValueError, match="mode"):
        RenderOptions(mode="max")


@need_data("head-scaleddown4.den")
def test_tiny_and_odd_pools_give_the_same_bits():
    """Pools are rounded up to multiples of kernels.POOL_QUANTUM: a pool of 1 slot (which
    XLA:CPU compiled with other fused multiply-adds, an ulp off) or 9 renders the same bits."""
    from volren import Volume, dataset

    vol = dataset("head-scaleddown4")
    scene = prepare(Volume(vol.data, name=vol.name, kind=vol.kind))
    cam = camera.orthographic(scene.shape, 75, -20)
    base = render(scene, cam, RenderOptions(devices=1))
    for tile, batch in [(1, 1), (3, 1)]:  # 1 and 9 slots asked for
        other = render(scene, cam, RenderOptions(tile=tile, batch_tiles=batch, devices=1))
        assert other.rgba.tobytes() == base.rgba.tobytes()
        assert other.work.totals()["samples"] == base.work.totals()["samples"]
    assert kernels.pool_size(1) == kernels.pool_size(8) == 8 and kernels.pool_size(9) == 16
