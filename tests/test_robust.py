"""Issue 11: the failures a hostile user found, each a regression test (one-line errors,
no output lost, bounded work, validated options)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import files as _files
from conftest import run_cli as _run
from volren import cli
from volren import rendering as F
from volren.adaptive import AdaptiveOptions
from volren.camera import MAX_SAMPLES_PER_RAY, iter_reference_sequence, look_at, orthographic, reference_sequence
from volren.errors import OptionsError
from volren.rendering import RenderOptions
from volren.volume import data_dir

HEAD4 = data_dir() / "head-scaleddown4.den"
CASE = "head-scaleddown4" if HEAD4.is_file() else "orientation"


def _one_line_error(rc, out, err, *needles, status=2):
    assert rc == status, (rc, err)
    assert "Traceback" not in err + out
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("volren: "), err
    for n in needles:
        assert n in lines[0], (n, err)


# --------------------------------------------------------------------------- 1. no output overwrites another


@pytest.mark.parametrize(
    "argv, clash",
    [
        (["-o", "a.png", "--stats", "a.png"], "a.png"),
        (["-o", "a.png", "--stats", "./sub/../a.png"], "a.png"),
        (["-o", "s.png", "--frames", "2", "--stats", "s_004.png"], "s_004.png"),
        (["-o", "g.gif", "--frames", "1", "--stats", "g.gif"], "g.gif"),
        (["-o", "a.png", "--work", "w.npz", "--stats", "w.npz"], "w.npz"),
        (["-o", "s.png", "--frames", "1", "--work", "w.npz", "--stats", "w_002.npz"], "w_002.npz"),
    ],
)
def test_outputs_may_not_overwrite_each_other(tmp_path, capsys, monkeypatch, argv, clash):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sub").mkdir()
    rc, out, err = _run(capsys, "render", CASE, *argv)
    _one_line_error(rc, out, err, clash, "different file")
    assert _files(tmp_path) == ["sub"]


def test_outputs_that_differ_are_fine():
    # numbered frames past the sequence's end, or of another number of digits, do not clash
    a = cli._Output("frames", Path("s.png"), 6)
    assert cli._collision(a, cli._Output("--stats", Path("s_006.png"))) is None
    assert cli._collision(a, cli._Output("--stats", Path("s_0001.png"))) is None
    assert cli._collision(a, cli._Output("--stats", Path("s_005.png"))) == "s_005.png"
    assert cli._collision(a, cli._Output("--work", Path("s.npz"), 6)) is None


def test_symlinked_output_clash(tmp_path, capsys):
    (tmp_path / "real.json").write_text("{}")
    (tmp_path / "link.png").symlink_to(tmp_path / "real.json")
    rc, out, err = _run(capsys, "render", CASE, "-o", tmp_path / "link.png", "--stats", tmp_path / "real.json")
    _one_line_error(rc, out, err, "different file")
    assert (tmp_path / "real.json").read_text() == "{}"


# --------------------------------------------------------------------------- 2. bounded work


@pytest.mark.parametrize("step", ["1e-5", "1e-9"])
def test_tiny_step_is_refused_before_any_kernel(tmp_path, capsys, monkeypatch, step):
    monkeypatch.setattr(F, "launch", lambda *a, **k: pytest.fail("a kernel ran"))
    rc, out, err = _run(capsys, "render", CASE, "-o", tmp_path / "a.png", "--step", step)
    _one_line_error(rc, out, err, "samples per ray", str(MAX_SAMPLES_PER_RAY), "VOLREN_MAX_SAMPLES_PER_RAY")
    assert _files(tmp_path) == []


def test_samples_limit_in_the_library(monkeypatch):
    with pytest.raises(ValueError, match="VOLREN_MAX_SAMPLES_PER_RAY"):
        orthographic((20, 20, 20), step=1e-9)
    cam = orthographic((20, 20, 20))
    with pytest.raises(ValueError, match="samples per ray"):
        cam.with_step(1e-5)
    with pytest.raises(ValueError, match="samples per ray"):
        RenderOptions(step=1e-7).camera_for(cam)
    monkeypatch.setenv("VOLREN_MAX_SAMPLES_PER_RAY", "10")
    with pytest.raises(ValueError, match="limit of 10"):
        orthographic((20, 20, 20))
    monkeypatch.setenv("VOLREN_MAX_SAMPLES_PER_RAY", "100")
    assert orthographic((20, 20, 20)).kmax == 33
    monkeypatch.setenv("VOLREN_MAX_SAMPLES_PER_RAY", "many")
    with pytest.raises(ValueError, match="positive integer"):
        orthographic((20, 20, 20))


def test_huge_image_is_refused(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(F, "launch", lambda *a, **k: pytest.fail("a kernel ran"))
    rc, out, err = _run(capsys, "render", CASE, "-o", tmp_path / "a.png", "--size", "100000")
    _one_line_error(rc, out, err, "100000 x 100000", "VOLREN_MAX_PIXELS")
    assert _files(tmp_path) == []
    with pytest.raises(ValueError, match="VOLREN_MAX_PIXELS"):
        look_at((20, 20, 20), (60, 60, 60), size=20000)


def test_cameras_are_made_lazily():
    t0 = time.perf_counter()
    cams = iter_reference_sequence((20, 20, 20), 10**9, 90.0, -36.0)
    first = next(cams)
    assert time.perf_counter() - t0 < 1.0
    ref = reference_sequence((20, 20, 20), 2, 90.0, -36.0)
    lazy = list(iter_reference_sequence((20, 20, 20), 2, 90.0, -36.0))
    assert len(lazy) == 6
    for a, b in zip(ref, lazy):
        np.testing.assert_array_equal(a.rotation, b.rotation)
    np.testing.assert_array_equal(first.rotation, ref[0].rotation)


def _interrupt_after(monkeypatch, n):
    """volren.rendering.render raises KeyboardInterrupt on its call n + 1."""
    real, calls = F.render, []

    def render(*a, **k):
        if len(calls) == n:
            raise KeyboardInterrupt
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(F, "render", render)


def test_million_frames_start_at_once_and_ctrl_c_keeps_them(tmp_path, capsys, monkeypatch):
    """--frames 1000000: the first frames are written at once (cameras are made frame by
    frame); Ctrl-C keeps them, writes their stats, prints one line, exits 130."""
    _interrupt_after(monkeypatch, 2)
    t0 = time.perf_counter()
    rc, out, err = _run(
        capsys,
        "render",
        CASE,
        "-o",
        tmp_path / "s.png",
        "--frames",
        "1000000",
        "--stats",
        tmp_path / "s.json",
        "--work",
        tmp_path / "w.npz",
    )
    assert time.perf_counter() - t0 < 60
    _one_line_error(rc, out, err, "interrupted after 2 of 3000000 frames", "s.json", status=130)
    assert _files(tmp_path) == ["s.json", "s_0000000.png", "s_0000001.png", "w_0000000.npz", "w_0000001.npz"]
    d = json.loads((tmp_path / "s.json").read_text())
    assert d["interrupted"] is True and d["frames_requested"] == 3000000
    assert [f["file"] for f in d["frames"]] == [str(tmp_path / f"s_000000{i}.png") for i in range(2)]
    assert d["frames"][1]["angles"] == [93.0, -36.0]


def test_ctrl_c_before_the_first_frame(tmp_path, capsys, monkeypatch):
    _interrupt_after(monkeypatch, 0)
    rc, out, err = _run(capsys, "render", CASE, "-o", tmp_path / "a.png", "--stats", tmp_path / "s.json")
    _one_line_error(rc, out, err, "interrupted", status=130)
    assert _files(tmp_path) == []


# --------------------------------------------------------------------------- 3. clear errors, not tracebacks


def test_look_at_size_1_and_nan():
    with pytest.raises(ValueError, match="at least 2 pixels"):
        look_at((10, 10, 10), (30, 30, 30), size=1)
    with pytest.raises(TypeError, match="integer"):
        look_at((10, 10, 10), (30, 30, 30), size=2.5)
    with pytest.raises(ValueError, match=r"eye .* not a finite 3-vector"):
        look_at((10, 10, 10), (np.nan, 30, 30))
    with pytest.raises(ValueError, match="angle_x must be finite"):
        orthographic((10, 10, 10), np.nan, 3.0)
    with pytest.raises(ValueError, match="angle_y must be finite"):
        orthographic((10, 10, 10), 3.0, np.inf)


@pytest.mark.parametrize(
    "cls, kw, needle",
    [
        (AdaptiveOptions, dict(wmax=2.0), "AdaptiveOptions.wmax must be an integer"),
        (AdaptiveOptions, dict(threshold="16"), "AdaptiveOptions.threshold must be a number"),
        (AdaptiveOptions, dict(compare=1), "AdaptiveOptions.compare must be a string"),
        (RenderOptions, dict(step="1"), "RenderOptions.step must be a number or None"),
        (RenderOptions, dict(tile=8.0), "RenderOptions.tile must be an integer"),
        (RenderOptions, dict(cutoff=None), "RenderOptions.cutoff must be a number"),
        (RenderOptions, dict(octree="no"), "RenderOptions.octree must be True or False"),
        (RenderOptions, dict(devices=1.5), "RenderOptions.devices must be an integer or None"),
    ],
)
def test_options_types_checked_at_construction(cls, kw, needle):
    with pytest.raises(TypeError, match=needle):
        cls(**kw)


def test_options_accept_numpy_scalars():
    RenderOptions(tile=np.int64(8), step=np.float32(0.5), cutoff=np.float64(0.9), octree=np.bool_(True))
    AdaptiveOptions(wmax=np.int32(4), threshold=np.int64(16))


# --------------------------------------------------------------------------- 4. the camera's step is used


def test_render_options_step_default_is_the_cameras():
    cam = orthographic((20, 20, 20), step=0.25)
    assert RenderOptions().step is None
    assert RenderOptions().camera_for(cam) is cam
    assert RenderOptions(step=0.5).camera_for(cam).step == 0.5
    assert RenderOptions(step=0.25).camera_for(cam) is cam


# --------------------------------------------------------------------------- bool and wide-integer volumes


def _cube(dtype, inside):
    a = np.zeros((12, 12, 12), dtype)
    a[3:9, 3:9, 3:9] = inside
    return a


def test_bool_volume_is_a_0_255_mask(tmp_path, capsys):
    from volren import classify, prepare
    from volren.volume import Volume

    mask = _cube(bool, True)
    v = Volume(mask)
    assert v.data.dtype == np.uint8 and set(np.unique(v.data)) == {0, 255}
    assert mask.dtype == bool  # the caller's array is not changed
    np.testing.assert_array_equal(classify.classify(mask).opacity, classify.classify(_cube(np.uint8, 255)).opacity)
    assert np.asarray(prepare(v).classified.opacity).max() > 0
    np.save(tmp_path / "m.npy", mask)
    mask.astype(np.uint8).tofile(tmp_path / "m.raw")
    rc, out, err = _run(capsys, "info", tmp_path / "m.npy", "--json")
    assert rc == 0, err
    assert json.loads(out)["opacity"]["nonzero_voxels"] > 0
    rc, out, err = _run(capsys, "info", tmp_path / "m.raw", "--raw-shape", 12, 12, 12, "--raw-dtype", "bool", "--json")
    assert rc == 0, err
    assert json.loads(out)["volume"]["dtype"] == "uint8"


@pytest.mark.parametrize("dtype, top", [(np.uint32, 4_000_000_000), (np.int64, 2**62), (np.uint64, 2**63 + 2**62)])
def test_wide_integer_volumes_classify_like_8_bit(dtype, top):
    """Values near a wide type's limit: the squared gradient does not wrap around (it did in
    int64: NaN opacity, an empty image); the classification matches the same cube in uint8."""
    from volren import classify

    with np.errstate(all="raise"):
        wide = classify.classify(_cube(dtype, top), classify.ct_ramp_tf(0.3 * top, 0.7 * top))
    small = classify.classify(_cube(np.uint8, 200), classify.ct_ramp_tf(60.0, 140.0))
    assert wide.opacity.max() > 0
    np.testing.assert_array_equal(wide.opacity > 0, small.opacity > 0)
    np.testing.assert_array_equal(wide.normal_code, small.normal_code)


# --------------------------------------------------------------------------- dashsim's command line


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    from dashsim.work import synthetic_head

    d = tmp_path_factory.mktemp("dash")
    synthetic_head(size=32, tile=4).save(d / "tw.npz")
    return d / "tw.npz"


def _dash(capsys, *argv):
    from dashsim.cli import main

    try:
        rc = main([str(a) for a in argv])
    except SystemExit as e:  # argparse
        rc = e.code
    out, err = capsys.readouterr()
    return rc, out, err


def _dash_error(rc, out, err, status, *needles):
    assert rc == status, (rc, err)
    assert "Traceback" not in err + out
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dashsim: error: "), err
    for n in needles:
        assert n in lines[0], (n, err)


def test_dashsim_truncated_record(tmp_path, capsys, record):
    for n in (10, 300, 3000):
        bad = tmp_path / f"t{n}.npz"
        bad.write_bytes(record.read_bytes()[:n])
        _dash_error(*_dash(capsys, "run", bad), 2, "not a work record")


def test_dashsim_image_shape_of_one_element(tmp_path, capsys, record):
    with np.load(record) as z:
        d = dict(z)
    d["image_shape"] = np.array([32])
    np.savez(tmp_path / "one.npz", **d)
    _dash_error(*_dash(capsys, "run", tmp_path / "one.npz"), 2, "image_shape: shape (1,), expected (2,)")


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["run", "REC", "--tile", "0"], "--tile"),
        (["run", "REC", "--tile", "x"], "--tile"),
        (["sweep", "REC", "--schemes", ",", "--no-progress"], "at least one scheme"),
        (["sweep", "REC", "--schemes", "", "--no-progress"], "at least one scheme"),
        (["sweep", "REC", "--schemes", "bogus", "--no-progress"], "unknown scheme"),
        (["sweep", "REC", "--P", "", "--no-progress"], "processor count"),
        (["sweep", "REC", "--P", "1,a", "--no-progress"], "integers"),
    ],
)
def test_dashsim_bad_arguments_exit_2(capsys, record, argv, needle):
    _dash_error(*_dash(capsys, *[record if a == "REC" else a for a in argv]), 2, needle)


def test_dashsim_outputs_checked_before_simulating(tmp_path, capsys, record, monkeypatch):
    import dashsim.commands as dcommands

    monkeypatch.setattr(dcommands, "simulate", lambda *a, **k: pytest.fail("simulated"))
    _dash_error(*_dash(capsys, "run", record, "--json", tmp_path / "no" / "a.json"), 2, "does not exist")
    _dash_error(*_dash(capsys, "run", record, "--json", tmp_path), 2, "is a directory")
    _dash_error(
        *_dash(capsys, "run", record, "--json", tmp_path / "a.json", "--owners", tmp_path / "a.json"),
        2,
        "would both write",
    )
    ro = tmp_path / "ro"
    ro.mkdir()
    monkeypatch.setattr(dcommands.os, "access", lambda p, mode: Path(p) != ro)  # root ignores chmod
    _dash_error(*_dash(capsys, "run", record, "--json", ro / "a.json"), 2, "not writable")
    assert _files(tmp_path) == ["ro"] and _files(ro) == []


def test_dashsim_json_written_atomically(tmp_path, capsys, record):
    rc, _out, err = _dash(capsys, "run", record, "--P", "4", "--json", tmp_path / "r.json")
    assert rc == 0, err
    assert json.loads((tmp_path / "r.json").read_text())
    assert _files(tmp_path) == ["r.json"]


def test_camera_step_reaches_the_kernel():
    """orthographic(..., step=0.25) renders at 0.25 with the default options (it rendered at
    1: RenderOptions.step overrode it); an explicit RenderOptions.step still overrides."""
    from volren import prepare
    from volren.phantoms import phantom_orientation

    scene = prepare(phantom_orientation((24, 24, 24)))
    cam = orthographic(scene.shape, step=0.25)
    k = F.kernel_inputs(scene, cam, RenderOptions())
    assert k.camera.step == 0.25 and int(k.view.cam.kmax) == cam.kmax == 4 * orthographic(scene.shape).kmax
    assert float(k.view.cam.step) == 0.25
    k = F.kernel_inputs(scene, cam, RenderOptions(step=1.0))
    assert k.camera.step == 1.0 and float(k.view.cam.step) == 1.0


@pytest.mark.parametrize("value", [10**16, 1e30])
def test_dashsim_huge_counts_are_refused(tmp_path, capsys, record, value):
    with np.load(record) as z:
        d = dict(z)
    d["samples"] = np.full(d["samples"].shape, value)
    np.savez(tmp_path / "big.npz", **d)
    _dash_error(*_dash(capsys, "run", tmp_path / "big.npz"), 2, "samples", "limit of 17592186044416 (2^44)")


def test_failing_frame_in_a_sequence_keeps_the_others(tmp_path, capsys, monkeypatch):
    """A frame that fails: which frame, one line, exit 2; the frames before it and their
    stats are kept."""
    real, calls = F.render, []

    def render(*a, **k):
        if len(calls) == 2:
            raise OptionsError("simulated failure")
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(F, "render", render)
    rc, out, err = _run(
        capsys, "render", CASE, "-o", tmp_path / "s.png", "--frames", "2", "--stats", tmp_path / "s.json"
    )
    _one_line_error(rc, out, err, "frame 2", "simulated failure", "kept the 2 frames", "s.json")
    assert _files(tmp_path) == ["s.json", "s_000.png", "s_001.png"]
    d = json.loads((tmp_path / "s.json").read_text())
    assert len(d["frames"]) == 2 and "simulated failure" in d["error"] and d["frames_requested"] == 6


def test_bug_in_a_later_frame_keeps_the_others(tmp_path, capsys, monkeypatch):
    """A bug (not a bad input) in frame 2 of a sequence: exit 1, one line naming the frame
    and the internal error; frames 0 and 1 and their stats are kept; --debug re-raises it."""
    real, calls = F.render, []

    def render(*a, **k):
        if len(calls) == 2:
            raise RuntimeError("simulated bug")
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(F, "render", render)
    rc, out, err = _run(
        capsys, "render", CASE, "-o", tmp_path / "s.png", "--frames", "2", "--stats", tmp_path / "s.json"
    )
    _one_line_error(
        rc,
        out,
        err,
        "frame 2: internal error: RuntimeError: simulated bug",
        "kept the 2 frames",
        "s.json",
        "--debug",
        status=1,
    )
    assert _files(tmp_path) == ["s.json", "s_000.png", "s_001.png"]
    d = json.loads((tmp_path / "s.json").read_text())
    assert len(d["frames"]) == 2 and d["failed_frame"] == 2 and "RuntimeError" in d["error"]
    calls.clear()
    with pytest.raises(RuntimeError, match="simulated bug"):
        cli.main(["render", CASE, "-o", str(tmp_path / "t.png"), "--frames", "2", "--debug"])
    capsys.readouterr()


def test_ctrl_c_in_a_gif_sequence_writes_the_finished_frames(tmp_path, capsys, monkeypatch):
    """-o OUT.gif and Ctrl-C after 2 frames: OUT.gif holds those 2 frames (written
    atomically, no temporary file left), exit 130."""
    pytest.importorskip("imageio")
    import imageio.v3 as iio

    _interrupt_after(monkeypatch, 2)
    rc, out, err = _run(
        capsys, "render", CASE, "-o", tmp_path / "s.gif", "--frames", "2", "--stats", tmp_path / "s.json"
    )
    _one_line_error(rc, out, err, "interrupted after 2 of 6 frames", status=130)
    assert _files(tmp_path) == ["s.gif", "s.json"]
    assert iio.imread(tmp_path / "s.gif", index=None).shape[0] == 2
    assert len(json.loads((tmp_path / "s.json").read_text())["frames"]) == 2


def test_internal_error_is_one_line_unless_debug(tmp_path, capsys, monkeypatch):
    def bug(*a, **k):
        raise RuntimeError("simulated bug")

    monkeypatch.setattr(F, "render", bug)
    rc, out, err = _run(capsys, "render", CASE, "-o", tmp_path / "a.png")
    _one_line_error(rc, out, err, "internal error: RuntimeError: simulated bug", "--debug", status=1)
    with pytest.raises(RuntimeError, match="simulated bug"):
        cli.main(["render", CASE, "-o", str(tmp_path / "a.png"), "--debug"])
    capsys.readouterr()
    assert _files(tmp_path) == []


def test_dashsim_ctrl_c(capsys, record, monkeypatch):
    import dashsim.commands as dcommands

    def interrupt(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(dcommands, "simulate", interrupt)
    _dash_error(*_dash(capsys, "run", record), 130, "interrupted")
