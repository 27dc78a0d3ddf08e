"""volren.access_trace: the host replay of the kernel's march and the access traces it gives.

The replay must reach exactly the positions the kernel reached: its per-ray sample, octree
visit and leap counts are compared with the kernel's per-pixel counters on every ray.
"""

import numpy as np
import pytest

from volren import RenderOptions, access_trace, render
from volren.camera import orthographic


def _frame_and_trace(scene):
    cam = orthographic(scene.shape, 90, -36)
    frame = render(scene, cam)
    tr = access_trace.trace_frame(scene, cam, counters=frame.counters, check=False)
    return frame, tr


@pytest.mark.parametrize("mode", ["head2_cref", "head2"])
def test_replay_counts_equal_the_kernel_counters(mode, request):
    scene = request.getfixturevalue(mode)
    frame, tr = _frame_and_trace(scene)
    bad = tr.mismatches(frame.counters)
    assert tr.rays == frame.counters.shape[0] * frame.counters.shape[1]
    assert bad["any"] == 0, bad
    assert int(tr.samples.sum()) == frame.work.totals()["samples"] > 0
    assert int(tr.cells_visited.sum()) == frame.work.totals()["cells_visited"]


def test_replay_matches_an_adaptive_frame(records):
    # the records fixture wrote the adaptive frame with save_work(accesses=True), which raises
    # unless the replay equals the kernel's counters on every traced ray
    with np.load(records["trace"]) as z:
        traced = z["traced"].reshape(-1)
        pixel, samples = z["acc_pixel"], z["acc_samples"]
        assert "region_size" in z.files and len(pixel) == int(traced.sum()) < traced.size
        assert np.array_equal(np.sort(pixel), np.flatnonzero(traced))
        assert np.array_equal(samples, z["samples"].reshape(-1)[pixel])
        assert np.array_equal(z["acc_cells_visited"], z["cells_visited"].reshape(-1)[pixel])


def test_trace_structure(head2_cref):
    _frame, tr = _frame_and_trace(head2_cref)
    L = tr.layout
    mx, my, mz = head2_cref.shape
    # arrays start on pages, in order, without overlap; about 4 bytes per voxel in all
    assert np.all(L.base % L.align == 0) and np.all(L.base[1:] >= L.base[:-1] + L.nbytes[:-1])
    assert L.nbytes[L.names.index("normal")] == 2 * mx * my * mz
    assert [nm for nm, w in zip(L.names, L.writable) if w] == ["shading", "image", "pixel_state", "queues"]
    n = np.diff(tr.offsets)
    composited = tr.samples > 0
    octree_reads = n - access_trace.READS_PER_SAMPLE * tr.samples - composited
    assert np.all(octree_reads >= 0) and np.all(octree_reads[tr.samples > 0] >= 2)
    # the C program's walk reads fewer nodes than the kernel's descents from the top
    assert 0 < octree_reads.sum() < tr.cells_visited.sum()
    # every pixel once, its write into the image
    assert np.array_equal(np.sort(tr.pixel), np.arange(tr.rays))
    assert np.array_equal(tr.write, L.base_of("image") + tr.pixel)
    # the first sample of a ray: its level-0 bit, then per corner its opacity, its normal
    # code and the shade that code indexes, then its depth-cueing factor
    r = int(np.flatnonzero(tr.samples > 0)[0])
    reads = tr.reads(r).astype(np.int64)
    first = int(np.flatnonzero((reads >= L.base_of("opacity")) & (reads < L.base_of("normal")))[0])
    octree = reads[:first]
    assert len(octree) >= 2
    assert np.all((octree >= L.base_of("octree")) & (octree < L.base_of("shading")))
    s = reads[first : first + 24].reshape(8, 3)
    cue = reads[first + 24]
    lo, hi = L.base_of("depth_cue"), L.base_of("depth_cue") + L.nbytes[L.names.index("depth_cue")]
    assert lo <= cue < hi and (cue - lo) % access_trace.DEPTH_CUE_BYTES == 0
    vox = s[:, 0] - L.base_of("opacity")
    offs = np.array([dz * mx * my + dy * mx + dx for dz in (0, 1) for dy in (0, 1) for dx in (0, 1)])
    assert np.array_equal(vox - vox[0], offs)
    assert np.array_equal(s[:, 1], L.base_of("normal") + 2 * vox)
    codes = np.asarray(head2_cref.classified.normal_code).transpose(2, 1, 0).reshape(-1)[vox].astype(np.int64)
    assert np.array_equal(s[:, 2], L.base_of("shading") + codes)
    # the level-0 bit of the sample's cell, in the C program's pyramid: level 0 has the
    # working volume's shape (one bit per voxel, x fastest: octree.c's PYR_ADDRESS)
    x, y, z = vox[0] % mx, vox[0] // mx % my, vox[0] // (mx * my)
    assert octree[-1] == L.base_of("octree") + ((z * my + y) * mx + x) // 8


