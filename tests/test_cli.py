"""Tests of the ``volren`` command line (volren.cli), run in-process through ``main([...])``.

Every render uses ONE small case (``head-scaleddown4`` when the shared data holds it,
else the ``orientation`` phantom, both 64 voxels a side or less) at its default image
size, so the jitted kernel compiles once for the whole module; the image-size and tile
settings, which recompile, are not varied.  Error cases fail before any rendering.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import files as _files
from conftest import run_cli as _run
from volren import cli
from volren import images as I
from volren.camera import reference_side
from volren.formats import write_den
from volren.volume import data_dir, load

HEAD4 = data_dir() / "head-scaleddown4.den"
CASE = "head-scaleddown4" if HEAD4.is_file() else "orientation"
need_head4 = pytest.mark.skipif(not HEAD4.is_file(), reason=f"shared data missing: {HEAD4}")


@pytest.fixture(scope="module")
def volume():
    return load(CASE)


@pytest.fixture(scope="module")
def working(volume):
    """The default mode's working shape of CASE: resampled to cubic voxels, minus the inset."""
    from volren import prepare

    return list(prepare(volume).shape)


@pytest.fixture(scope="module")
def side(working):
    """The default image side of CASE: the C reference's rule, on the working shape."""
    return reference_side(tuple(working))


def _assert_clean_error(rc, out, err, *needles):
    assert rc == 2
    assert "Traceback" not in err and "Traceback" not in out
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("volren: error: "), err
    for n in needles:
        assert n in lines[0], (n, err)


# --------------------------------------------------------------------------- rendering


def test_render_png_and_stats(tmp_path, capsys, side, working):
    png, stats = tmp_path / "out.png", tmp_path / "stats.json"
    rc, out, err = _run(capsys, "render", CASE, "-o", png, "--stats", stats)
    assert rc == 0, err
    img = I.read_image(png)
    assert img.shape[:2] == (side, side)
    assert img.shape[2] == 1  # CT renders are grey
    assert img.max() > 0
    d = json.loads(stats.read_text())
    s = d["stats"]
    assert s["rays_cast"] == side * side == d["image"]["width"] * d["image"]["height"]
    assert s["samples"] > 0 and s["seconds"] > 0
    assert d["input"] == CASE
    assert d["working_shape"] == working
    assert d["options"]["tile"] == 8 and d["options"]["cutoff"] == 0.95
    assert d["options"]["angles"] == [90.0, -36.0]
    assert d["options"]["octree"] is True and d["options"]["early_stop"] is True
    assert d["prep_seconds"] >= 0
    # one-line summary: path, size, rays, samples, ms per frame
    assert out.count("\n") == 1
    assert str(png) in out and f"{side} x {side}" in out and f"{s['rays_cast']} rays" in out
    assert f"{s['samples']} samples" in out and "ms per frame" in out
    assert not [n for n in _files(tmp_path) if ".tmp" in n]


def test_render_exr_matches_png(tmp_path, capsys, side):
    exr, png = tmp_path / "out.exr", tmp_path / "out.png"
    assert _run(capsys, "render", CASE, "-o", exr)[0] == 0
    assert _run(capsys, "render", CASE, "-o", png)[0] == 0
    lin = I.read_image(exr)
    assert lin.shape == (side, side, 4) and lin.dtype == np.float32
    assert lin[..., 3].min() >= 0.0 and lin[..., 3].max() <= 1.0
    codes = np.rint(I.read_image(png, linear=False)[..., 0] * 255)
    np.testing.assert_array_equal(codes, I.linear_to_srgb8(lin[..., 0]))


def test_render_switches_reach_the_options(tmp_path, capsys, side):
    stats = tmp_path / "s.json"
    rc, _, err = _run(
        capsys,
        "render",
        CASE,
        "-o",
        tmp_path / "o.png",
        "--no-octree",
        "--no-early-stop",
        "--step",
        "0.5",
        "--cutoff",
        "0.9",
        "--angles",
        "80",
        "-30",
        "--stats",
        stats,
    )
    assert rc == 0, err
    d = json.loads(stats.read_text())
    assert d["options"] == {
        **d["options"],
        "octree": False,
        "early_stop": False,
        "step": 0.5,
        "cutoff": 0.9,
        "angles": [80.0, -30.0],
    }
    assert d["stats"]["rays_cast"] == side * side and d["stats"]["cells_visited"] == 0
    assert d["stats"]["rays_early"] == 0


