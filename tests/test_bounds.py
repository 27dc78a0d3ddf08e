"""Issue 21, item 4: work bounded by what the output needs.  Every option, camera or record
field that sizes an allocation is checked against what the output (or the record itself)
implies, or bounded by a documented budget, with an error naming it."""

from __future__ import annotations

import hashlib
import time

import numpy as np
import pytest

from volren import kernels, prepare
from volren.adaptive import AdaptiveOptions, AdaptiveTrace, largest_wmax, render_adaptive
from volren.camera import orthographic
from volren.density import MAX_SPLAT_CELLS, density_from_atoms, density_from_pdb, pdb_grid
from volren.errors import OptionsError, RecordError, VolumeError
from volren.phantoms import phantom_head
from volren.rendering import RenderOptions, kernel_inputs, largest_tile
from volren.tilework import TileWork, tile_grid
from volren.volume import data_dir


@pytest.fixture(scope="module")
def small():
    """A 24 x 24 x 20 head phantom and its 35 x 35 reference view (cheap: nothing here runs a kernel)."""
    scene = prepare(phantom_head((24, 24, 20)))
    return scene, orthographic(scene.shape)


# -- options that size the kernel's allocations --------------------------------------------------
def test_tile_beyond_the_image_is_refused_naming_the_largest(small):
    scene, cam = small
    side = max(cam.width, cam.height)
    assert largest_tile(cam) == side and largest_tile(cam, 8) == -(-side // 8) * 8
    kernel_inputs(scene, cam, RenderOptions(tile=side))  # one tile covering the image: fine
    # the probe's --tile 1000 on a small image sized a pool of 64 x 1000^2 slots (13 GB)
    with pytest.raises(OptionsError, match=rf"tile \(--tile\) 1000 .* largest useful tile is {side}\b"):
        kernel_inputs(scene, cam, RenderOptions(tile=1000))
    with pytest.raises(OptionsError, match="largest useful tile"):
        kernel_inputs(scene, cam, RenderOptions(tile=side + 1))


def test_adaptive_wmax_and_tile_beyond_the_image_are_refused(small):
    scene, cam = small
    top = largest_wmax(cam)  # the smallest power of two that spans the image's 35 pixels: 64
    assert cam.width == 35 and top == 64
    tile = largest_tile(cam, top)
    with pytest.raises(OptionsError, match=rf"wmax \(--wmax\) {2 * top} .* largest useful wmax is {top}"):
        render_adaptive(scene, cam, RenderOptions(tile=2 * tile), AdaptiveOptions(wmax=2 * top))
    # the adaptive tile may be rounded up to wmax (the tile must be a multiple of it), no more
    kernel_inputs(scene, cam, RenderOptions(tile=tile), tile_multiple=top)
    with pytest.raises(OptionsError, match="largest useful tile"):
        render_adaptive(scene, cam, RenderOptions(tile=2 * tile), AdaptiveOptions(wmax=top))


def test_pool_is_bounded_by_the_pixels_whatever_batch_tiles(small):
    scene, cam = small
    # batch_tiles has no bound of its own: 10^6 tiles of 64 pixels asked 64 million slots
    cfg = kernel_inputs(scene, cam, RenderOptions(batch_tiles=10**6, devices=1)).cfg
    assert cfg.slots == kernels.pool_size(cfg.n_local) <= cam.n_pixels + 8 * 8 * cfg.n_tiles
    # a pool the image fills is left as it is
    assert kernel_inputs(scene, cam, RenderOptions(batch_tiles=1, devices=1)).cfg.slots == 64


def test_block_projection_in_bounded_chunks_gives_the_same_ranges(small, monkeypatch):
    """A wide footprint (large image, small tile) projects fewer blocks a step, and the
    per-tile sample ranges do not change (min / max of the same blocks)."""
    from volren.kernels import blocks as B

    scene, _ = small
    cam = orthographic(scene.shape, size=256)
    k = kernel_inputs(scene, cam, RenderOptions(tile=2, devices=1))
    cfg = k.cfg
    args = (
        k.scene.blocks,
        cfg.block_size,
        k.view.cam._asdict(),
        cfg.vol_shape,
        cfg.width,
        cfg.height,
        cfg.tile,
        cfg.footprint,
    )
    assert cfg.footprint**2 * k.scene.blocks.shape[0] > 3 * cfg.footprint**2
    whole = [np.asarray(a) for a in B.project_blocks(*args)]
    monkeypatch.setattr(B, "PROJECT_PAIRS", 3 * cfg.footprint**2)  # 3 blocks a step: a ragged last chunk
    chunked = [np.asarray(a) for a in B.project_blocks(*args)]
    for a, b in zip(whole, chunked):
        np.testing.assert_array_equal(a, b)
    assert np.isfinite(whole[0]).any()
    # the host replay's projection (volren.replay) is this function in NumPy: the same ranges
    host = B.project_blocks(np.asarray(k.scene.blocks), *args[1:], xp=np)
    for a, b in zip(whole, host):
        assert a.dtype == b.dtype and a.tobytes() == np.asarray(b).tobytes()


# -- volren's readers: sizing fields checked against the record ----------------------------------
def _tilework(tile=8, shape=(20, 28)) -> TileWork:
    grid = tile_grid(shape, tile)
    ys, xs = np.arange(grid[0]) * tile, np.arange(grid[1]) * tile
    cast = np.minimum(tile, shape[0] - ys)[:, None] * np.minimum(tile, shape[1] - xs)[None, :]
    z = np.zeros(grid, np.int64)
    return TileWork(
        tile=tile,
        image_shape=shape,
        rays_cast=cast,
        rays_traced=cast.copy(),
        pixels_interpolated=z,
        rays_hit=z,
        samples=z,
        cells_visited=z,
        cells_skipped=z,
        rays_early=z,
        shading_entries=7938,
    )


@pytest.mark.parametrize(
    "change, field",
    [
        (dict(image_shape=np.array([2000, 28])), "rays_cast"),  # counters of another grid
        (dict(image_shape=np.array([1 << 40, 28])), "image_shape"),
        (dict(tile=np.int64(1 << 40)), "tile"),
        (dict(tile=np.int64(4)), "rays_cast"),
        (dict(rays_cast=np.full((3, 4), 1 << 30)), "rays_cast"),  # not the tiles' pixels
        (dict(extra_cycles_direct=np.zeros((7, 7))), "extra_cycles_direct"),
    ],
)
def test_tilework_record_fields_checked_against_each_other(tmp_path, change, field):
    path = tmp_path / "frame.npz"
    tw = _tilework()
    tw.save(path)
    assert TileWork.load(path).image_shape == (20, 28)
    np.savez(path, **{**tw.arrays(), **change})
    with pytest.raises(RecordError, match=f"frame.npz: {field}"):
        TileWork.load(path)


def _trace(w=6, h=5, wmax=4, tile=8) -> AdaptiveTrace:
    xy = np.array([[x, y] for y in range(0, h, wmax) for x in range(0, w, wmax)])
    from volren.adaptive import region_corners

    R = len(xy)
    px = lambda dt: np.zeros((h, w), dt)  # noqa: E731
    return AdaptiveTrace(
        wmax=wmax,
        tile=tile,
        width=w,
        height=h,
        region_size=np.full(R, wmax, np.int32),
        region_xy=xy.astype(np.int32),
        region_tile=np.zeros(R, np.int32),
        region_corners=region_corners(xy, wmax, w, h),
        region_split=np.zeros(R, bool),
        region_parent=np.full(R, -1),
        traced=px(bool),
        traced_level=px(np.int8) - 1,
        samples=px(np.int32),
        cells_visited=px(np.int32),
        cells_skipped=px(np.int32),
        colour=np.zeros((h, w, 4), np.float32),
    )


@pytest.mark.parametrize(
    "change, field",
    [
        (dict(width=np.int64(1 << 40)), "width"),
        (dict(height=np.int64(5000)), "traced"),  # per-pixel arrays of another image
        (dict(wmax=np.int64(3)), "wmax"),
        (dict(tile=np.int64(1 << 40)), "tile"),
        (dict(region_size=np.full(3, 4)), "region_xy"),  # one row per region in every array
        (dict(region_corners=np.full((2, 4), 10**9)), "region_corners"),
        (dict(colour=np.zeros((5, 6, 3), np.float32)), "colour"),
    ],
)
def test_adaptive_trace_record_fields_checked_against_each_other(tmp_path, change, field):
    path = tmp_path / "trace.npz"
    tr = _trace()
    tr.save(path)
    assert AdaptiveTrace.load(path).width == 6
    np.savez(path, **{**tr.arrays(), **change})
    with pytest.raises(RecordError, match=f"trace.npz: {field}"):
        AdaptiveTrace.load(path)


# -- density maps: the splat's work bounded for any atom placement --------------------------------
def _old_density(xyz, zs, shape, sigma=1.0, margin=3.0) -> np.ndarray:
    """The splat as it was before the bound, for the exact comparison."""
    origin, step = pdb_grid(xyz, shape, margin)
    rho = np.zeros(shape)
    coords = [origin[a] + step[a] * np.arange(shape[a]) for a in range(3)]
    lo = np.clip(np.ceil((xyz - 3 * sigma - origin) / step), 0, np.array(shape) - 1).astype(np.int64)
    hi = np.clip(np.floor((xyz + 3 * sigma - origin) / step), 0, np.array(shape) - 1).astype(np.int64) + 1
    k = 1.0 / (2.0 * sigma * sigma)
    for p, z, a, b in zip(xyz, zs, lo, hi):
        gx = np.exp(-((coords[0][a[0] : b[0]] - p[0]) ** 2) * k) * float(z)
        gy = np.exp(-((coords[1][a[1] : b[1]] - p[1]) ** 2) * k)
        gz = np.exp(-((coords[2][a[2] : b[2]] - p[2]) ** 2) * k)
        rho[a[0] : b[0], a[1] : b[1], a[2] : b[2]] += gx[:, None, None] * gy[None, :, None] * gz[None, None, :]
    return np.clip(np.rint(rho * (255.0 / rho.max())), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("n", [1000, 3000])
def test_packed_atoms_are_refused_at_once(n):
    """Atoms within 1 A make a 7 A grid box, so each atom's +-3 sigma covers most of the
    grid: 1,000 atoms took 22 s, 3,000 84 s; now the cost is known first and refused."""
    xyz = np.random.default_rng(n).uniform(0.0, 1.0, (n, 3))
    t0 = time.perf_counter()
    with pytest.raises(VolumeError, match=rf"{n} atoms .* above the limit of {MAX_SPLAT_CELLS}"):
        density_from_atoms(xyz, np.full(n, 6))
    assert time.perf_counter() - t0 < 0.5


def test_splat_budget_and_grid_limit_are_settable(monkeypatch):
    xyz = np.random.default_rng(1).uniform(0.0, 1.0, (20, 3))
    monkeypatch.setenv("VOLREN_MAX_SPLAT_CELLS", "1000")
    with pytest.raises(VolumeError, match="VOLREN_MAX_SPLAT_CELLS"):
        density_from_atoms(xyz, np.full(20, 6), shape=(20, 20, 20))
    monkeypatch.delenv("VOLREN_MAX_SPLAT_CELLS")
    # the grid itself: float64 cells while it is summed
    with pytest.raises(VolumeError, match=r"shape .* above the limit"):
        density_from_atoms(xyz, np.full(20, 6), shape=(4096, 4096, 4096))


def test_spread_atoms_keep_their_exact_density():
    rng = np.random.default_rng(7)
    xyz = rng.uniform(0.0, 30.0, (200, 3))
    zs = rng.choice([6, 7, 8, 16], 200)
    shape = (60, 50, 40)
    np.testing.assert_array_equal(density_from_atoms(xyz, zs, shape).data, _old_density(xyz, zs, shape))


UBI = data_dir() / "1ubi.pdb"


@pytest.mark.skipif(not UBI.is_file(), reason=f"shared data file {UBI} is absent")
def test_1ubi_density_is_bit_identical():
    v = density_from_pdb(UBI, shape=(300, 300, 91))
    digest = hashlib.sha256(np.ascontiguousarray(v.data).tobytes()).hexdigest()
    assert digest == "a0e1492701231ace4abfe73288e1914a663ff43283ce948c106afe232074b08a"


def test_the_papers_tile_is_accepted_on_images_smaller_than_it():
    """A 5 x 5 image at the default 8 x 8 tile (its pool is 64 pixels whatever the image):
    accepted; one pixel more than both is not."""
    from types import SimpleNamespace

    from volren.rendering import PAPER_TILE, check_tile

    cam = SimpleNamespace(width=5, height=5)
    check_tile(RenderOptions(tile=PAPER_TILE), cam)
    check_tile(RenderOptions(tile=6), cam)
    with pytest.raises(OptionsError, match="largest useful tile is 8"):
        check_tile(RenderOptions(tile=PAPER_TILE + 1), cam)