def test_pyramid_shapes_are_the_c_programs():
    # octree.c: level 0 = the opacity map's shape; each level halves the axes longer than 1,
    # rounding up; 2^(levels-1) >= the longest axis.  head-scaleddown2's inset map:
    assert access_trace.pyramid_shapes((126, 126, 54)) == [
        (126, 126, 54),
        (63, 63, 27),
        (32, 32, 14),
        (16, 16, 7),
        (8, 8, 4),
        (4, 4, 2),
        (2, 2, 1),
        (1, 1, 1),
    ]
    assert access_trace.pyramid_shapes((1, 3, 2)) == [(1, 3, 2), (1, 2, 1), (1, 1, 1)]
    assert access_trace.pyramid_shapes((4, 4, 4)) == [(4, 4, 4), (2, 2, 2), (1, 1, 1)]


def test_replay_without_octree_samples_every_position(head2_cref):
    opts = RenderOptions(octree=False)
    cam = orthographic(head2_cref.shape, 90, -36)
    frame = render(head2_cref, cam, opts)
    tr = access_trace.trace_frame(head2_cref, cam, opts, counters=frame.counters)
    assert tr.cells_visited.sum() == 0 and tr.samples.sum() == frame.work.totals()["samples"]


def test_a_wrong_counter_is_reported(head2_cref):
    frame, _ = _frame_and_trace(head2_cref)
    c = np.array(frame.counters)
    y, x = np.argwhere(c[..., 0] > 3)[0]
    c[y, x, 3] = 1  # pretend the kernel stopped this ray early after 2 samples
    c[y, x, 0] = 2
    cam = orthographic(head2_cref.shape, 90, -36)
    with pytest.raises(RuntimeError, match="differs from the kernel's counters on 1 of"):
        access_trace.trace_frame(head2_cref, cam, counters=c)


def test_pixel_read_and_depth_cue_reads(head2_cref):
    # Trace_Ray (the C program) multiplies each sample by depth_cueing[outz] and, when the
    # ray has any opacity, composites over the pixel's old value before storing it
    _frame, tr = _frame_and_trace(head2_cref)
    L = tr.layout
    img = L.base_of("image")
    cam = orthographic(head2_cref.shape, 90, -36)
    assert L.nbytes[L.names.index("depth_cue")] == access_trace.DEPTH_CUE_BYTES * (cam.kmax + 1)
    lo = L.base_of("depth_cue")
    hi = lo + L.nbytes[L.names.index("depth_cue")]
    for r in np.flatnonzero(tr.samples > 0)[:50]:
        reads = tr.reads(int(r)).astype(np.int64)
        assert reads[-1] == img + tr.pixel[r]  # the last read: the ray's own pixel
        assert np.count_nonzero((reads >= img) & (reads < img + L.nbytes[L.names.index("image")])) == 1
        cues = reads[(reads >= lo) & (reads < hi)]
        assert len(cues) == tr.samples[r]  # one per interpolated sample, in march order
        assert np.all(np.diff(cues) > 0)
    for r in np.flatnonzero(tr.samples == 0)[:50]:  # nothing composited: the pixel is not read
        reads = tr.reads(int(r)).astype(np.int64)
        assert not np.any((reads >= img) & (reads < img + L.nbytes[L.names.index("image")]))


def _c_walk(cells, stop_after, bits, l_top, l_low):
    """Trace_Ray's pyramid walk for one ray, written as the C program is (a reference for
    the vectorised one): ``cells`` (K, 3) the ray's cell at each integer sample position;
    returns the (level, cell) of each pyramid read and the positions interpolated."""

    def node(c, lv):
        return tuple(int(v) >> lv for v in c)

    reads, samples = [], []
    level, k, K = l_top, 0, len(cells)
    while k < K:
        reads.append((level, node(cells[k], level)))
        occ = bits[level][node(cells[k], level)]
        if occ and level > l_low:
            level -= 1
            continue
        j = k
        while j < K and node(cells[j], level) == node(cells[k], level):
            if occ:
                reads.append((0, node(cells[j], 0)))
                if bits[0][node(cells[j], 0)]:
                    samples.append(j)
                    if len(samples) == stop_after:
                        return reads, samples
            j += 1
        if j == K:
            break
        while level < l_top and node(cells[j], level + 1) != node(cells[j - 1], level + 1):
            level += 1
        k = j
    return reads, samples