def test_frames_write_numbered_files(tmp_path, capsys, side):
    out, stats = tmp_path / "seq.png", tmp_path / "seq.json"
    rc, o, err = _run(capsys, "render", CASE, "-o", out, "--frames", "1", "--stats", stats)
    assert rc == 0, err
    assert _files(tmp_path) == ["seq.json", "seq_000.png", "seq_001.png", "seq_002.png"]
    d = json.loads(stats.read_text())
    assert len(d["frames"]) == len(d["frame_seconds"]) == 3
    assert all(f["rays_cast"] == side * side for f in d["frames"])
    assert [f["file"] for f in d["frames"]] == [str(tmp_path / f"seq_00{i}.png") for i in range(3)]
    assert isinstance(d["compile_seconds"], float)
    assert d["compile_seconds"] == pytest.approx(d["frame_seconds"][0] - np.median(d["frame_seconds"][1:]))
    # K = 1: every sequence is the first view, so the three images are the same
    a, b = I.read_image(tmp_path / "seq_000.png"), I.read_image(tmp_path / "seq_002.png")
    np.testing.assert_array_equal(a, b)
    assert "3 frames" in o


def test_frame_paths_numbering():
    assert [p.name for p in cli.frame_paths("d/x.png", 3)] == ["x_000.png", "x_001.png", "x_002.png"]
    assert cli.frame_paths("x.exr", 1001)[-1].name == "x_1000.exr"


@need_head4
def test_c_reference_head4(tmp_path, capsys):
    png, exr, stats = tmp_path / "c.png", tmp_path / "c.exr", tmp_path / "c.json"
    rc, _, err = _run(capsys, "render", "head-scaleddown4", "--c-reference", "-o", png, "--stats", stats)
    assert rc == 0, err
    assert _run(capsys, "render", "head-scaleddown4", "--c-reference", "-o", exr)[0] == 0
    codes = I.read_image(png, linear=False)
    assert codes.shape == (91, 91, 1)
    codes = np.rint(codes[..., 0] * 255)
    assert json.loads(stats.read_text())["stats"]["rays_cast"] == 8281  # docs/c-reference.md, Counts
    assert codes.max() > 0
    # the EXR holds the same 8-bit values / 255: the PNG codes are not sRGB-encoded
    np.testing.assert_array_equal(np.rint(I.read_image(exr)[..., 0] * 255), codes)


def test_raw_input_matches_named_input(tmp_path, capsys, volume):
    raw = tmp_path / "v.raw"
    np.ascontiguousarray(volume.data.transpose(2, 1, 0)).tofile(raw)  # x fastest
    assert _run(capsys, "render", CASE, "-o", tmp_path / "a.png")[0] == 0
    rc, _, err = _run(
        capsys,
        "render",
        raw,
        "--raw-shape",
        *volume.shape,
        "--raw-dtype",
        "uint8",
        "--spacing",
        *volume.spacing,
        "-o",
        tmp_path / "b.png",
    )
    assert rc == 0, err
    np.testing.assert_array_equal(I.read_image(tmp_path / "a.png"), I.read_image(tmp_path / "b.png"))


def test_default_input(tmp_path, capsys, monkeypatch, volume, side):
    empty = tmp_path / "empty"
    empty.mkdir()
    monkeypatch.setenv("VOLREN_DATA", str(empty))
    assert cli.default_input() == "phantom"
    # a data folder holding head-scaleddown2.den (here CASE's voxels under that name,
    # so nothing recompiles) makes it the default
    data = tmp_path / "data"
    data.mkdir()
    write_den(data / "head-scaleddown2.den", volume.data.astype(np.uint8))
    monkeypatch.setenv("VOLREN_DATA", str(data))
    assert cli.default_input() == "head-scaleddown2"
    rc, _, err = _run(capsys, "render", "-o", tmp_path / "d.png")
    assert rc == 0, err
    assert "head-scaleddown2" in err
    assert I.read_image(tmp_path / "d.png").shape[:2] == (side, side)


