"""volren.accesses: the host replay of the kernel's march and the access traces it gives.

The replay must reach exactly the positions the kernel reached: its per-ray sample, octree
visit and leap counts are compared with the kernel's per-pixel counters on every ray.
"""

import numpy as np
import pytest

from volren import RenderOptions, accesses, render
from volren.camera import orthographic


def _frame_and_trace(scene):
    cam = orthographic(scene.shape, 90, -36)
    frame = render(scene, cam)
    tr = accesses.trace_frame(scene, cam, counters=frame.counters, check=False)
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
    frame, tr = _frame_and_trace(head2_cref)
    L = tr.layout
    mx, my, mz = head2_cref.shape
    # arrays start on pages, in order, without overlap; about 4 bytes per voxel in all
    assert np.all(L.base % L.align == 0) and np.all(L.base[1:] >= L.base[:-1] + L.nbytes[:-1])
    assert L.nbytes[L.names.index("normal")] == 2 * mx * my * mz
    assert [nm for nm, w in zip(L.names, L.writable) if w] == ["shading", "image", "pixel_state", "queues"]
    top = head2_cref.octree.top
    n = np.diff(tr.offsets)
    composited = tr.samples > 0
    assert np.array_equal(n, tr.cells_visited + accesses.READS_PER_SAMPLE * tr.samples + composited)
    # every pixel once, its write into the image
    assert np.array_equal(np.sort(tr.pixel), np.arange(tr.rays))
    assert np.array_equal(tr.write, L.base_of("image") + tr.pixel)
    # the first sample of a ray: the octree descent to level 0, then per corner its
    # opacity, its normal code and the shade that code indexes
    r = int(np.flatnonzero((tr.samples > 0) & (tr.cells_skipped == 0))[0])
    reads = tr.reads(r).astype(np.int64)
    octree = reads[: top + 1]
    assert np.all((octree >= L.base_of("octree")) & (octree < L.base_of("shading")))
    s = reads[top + 1: top + 1 + 24].reshape(8, 3)
    cue = reads[top + 1 + 24]  # then the depth-cueing factor of the sample's index
    lo, hi = L.base_of("depth_cue"), L.base_of("depth_cue") + L.nbytes[L.names.index("depth_cue")]
    assert lo <= cue < hi and (cue - lo) % accesses.DEPTH_CUE_BYTES == 0
    vox = s[:, 0] - L.base_of("opacity")
    offs = np.array([dz * mx * my + dy * mx + dx for dz in (0, 1) for dy in (0, 1) for dx in (0, 1)])
    assert np.array_equal(vox - vox[0], offs)
    assert np.array_equal(s[:, 1], L.base_of("normal") + 2 * vox)
    codes = np.asarray(head2_cref.classified.normal_code).transpose(2, 1, 0).reshape(-1)[vox].astype(np.int64)
    assert np.array_equal(s[:, 2], L.base_of("shading") + codes)
    # the level-0 bit of the sample's cell
    x, y, z = vox[0] % mx, vox[0] // mx % my, vox[0] // (mx * my)
    lx, ly, _ = head2_cref.octree.levels[0].shape
    assert octree[-1] == L.base_of("octree") + ((z * ly + y) * lx + x) // 8


def test_replay_without_octree_samples_every_position(head2_cref):
    opts = RenderOptions(octree=False)
    cam = orthographic(head2_cref.shape, 90, -36)
    frame = render(head2_cref, cam, opts)
    tr = accesses.trace_frame(head2_cref, cam, opts, counters=frame.counters)
    assert tr.cells_visited.sum() == 0 and tr.samples.sum() == frame.work.totals()["samples"]


def test_a_wrong_counter_is_reported(head2_cref):
    frame, _ = _frame_and_trace(head2_cref)
    c = np.array(frame.counters)
    y, x = np.argwhere(c[..., 0] > 3)[0]
    c[y, x, 3] = 1  # pretend the kernel stopped this ray early after 2 samples
    c[y, x, 0] = 2
    cam = orthographic(head2_cref.shape, 90, -36)
    with pytest.raises(RuntimeError, match="differs from the kernel's counters on 1 of"):
        accesses.trace_frame(head2_cref, cam, counters=c)


def test_pixel_read_and_depth_cue_reads(head2_cref):
    # Trace_Ray (the C program) multiplies each sample by depth_cueing[outz] and, when the
    # ray has any opacity, composites over the pixel's old value before storing it
    frame, tr = _frame_and_trace(head2_cref)
    L = tr.layout
    img = L.base_of("image")
    cam = orthographic(head2_cref.shape, 90, -36)
    assert L.nbytes[L.names.index("depth_cue")] == accesses.DEPTH_CUE_BYTES * (cam.kmax + 1)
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
