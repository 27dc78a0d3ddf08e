"""Tests of volren.images: sRGB encoding, OpenImageIO round trips, atomic writes,
CIEDE2000 and error statistics.  No jax."""

from __future__ import annotations

import numpy as np
import pytest

from volren import images as I


def _rgba(h=6, w=9, seed=0):
    """A premultiplied linear RGBA image with some fully transparent pixels."""
    rng = np.random.default_rng(seed)
    img = rng.random((h, w, 4)).astype(np.float32)
    img[0, :3, 3] = 0.0
    img[..., :3] *= img[..., 3:]
    return img


def _leftovers(d):
    return sorted(p.name for p in d.iterdir() if ".tmp" in p.name)


def test_srgb8_known_values():
    codes = I.linear_to_srgb8(np.array([-1.0, 0.0, 0.0031308, 0.5, 1.0, 2.0]))
    assert codes.dtype == np.uint8
    assert codes.tolist() == [0, 0, 10, 188, 255, 255]
    back = I.srgb8_to_linear(np.arange(256, dtype=np.uint8))
    assert back.dtype == np.float32 and back[0] == 0.0 and abs(back[-1] - 1.0) < 1e-6
    np.testing.assert_array_equal(I.linear_to_srgb8(back), np.arange(256))  # codes survive


def test_srgb_transfer_functions_match_colour_science():
    """volren's NumPy sRGB curves (there so that writing a PNG needs no colour-science
    import) give colour-science's float64 results bit for bit, around both knees too."""
    import colour

    rng = np.random.default_rng(1)
    knees = np.array([0.0031308, 0.0031308 * 12.92, 0.04045])
    x = np.concatenate(
        [
            np.linspace(0.0, 1.0, 200_001),
            rng.random(200_000),
            np.arange(65536) / 65535.0,
            np.nextafter(knees, 0.0),
            knees,
            np.nextafter(knees, 1.0),
            [-0.5, 1.5],
        ]
    )
    for ours, theirs in (
        (I._eotf_inverse_srgb, colour.models.eotf_inverse_sRGB),
        (I._eotf_srgb, colour.models.eotf_sRGB),
    ):
        a, b = ours(x), np.asarray(theirs(x), dtype=np.float64)
        assert a.dtype == np.float64
        assert np.array_equal(a.view(np.int64), b.view(np.int64)), theirs.__name__


def test_png_round_trip_within_one_code(tmp_path):
    img = _rgba()
    p = tmp_path / "a.png"
    I.write_image(p, img)
    codes = I.linear_to_srgb8(img[..., :3])
    stored = I.read_image(p, linear=False)
    assert stored.shape == (6, 9, 3) and stored.dtype == np.float32
    np.testing.assert_array_equal(np.rint(stored * 255), codes)  # written as encoded codes
    lin = I.read_image(p)  # decoded to linear
    assert np.abs(I.linear_to_srgb8(lin).astype(int) - codes).max() <= 1
    assert _leftovers(tmp_path) == []


def test_png_straight_alpha_round_trip(tmp_path):
    img = _rgba(seed=3)
    p = tmp_path / "a.png"
    I.write_image(p, img, alpha=True)
    back = I.read_image(p)  # premultiplied linear again
    assert back.shape == img.shape
    np.testing.assert_allclose(back[..., 3], img[..., 3], atol=0.5 / 255 + 1e-6)
    assert np.abs(I.linear_to_srgb8(back[..., :3]).astype(int) - I.linear_to_srgb8(img[..., :3])).max() <= 2
    assert np.all(back[0, :3, :3] == 0)  # transparent pixels stay black
    with pytest.raises(ValueError, match="alpha=True"):
        I.write_image(p, img[..., :3], alpha=True)


def test_exr_round_trip_exact(tmp_path):
    img = _rgba(seed=1)
    img[1, 1] = [2.5, -0.25, 1e-7, 1.0]  # out of [0, 1] values survive too
    p = tmp_path / "a.exr"
    I.write_image(p, img)
    back = I.read_image(p)
    assert back.dtype == np.float32 and back.shape == img.shape
    np.testing.assert_array_equal(back, img)