# --------------------------------------------------------------------------- info


def test_info_text_and_json(capsys, volume, working):
    rc, out, err = _run(capsys, "info", CASE)
    assert rc == 0, err
    assert " x ".join(map(str, working)) in out
    assert "C-ref image" in out and "octree" in out and "opacity" in out
    rc, out, err = _run(capsys, "info", CASE, "--json")
    assert rc == 0, err
    d = json.loads(out)
    assert d["volume"]["shape"] == list(volume.shape) and d["working_shape"] == working
    assert d["c_reference_side"] == reference_side(tuple(n - 2 for n in volume.shape))
    assert 0 < d["opacity"]["nonzero_fraction"] <= 1 and 0 < d["opacity"]["max"] <= 1
    oc = d["octree"]
    assert len(oc["occupied"]) == oc["levels"] == oc["top"] + 1
    assert oc["occupied"][-1] == 1 and oc["level_shapes"][-1] == [1, 1, 1]
    if CASE == "head-scaleddown4":
        assert d["c_reference_side"] == 91


def test_python_m_volren_info_phantom():
    r = subprocess.run(
        [sys.executable, "-m", "volren", "info", "phantom"],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "JAX_PLATFORMS": "cpu"},
    )
    assert r.returncode == 0, r.stderr
    assert "126 x 126 x 110" in r.stdout and "C-ref image" in r.stdout
    assert "Traceback" not in r.stderr


def test_help_documents_frames(capsys):
    rc, out, _ = _run(capsys, "render", "--help")
    assert rc == 0
    assert "OUT_000.png" in out and "--c-reference" in out and "--stats" in out


# --------------------------------------------------------------------------- errors


def test_adaptive_render(tmp_path, capsys):
    rc, out, err = _run(
        capsys,
        "render",
        CASE,
        "-o",
        tmp_path / "a.png",
        "--adaptive",
        "--threshold",
        "8",
        "--stats",
        tmp_path / "a.json",
    )
    assert rc == 0, err
    st = json.loads((tmp_path / "a.json").read_text())["stats"]
    assert 0 < st["rays_traced"] < st["rays_cast"] == st["rays_traced"] + st["pixels_interpolated"]
    rc, out, err = _run(capsys, "render", CASE, "-o", tmp_path / "b.png", "--adaptive", "--wmax", "3")
    _assert_clean_error(rc, out, err, "wmax")


@pytest.mark.parametrize("flag", [["--threshold", "16"], ["--wmax", "4"]])
def test_adaptive_settings_need_adaptive(tmp_path, capsys, flag):
    rc, out, err = _run(capsys, "render", CASE, "-o", tmp_path / "a.png", *flag)
    _assert_clean_error(rc, out, err, "--adaptive")
    assert _files(tmp_path) == []


@pytest.fixture
def bad_files(tmp_path):
    write_den(tmp_path / "good.den", np.zeros((5, 5, 5), np.uint8))
    raw = (tmp_path / "good.den").read_bytes()
    (tmp_path / "trunc.den").write_bytes(raw[:-7])
    a = np.zeros((5, 5, 5), np.float32)
    a[1, 2, 3] = np.nan
    np.save(tmp_path / "nan.npy", a)
    (tmp_path / "out").mkdir()
    return tmp_path


BAD = {
    "missing file": (["nope.den"], "not found"),
    "truncated den": (["trunc.den"], "truncated"),
    "nan voxels": (["nan.npy"], "NaN"),
    "unknown name": (["no-such-volume"], "unknown volume"),
    "size 0": ([CASE, "--size", "0"], "--size"),
    "size 1": ([CASE, "--size", "1"], "--size"),
    "size not int": ([CASE, "--size", "big"], "--size"),
    "step 0": ([CASE, "--step", "0"], "--step"),
    "step nan": ([CASE, "--step", "nan"], "--step"),
    "cutoff 1.5": ([CASE, "--cutoff", "1.5"], "--cutoff"),
    "tile 0": ([CASE, "--tile", "0"], "--tile"),
    "frames 0": ([CASE, "--frames", "0"], "--frames"),
    "angle inf": ([CASE, "--angles", "90", "inf"], "--angles"),
    "raw without shape": (["trunc.raw"], "--raw-shape"),
    "raw shape on den": (["good.den", "--raw-shape", "5", "5", "5"], ".raw"),
    "bad dtype": (["x.raw", "--raw-shape", "5", "5", "5", "--raw-dtype", "complex128"], "dtype"),
}


