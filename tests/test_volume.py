"""Tests of volren.volume: .den/.npy/raw readers, validation, phantoms, resampling,
density maps from PDB files, data sets.  Pure NumPy/SciPy (no jax)."""

from __future__ import annotations

import struct
import time
from pathlib import Path

import numpy as np
import pytest
import scipy.ndimage

from volren import density as D
from volren import formats as F
from volren import phantoms as P
from volren import volume as V
from volren.volume import Volume, VolumeFormatError

DATA = V.data_dir()
HEAD2 = DATA / "head-scaleddown2.den"
HEAD4 = DATA / "head-scaleddown4.den"
PDB = DATA / "1ubi.pdb"


def _need(path: Path) -> None:
    if not path.is_file():
        pytest.skip(f"shared data file {path} not found (set VOLREN_DATA to the folder that holds it)")


def _den_bytes(map_len=(4, 3, 5), *, version=1, map_length=None, body=None, lens=None) -> bytes:
    """A .den file with a controllable header, for the validation tests."""
    nx, ny, nz = map_len
    n = nx * ny * nz
    L = tuple(map_len) if lens is None else tuple(lens)
    mins, maxs = (0, 0, 0), tuple(max(v - 1, 0) for v in L)
    fields = [
        version,
        *mins,
        *maxs,
        *L,
        *mins,
        *maxs,
        *L,
        *mins,
        *maxs,
        *map_len,
        0,
        n if map_length is None else map_length,
    ]
    header = struct.pack("<29hi", *fields)
    return header + (bytes(range(256)) * (n // 256 + 1))[:n] if body is None else header + body


# --------------------------------------------------------------------------- Volume


def test_volume_validation_and_readonly():
    v = Volume(np.zeros((3, 4, 5), np.uint8), name="z")
    assert v.shape == (3, 4, 5) and v.spacing == (1.0, 1.0, 1.0) and v.kind == "ct"
    with pytest.raises(ValueError):
        v.data[0, 0, 0] = 1  # read-only view: a cached volume cannot be changed in place
    src = np.zeros((3, 3, 3), np.uint8)
    Volume(src)
    assert src.flags.writeable  # the caller's own array is left alone
    with pytest.raises(ValueError, match="3-D"):
        Volume(np.zeros((3, 3), np.uint8))
    with pytest.raises(ValueError, match=">= 3"):
        Volume(np.zeros((3, 2, 3), np.uint8))
    with pytest.raises(ValueError, match="spacing"):
        Volume(np.zeros((3, 3, 3), np.uint8), spacing=(1.0, 0.0, 1.0))
    with pytest.raises(ValueError, match="kind"):
        Volume(np.zeros((3, 3, 3), np.uint8), kind="mri")


def test_volume_rejects_nan_and_inf_with_count_and_index():
    d = np.zeros((4, 4, 4), np.float32)
    d[1, 2, 3] = np.nan
    d[2, 0, 0] = np.inf
    d[3, 3, 3] = np.nan
    with pytest.raises(ValueError) as e:
        Volume(d, name="bad")
    msg = str(e.value)
    assert "3 non-finite" in msg and "2 NaN" in msg and "1 inf" in msg and "(1, 2, 3)" in msg


# --------------------------------------------------------------------------- .den


def test_den_round_trip_and_byte_order(tmp_path):
    rng = np.random.default_rng(1)
    data = rng.integers(0, 256, size=(5, 6, 7), dtype=np.uint8)
    p = tmp_path / "v.den"
    F.write_den(p, Volume(data))
    raw = p.read_bytes()
    assert len(raw) == 62 + data.size
    # voxel (x, y, z) is at byte 62 + ((z * ny) + y) * nx + x
    x, y, z = 4, 1, 6
    assert raw[62 + ((z * 6) + y) * 5 + x] == data[x, y, z]
    v = F.read_den(p)
    assert v.shape == (5, 6, 7) and v.data.dtype == np.uint8 and v.name == "v"
    np.testing.assert_array_equal(v.data, data)
    h = F.read_den_header(p)
    assert h.version == 1 and h.map_len == (5, 6, 7) and h.map_length == 210
    assert list(tmp_path.iterdir()) == [p]  # atomic write left no temp file


def test_write_den_rejects_non_uint8(tmp_path):
    with pytest.raises(ValueError, match="uint8"):
        F.write_den(tmp_path / "f.den", np.zeros((3, 3, 3), np.float32))


@pytest.mark.parametrize(
    "kw, words",
    [
        (dict(version=2), ["version 2"]),
        (dict(map_length=59), ["map_length mismatch", "59", "60"]),
        (dict(map_len=(4, 0, 5), lens=(4, 3, 5), body=b""), ["non-positive", "map_len"]),
        (dict(lens=(4, -3, 5)), ["non-positive", "orig_len"]),
    ],
)
def test_den_header_errors(tmp_path, kw, words):
    p = tmp_path / "bad.den"
    p.write_bytes(_den_bytes(**kw))
    with pytest.raises(VolumeFormatError) as e:
        F.read_den(p)
    msg = str(e.value)
    assert str(p) in msg
    for w in words:
        assert w in msg, msg


def test_den_truncated_and_trailing(tmp_path):
    good = _den_bytes((4, 3, 5))
    p = tmp_path / "t.den"
    p.write_bytes(good[:-7])
    with pytest.raises(
        VolumeFormatError, match=r"truncated: header says 60 voxels, file holds 53 bytes after the header"
    ):
        F.read_den(p)
    p.write_bytes(good + b"\0\0")
    with pytest.raises(VolumeFormatError, match=r"trailing bytes.*2 extra"):
        F.read_den(p)
    p.write_bytes(good[:30])
    with pytest.raises(VolumeFormatError, match=r"truncated header.*30 bytes"):
        F.read_den(p)
    assert isinstance(VolumeFormatError("x"), ValueError)


def test_real_den_files_load():
    _need(HEAD2)
    _need(HEAD4)
    v2 = F.read_den(HEAD2)
    v4 = F.read_den(HEAD4)
    assert v2.shape == (128, 128, 56) and v2.data.dtype == np.uint8
    assert v4.shape == (64, 64, 28) and v4.data.dtype == np.uint8
    assert F.read_den_header(HEAD2).map_length == 128 * 128 * 56
    # A CT head: mostly air and soft tissue, some bone above the opacity threshold.
    assert 0.01 < (v2.data > 135).mean() < 0.2
    assert V.dataset("head-scaleddown4").shape == (64, 64, 28)


# --------------------------------------------------------------------------- .npy and raw


def test_read_raw_orders_and_size_check(tmp_path):
    rng = np.random.default_rng(2)
    data = rng.integers(0, 60000, size=(4, 5, 6), dtype=np.uint16)
    p = tmp_path / "v.raw"
    data.transpose(2, 1, 0).astype("<u2").tofile(p)  # x fastest
    v = F.read_raw(p, (4, 5, 6), "<u2")
    np.testing.assert_array_equal(v.data, data)
    assert v.data.dtype == np.uint16
    q = tmp_path / "c.raw"
    data.astype("<u2").tofile(q)  # z fastest
    np.testing.assert_array_equal(F.read_raw(q, (4, 5, 6), "<u2", order="zyx").data, data)
    with pytest.raises(VolumeFormatError, match=r"needs 120 bytes, file holds 240"):
        F.read_raw(p, (4, 5, 6), np.uint8)
    with pytest.raises(VolumeFormatError, match=str(p)):
        F.read_raw(p, (4, 5, 7), "<u2")
    with pytest.raises(TypeError, match="shape"):
        V.load(str(p))


def test_read_npy_and_nan(tmp_path):
    d = np.arange(60, dtype=np.float32).reshape(3, 4, 5)
    p = tmp_path / "a.npy"
    np.save(p, d)
    v = V.load(str(p))
    np.testing.assert_array_equal(v.data, d)
    d[0, 1, 2] = np.nan
    np.save(p, d)
    with pytest.raises(ValueError, match=r"1 non-finite.*\(0, 1, 2\)"):
        F.read_npy(p)


# --------------------------------------------------------------------------- phantoms


def test_phantom_head():
    v = P.phantom_head()
    assert v.shape == (128, 128, 112) and v.data.dtype == np.uint8 and v.kind == "ct"
    d = v.data
    np.testing.assert_array_equal(d, P.phantom_head().data)  # deterministic
    body = d > 20
    soft = (d >= 40) & (d <= 80)
    bone = d >= 180
    assert soft.sum() > 3 * bone.sum() > 0  # mostly soft tissue, transparent under CT classification
    assert 180 <= np.percentile(d[bone], 50) <= 230 and d.max() <= 240
    # Air at the volume's edge, the head well inside it.
    assert d[0].max() < 20 and d[-1].max() < 20 and d[:, 0].max() < 20 and d[:, :, 0].max() < 20
    # Cavities: air enclosed by the head (sinuses, nasal cavity, airway) exists.
    filled = scipy.ndimage.binary_fill_holes(body)
    assert (filled & ~body).sum() > 100
    # The brain (~60) is enclosed by the skull: the centre slice's centre is brain.
    assert 50 <= d[64, 64, 40] <= 70
    assert P.phantom_head((64, 64, 56)).shape == (64, 64, 56)


def test_phantom_orientation_counts_per_axis():
    v = P.phantom_orientation()
    assert v.shape == (64, 64, 64) and v.data.dtype == np.uint8
    assert set(np.unique(v.data)) == {0, 200}
    lab, n = scipy.ndimage.label(v.data > 0, structure=np.ones((3, 3, 3)))  # 26-connected
    assert n == 6
    centre = np.array([32, 32, 32])
    counts = [0, 0, 0]
    for c in scipy.ndimage.center_of_mass(v.data > 0, lab, range(1, n + 1)):
        off = np.asarray(c) - centre
        axis = int(np.argmax(np.abs(off)))
        assert off[axis] > 0  # every cube is on a positive axis
        assert np.all(np.abs(np.delete(off, axis)) < 1.0)  # and on that axis
        counts[axis] += 1
    assert counts == [1, 2, 3]
    _lab2, n2 = scipy.ndimage.label(P.phantom_orientation((20, 24, 30)).data > 0, structure=np.ones((3, 3, 3)))
    assert n2 == 6


# --------------------------------------------------------------------------- resample


def test_resample_linear_ramp_stays_linear():
    nx, ny, nz = 9, 7, 5
    x, y, z = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    ramp = (10 * x + 6 * y + 4 * z).astype(np.uint8)
    out_shape = (17, 20, 13)
    r = V.resample(Volume(ramp), out_shape)
    assert r.shape == out_shape and r.data.dtype == np.uint8
    # zoom(order=1) maps corner to corner: output i samples input i (n_in - 1) / (n_out - 1)
    X, Y, Zc = np.meshgrid(*[np.arange(o) * (i - 1) / (o - 1) for i, o in zip((nx, ny, nz), out_shape)], indexing="ij")
    expect = 10 * X + 6 * Y + 4 * Zc
    assert np.abs(r.data - expect).max() <= 0.5 + 1e-3  # exact up to the rounding to uint8
    f = V.resample(Volume(ramp.astype(np.float32)), out_shape)
    assert f.data.dtype == np.float32
    np.testing.assert_allclose(f.data, expect, atol=1e-3)
    np.testing.assert_allclose(r.spacing, [(i - 1) / (o - 1) for i, o in zip((nx, ny, nz), out_shape)])


def test_resample_paper_shapes():
    _need(HEAD2)
    head = V.dataset("head")
    small = V.dataset("headsmall")
    assert head.shape == (256, 256, 226) and head.data.dtype == np.uint8
    assert small.shape == (128, 128, 113) and small.spacing == (1.0, 1.0, 1.0)
    assert V.dataset("head") is head  # cached
    src = V.dataset("head-scaleddown2").data
    assert head.data[0, 0, 0] == src[0, 0, 0] and head.data[-1, -1, -1] == src[-1, -1, -1]


# --------------------------------------------------------------------------- PDB density maps


def _atom(serial, name, resn, x, y, z, el="", rec="ATOM"):
    return (
        f"{rec:<6}{serial:>5} {name:<4} {resn:>3} A{1:>4}    {x:>8.3f}{y:>8.3f}{z:>8.3f}"
        f"{1.0:>6.2f}{10.0:>6.2f}          {el:>2}\n"
    )


def test_density_from_pdb_single_atom(tmp_path):
    p = tmp_path / "one.pdb"
    p.write_text("HEADER    TEST\n" + _atom(1, " C  ", "GLY", 1.0, 2.0, 3.0, "C") + "END\n")
    v = D.density_from_pdb(p, shape=(21, 25, 15), sigma=1.0, margin=3.0)
    assert v.kind == "density" and v.data.dtype == np.uint8 and v.shape == (21, 25, 15)
    assert v.data.max() == 255
    assert np.unravel_index(np.argmax(v.data), v.shape) == (10, 12, 7)  # the atom is the centre
    # Two atoms: the peak is at the heavy one's grid position.
    q = tmp_path / "two.pdb"
    q.write_text(_atom(1, " SD ", "MET", 1.0, 2.0, 3.0, "S") + _atom(2, " H  ", "MET", 9.0, -4.0, 7.5, "H"))
    xyz, zs = D.read_pdb_atoms(q)
    np.testing.assert_array_equal(zs, [16, 1])
    shape = (40, 33, 21)
    origin, step = D.pdb_grid(xyz, shape, 2.0)
    w = D.density_from_pdb(q, shape=shape, sigma=0.8, margin=2.0)
    expect = tuple(int(i) for i in np.rint((xyz[0] - origin) / step))
    assert np.unravel_index(np.argmax(w.data), shape) == expect
    np.testing.assert_allclose(w.spacing, step / step.min())


def test_pdb_parsing_rules(tmp_path):
    # No element columns: the element comes from the atom name.
    lines = [
        _atom(1, " CA ", "ALA", 0, 0, 0)[:76] + "\n",  # alpha carbon
        _atom(2, " N  ", "ALA", 1, 0, 0)[:76] + "\n",
        _atom(3, "ZN  ", "ZN", 2, 0, 0, rec="HETATM")[:76] + "\n",  # zinc ion
        _atom(4, " O  ", "HOH", 3, 0, 0, "O", rec="HETATM"),  # water: skipped by default
        "ENDMDL\n",
        _atom(5, " C  ", "ALA", 9, 9, 9, "C"),  # second model: ignored
    ]
    p = tmp_path / "r.pdb"
    p.write_text("".join(lines))
    _xyz, zs = D.read_pdb_atoms(p)
    np.testing.assert_array_equal(zs, [6, 7, 30])
    assert D.read_pdb_atoms(p, include_water=True)[1].tolist() == [6, 7, 30, 8]
    empty = tmp_path / "empty.pdb"
    empty.write_text("HEADER    NOTHING\nEND\n")
    with pytest.raises(VolumeFormatError, match=r"empty\.pdb.*no atoms"):
        D.density_from_pdb(empty)


def test_density_from_real_1ubi():
    _need(PDB)
    t = time.perf_counter()
    v = D.density_from_pdb(PDB)
    elapsed = time.perf_counter() - t
    assert elapsed < 5.0, f"density_from_pdb took {elapsed:.2f} s"
    assert v.shape == (300, 300, 91) and v.data.dtype == np.uint8 and v.kind == "density"
    assert v.data.max() == 255
    xyz, _zs = D.read_pdb_atoms(PDB)
    assert len(xyz) == 602
    origin, step = D.pdb_grid(xyz, v.shape, 3.0)
    peak = origin + step * np.array(np.unravel_index(np.argmax(v.data), v.shape))
    assert np.linalg.norm(xyz - peak, axis=1).min() < 0.6  # the peak lies on an atom
    # Every atom's own voxel carries density (nothing fell off the grid).
    idx = np.rint((xyz - origin) / step).astype(int)
    assert v.data[idx[:, 0], idx[:, 1], idx[:, 2]].min() > 50
    assert v.data[0].max() < 5 and v.data[:, :, -1].max() < 5  # margin is near-empty


# --------------------------------------------------------------------------- datasets and load


def test_data_dir_and_missing_dataset(tmp_path, monkeypatch):
    monkeypatch.setenv("VOLREN_DATA", str(tmp_path))
    assert V.data_dir() == tmp_path
    with pytest.raises(FileNotFoundError, match=r"head-scaleddown4\.den.*VOLREN_DATA"):
        V.dataset("head-scaleddown4")
    with pytest.raises(ValueError, match="head-scaleddown2"):
        V.dataset("nope")
    monkeypatch.delenv("VOLREN_DATA")
    assert V.data_dir() == (Path(V.__file__).resolve().parent.parent.parent / "shared" / "data").resolve()


def test_load_and_describe(tmp_path):
    assert V.load("phantom", shape=(32, 32, 28)).shape == (32, 32, 28)
    assert V.load("orientation").shape == (64, 64, 64)
    with pytest.raises(ValueError) as e:
        V.load("no-such-thing")
    for name in ("phantom", "orientation", "head", "headsmall", "1ubi", ".den"):
        assert name in str(e.value)
    with pytest.raises(FileNotFoundError):
        V.load(str(tmp_path / "missing.den"))
    p = tmp_path / "x.den"
    F.write_den(p, Volume(np.full((3, 4, 5), 7, np.uint8)))
    v = V.load(p)
    info = V.describe(v)
    assert info["shape"] == [3, 4, 5] and info["dtype"] == "uint8"
    assert info["min"] == info["max"] == info["mean"] == 7.0
    assert set(info) >= {"shape", "dtype", "min", "max", "mean", "spacing", "kind"}