def test_tiff_is_16_bit(tmp_path):
    img = _rgba(seed=2)
    p = tmp_path / "a.tif"
    I.write_image(p, img)
    stored = I.read_image(p, linear=False)
    np.testing.assert_allclose(stored, I.linear_to_srgb(img[..., :3]), atol=0.5 / 65535 + 1e-6)


def test_write_gray8_as_is(tmp_path):
    codes = (np.arange(35).reshape(5, 7) * 7).astype(np.uint8)
    p = tmp_path / "g.png"
    I.write_gray8(p, codes)
    back = I.read_image(p, linear=False)
    assert back.shape == (5, 7, 1)
    np.testing.assert_array_equal(np.rint(back[..., 0] * 255), codes)
    with pytest.raises(ValueError, match="uint8"):
        I.write_gray8(p, codes.astype(np.float32))


def test_atomic_write_failures_keep_old_file(tmp_path, monkeypatch):
    p = tmp_path / "keep.png"
    I.write_image(p, _rgba())
    before = p.read_bytes()
    # bad data shape: refused before anything is written
    with pytest.raises(ValueError, match="shape"):
        I.write_image(p, np.zeros((4, 4, 2), np.float32))
    with pytest.raises(ValueError, match="non-finite"):
        I.write_image(p, np.full((4, 4, 3), np.nan, np.float32))
    assert p.read_bytes() == before and _leftovers(tmp_path) == []

    # a failure half-way through the write: the partial temp file is removed
    def broken(target, tmp, pixels, **kw):
        tmp.write_bytes(b"\x89PNG partial")
        raise I.ImageWriteError(f"cannot write {target}: disk full (simulated)")

    monkeypatch.setattr(I, "_oiio_write", broken)
    with pytest.raises(I.ImageWriteError, match="simulated"):
        I.write_image(p, _rgba(seed=5))
    assert p.read_bytes() == before and _leftovers(tmp_path) == []
    monkeypatch.undo()

    # OIIO itself failing (folder does not exist): a clear error, nothing left behind
    with pytest.raises(I.ImageWriteError, match="no-such-dir"):
        I.write_image(tmp_path / "no-such-dir" / "x.exr", _rgba())
    assert _leftovers(tmp_path) == []


def test_unknown_extension():
    with pytest.raises(ValueError) as e:
        I.write_image("out.jpg", _rgba())
    for ext in (".png", ".exr", ".tif"):
        assert ext in str(e.value)


def test_ciede2000():
    img = _rgba()
    de = I.ciede2000(img, img)
    assert de.shape == (6, 9) and np.all(de == 0)
    bw = I.ciede2000(np.zeros((2, 3, 3)), np.ones((2, 3, 3)))
    np.testing.assert_allclose(bw, 100.0, atol=1e-3)
    grey = I.ciede2000(np.full((1, 1), 0.2), np.full((1, 1, 3), 0.2))  # grey is replicated
    assert grey[0, 0] == 0
    with pytest.raises(ValueError, match="shapes differ"):
        I.ciede2000(np.zeros((2, 2, 3)), np.zeros((2, 3, 3)))


def test_error_stats():
    ref = _rgba()
    same = I.error_stats(ref, ref)
    assert set(same) == {"ciede2000_mean", "ciede2000_p99", "ciede2000_max", "rmse", "max_abs", "pixels"}
    assert all(isinstance(v, float) for v in same.values())
    assert same["ciede2000_mean"] == same["rmse"] == same["max_abs"] == 0.0 and same["pixels"] == 54
    test = ref.copy()
    test[2, 3, :3] += 0.1
    s = I.error_stats(test, ref)
    assert s["max_abs"] == pytest.approx(0.1, abs=1e-6)
    assert s["rmse"] == pytest.approx(np.sqrt(3 * 0.01 / (54 * 3)), rel=1e-4)
    assert 0 < s["ciede2000_mean"] <= s["ciede2000_p99"] <= s["ciede2000_max"]


def test_to_display():
    img = _rgba()
    g = I.to_display(img, "grey")
    assert g.shape == (6, 9, 3) and g.dtype == np.float32
    np.testing.assert_allclose(g[..., 0], img[..., :3].mean(axis=2), rtol=1e-6)
    np.testing.assert_array_equal(g[..., 0], g[..., 2])
    np.testing.assert_array_equal(I.to_display(img, "colour"), img[..., :3])
    with pytest.raises(ValueError, match="mode"):
        I.to_display(img, "sepia")