@pytest.mark.parametrize("case", list(BAD), ids=list(BAD))
def test_bad_input_exits_2(bad_files, capsys, monkeypatch, case):
    argv, needle = BAD[case]
    monkeypatch.chdir(bad_files)
    (bad_files / "trunc.raw").write_bytes(b"\0" * 10)
    before = _files(bad_files / "out")
    rc, out, err = _run(capsys, "render", *argv, "-o", bad_files / "out" / "img.png")
    _assert_clean_error(rc, out, err, needle)
    assert _files(bad_files / "out") == before == []


@pytest.mark.parametrize(
    "output, needle", [("img.jpg", "extension"), ("img", "extension"), ("nodir/img.png", "does not exist")]
)
def test_bad_output_exits_2(tmp_path, capsys, output, needle):
    rc, out, err = _run(capsys, "render", CASE, "-o", tmp_path / output)
    _assert_clean_error(rc, out, err, needle)
    assert _files(tmp_path) == []


def test_bad_stats_path_exits_2(tmp_path, capsys):
    rc, out, err = _run(capsys, "render", CASE, "-o", tmp_path / "a.png", "--stats", tmp_path / "no" / "s.json")
    _assert_clean_error(rc, out, err, "--stats")
    assert _files(tmp_path) == []


def test_c_reference_needs_ct(tmp_path, capsys):
    pdb = tmp_path / "one.pdb"  # one carbon atom: a density map (kind "density")
    pdb.write_text("ATOM      1  CA  ALA A   1      11.104   6.134  -6.504  1.00  0.00           C\n")
    rc, out, err = _run(capsys, "render", pdb, "--c-reference", "-o", tmp_path / "a.png")
    _assert_clean_error(rc, out, err, "--c-reference", "density")
    assert _files(tmp_path) == ["one.pdb"]


def test_c_reference_output_extensions(tmp_path, capsys):
    rc, out, err = _run(capsys, "render", CASE, "--c-reference", "-o", tmp_path / "a.jpg")
    _assert_clean_error(rc, out, err, "extension", ".pgm")
    assert _files(tmp_path) == []


def test_info_errors_exit_2(tmp_path, capsys):
    rc, out, err = _run(capsys, "info", tmp_path / "missing.npy")
    _assert_clean_error(rc, out, err, "not found")
    rc, out, err = _run(capsys, "info")
    _assert_clean_error(rc, out, err, "INPUT")


def test_no_command_exits_2(capsys):
    rc = cli.main([])
    capsys.readouterr()
    assert rc == 2


def test_failed_write_leaves_no_file(tmp_path, capsys, monkeypatch):
    """The image writer fails half-way: exit 2, one line, and neither the target nor a
    temp file is left (and no stats are written for a run that failed)."""

    def broken(target, tmp, pixels, **kw):
        Path(tmp).write_bytes(b"partial")
        raise I.ImageWriteError(f"cannot write {target}: disk full (simulated)")

    monkeypatch.setattr(I, "_oiio_write", broken)
    rc, out, err = _run(capsys, "render", CASE, "-o", tmp_path / "a.png", "--stats", tmp_path / "s.json")
    _assert_clean_error(rc, out, err, "disk full")
    assert _files(tmp_path) == []


def test_info_into_a_closed_pipe():
    """``volren info ... | head``: the reader is gone before volren writes; exit 0, no traceback."""
    import subprocess
    import sys

    env = dict(os.environ, VOLREN_CACHE_DIR="off")
    p = subprocess.Popen(
        [sys.executable, "-m", "volren", "info", "orientation", "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
    )
    p.stdout.close()  # the reader exits at once
    err = p.stderr.read().decode()
    assert p.wait(timeout=120) == 0, err
    assert "Traceback" not in err and "BrokenPipe" not in err, err