def test_pyramid_walk_matches_a_scalar_c_walk(head2_cref):
    # every read of 300 rays (some stopped early) against the walk written as the C loop
    from dataclasses import replace

    from volren.kernels.exact import fma

    scene = head2_cref
    frame, tr = _frame_and_trace(scene)
    L = tr.layout
    cam = orthographic(scene.shape, 90, -36)
    opts = RenderOptions()
    start, d, k0, k1, _ = access_trace.kernel_rays(scene, cam, replace(opts, skip_tiles=False), 8)
    c = np.asarray(frame.counters).reshape(-1, 4)
    tree = scene.octree
    l_top = min(access_trace.PYR_HIGHEST_LEVEL, tree.top)
    hi = np.asarray(scene.shape, np.float32) - 1
    from volren.rules import C_CLAMP

    clamp = (hi - np.float32(C_CLAMP)).astype(np.float32)
    rng = np.random.default_rng(0)
    hit = np.flatnonzero(k0[tr.pixel] <= k1[tr.pixel])
    stopped = np.flatnonzero(c[tr.pixel, 3] > 0)
    rays = np.concatenate([rng.choice(hit, 250, replace=False), stopped[:50]])
    for r in rays:
        pix = int(tr.pixel[r])
        ks = np.arange(k0[pix], k1[pix] + 1).astype(np.float32) * np.float32(cam.step)
        pos = [fma(ks, d[pix, ax], np.float32(start[pix, ax])) for ax in range(3)]
        cells = np.stack(
            [
                np.minimum(np.floor(np.clip(pos[ax], 0, clamp[ax])).astype(np.int64), scene.shape[ax] - 2)
                for ax in range(3)
            ],
            axis=1,
        )
        stop_after = int(c[pix, 0]) if c[pix, 3] > 0 else -1
        reads, samples = _c_walk(cells, stop_after, tree.levels, l_top, min(access_trace.PYR_LOWEST_LEVEL, l_top))
        assert len(samples) == tr.samples[r]
        expect = []
        pyramid = access_trace.pyramid_shapes(scene.shape)  # the C program's level shapes
        for lv, (x, y, z) in reads:
            lx, ly, _ = pyramid[lv]
            expect.append(L.base_of("octree") + L.octree_levels[lv] + ((z * ly + y) * lx + x) // 8)
        got = tr.reads(int(r)).astype(np.int64)
        oct_got = got[(got >= L.base_of("octree")) & (got < L.base_of("shading"))]
        assert np.array_equal(oct_got, expect), r


@pytest.mark.parametrize("mode, view", [("head2_cref", "first"), ("head2", "rotated"), ("head2", "perspective")])
def test_replay_rays_are_the_kernels_bit_for_bit(mode, view, request):
    # the replay's ray set-up (volren.replay.kernel_rays: the kernel's own functions over
    # NumPy) against the kernel's frame_rays, every pixel: start, direction, candidate, and
    # the sample range of every candidate
    import jax

    from volren.camera import look_at
    from volren.kernels import march
    from volren.rendering import kernel_inputs

    scene = request.getfixturevalue(mode)
    n = np.asarray(scene.shape, float)
    cam = {
        "first": orthographic(scene.shape, 90, -36),
        "rotated": orthographic(scene.shape, 63, 20),
        "perspective": look_at(scene.shape, eye=(n - 1) / 2 + np.array([0, -2.5 * n[0], 0]), size=40, fov=35),
    }[view]
    opts = RenderOptions(tile=8, devices=1)
    k = kernel_inputs(scene, cam, opts)
    rays = jax.jit(lambda s, v: march.frame_rays(s, v, k.cfg))(k.scene, k.view)
    pixel = np.asarray(rays.pixel)
    real = pixel < cam.n_pixels
    pix = pixel[real]
    start, d, k0, k1, cand = access_trace.kernel_rays(scene, opts.camera_for(cam), opts, 8)
    for ax in range(3):
        assert np.asarray(rays.start[ax])[real].tobytes() == start[pix, ax].tobytes()
        assert np.asarray(rays.direc[ax])[real].tobytes() == d[pix, ax].tobytes()
    assert np.array_equal(np.asarray(rays.candidate)[real], cand[pix])
    traced = np.asarray(rays.candidate)[real]
    assert traced.any()
    assert np.array_equal(np.asarray(rays.k0)[real][traced], k0[pix][traced])
    assert np.array_equal(np.asarray(rays.k1)[real][traced], k1[pix][traced])
