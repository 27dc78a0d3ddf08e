"""FrameWork: from TileWork-like objects, from TileWork's .npz, synthetic frames."""

import sys
from types import SimpleNamespace

import numpy as np
import pytest

from dashsim import FrameWork, simulate, synthetic_head
from dashsim.work import COUNTERS

GRID = (3, 4)  # image 20 x 30 with tile 8


def _tilework_like(seed=0, **over):
    rng = np.random.default_rng(seed)
    d = dict(
        tile=8, image_shape=(20, 30), shading_entries=7938, extra={"pixels_interpolated": rng.integers(0, 9, GRID)}
    )
    for k in COUNTERS:
        d[k] = rng.integers(0, 100, GRID)
    d.update(over)
    return SimpleNamespace(**d)


def _save_like_tilework(tw, path):
    # TileWork.save's layout (volren/tilework.py), written here without importing volren
    arrays = {k: np.asarray(getattr(tw, k)) for k in COUNTERS}
    arrays.update({"extra_" + k: v for k, v in tw.extra.items()})
    np.savez(path, tile=tw.tile, image_shape=np.asarray(tw.image_shape), shading_entries=tw.shading_entries, **arrays)


def test_from_duck_typed_tilework():
    tw = _tilework_like()
    fw = FrameWork.load(tw)
    assert fw.grid == GRID and fw.tile == 8 and fw.image_shape == (20, 30)
    assert fw.shading_entries == 7938
    for k in COUNTERS:
        assert fw.counts[k].dtype == np.int64
        np.testing.assert_array_equal(fw.counts[k], getattr(tw, k))
    np.testing.assert_array_equal(fw.count("pixels_interpolated"), tw.extra["pixels_interpolated"])
    assert fw.adaptive and (fw.cycles == 0).all()
    assert FrameWork.load(fw) is fw


def test_from_npz_matches_the_object(tmp_path):
    tw = _tilework_like(1)
    path = tmp_path / "frame.npz"
    _save_like_tilework(tw, path)
    a, b = FrameWork.load(tw), FrameWork.load(path)
    assert b.name == "frame"
    assert a.totals() == b.totals()
    ra, rb = simulate(a, 4), simulate(str(path), 4)
    assert ra.frame_cycles == rb.frame_cycles


def test_save_round_trip_keeps_direct_cycles(tmp_path):
    w = FrameWork.from_cycles(np.arange(12).reshape(3, 4), tile=4)
    w.save(tmp_path / "w.npz")
    back = FrameWork.load(tmp_path / "w.npz")
    np.testing.assert_array_equal(back.cycles, w.cycles)
    assert "cycles_direct" not in back.counts


def test_bad_records_are_rejected(tmp_path):
    with pytest.raises(TypeError, match="no counter 'rays_hit'"):
        FrameWork.load(SimpleNamespace(tile=8, image_shape=(8, 8), rays_cast=np.ones((1, 1))))
    with pytest.raises(ValueError, match="does not match the tile grid"):
        FrameWork.load(_tilework_like(samples=np.ones((2, 2), int)))
    with pytest.raises(ValueError, match=">= 0"):
        FrameWork.load(_tilework_like(samples=-np.ones(GRID, int)))
    with pytest.raises(ValueError, match="integers"):
        FrameWork.from_cycles(np.full((2, 2), 0.5))
    with pytest.raises(FileNotFoundError, match="no TileWork record"):
        FrameWork.load(tmp_path / "missing.npz")
    np.savez(tmp_path / "other.npz", a=np.ones(3))
    with pytest.raises(ValueError, match=r"not a TileWork .npz"):
        FrameWork.load(tmp_path / "other.npz")


def test_coarsen_sums_blocks_and_handles_ragged_edges():
    w = FrameWork.from_cycles(np.arange(15).reshape(3, 5), tile=4, image_shape=(11, 18))
    c = w.coarsen(2)
    assert c.tile == 8 and c.grid == (2, 3)
    assert c.cycles.tolist() == [[0 + 1 + 5 + 6, 2 + 3 + 7 + 8, 4 + 9], [10 + 11, 12 + 13, 14]]
    assert w.at_tile(4) is w and w.at_tile(8).grid == (2, 3)
    with pytest.raises(ValueError, match="not a multiple"):
        w.at_tile(6)


def test_synthetic_head_matches_the_c_reference_counts():
    h = synthetic_head()
    t = h.totals()
    assert h.grid == (53, 53) and h.image_shape == (423, 423)
    assert t["rays_cast"] == 178_929 and t["samples"] == 729_333 and t["tiles"] == 2809
    s = h.count("samples")
    assert s[0, 0] == 0 and s[26, 26] > 0  # empty corner, occupied centre
    assert s[26, 2:8].max() > s[26, 20:33].mean()  # heavier at the rim than inside
    # the same frame from 4 x 4 tiles, coarsened, equals the 8 x 8 synthesis
    h4 = synthetic_head(tile=4)
    np.testing.assert_array_equal(h4.coarsen(2).count("samples"), s)


def test_the_renderers_own_tilework_record(tmp_path, monkeypatch):
    """volren/tilework.py's TileWork (loaded from its file: the volren package needs jax)."""
    import importlib.util
    from pathlib import Path

    src = Path(__file__).resolve().parents[1] / "volren" / "tilework.py"
    if not src.exists():
        pytest.skip("volren/tilework.py not present")
    spec = importlib.util.spec_from_file_location("_tilework_for_dashsim_test", src)
    mod = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, mod)  # dataclasses look their module up
    try:
        spec.loader.exec_module(mod)
    except ImportError as e:  # it grew a dependency on the rest of volren
        pytest.skip(f"tilework.py no longer loads on its own: {e}")
    rng = np.random.default_rng(7)
    kw = {k: rng.integers(0, 50, GRID) for k in mod.COUNTERS}
    tw = mod.TileWork(tile=8, image_shape=(20, 30), shading_entries=7938, **kw)
    tw.save(tmp_path / "tw.npz")
    a, b = FrameWork.load(tw), FrameWork.load(tmp_path / "tw.npz")
    assert a.totals() == b.totals()
    t = tw.totals()
    for k in mod.COUNTERS:
        assert a.totals()[k] == t[k]
    assert simulate(a, 3).frame_cycles == simulate(b, 3).frame_cycles
