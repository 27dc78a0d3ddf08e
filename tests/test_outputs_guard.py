"""No output ever replaces an input or anything that is not a regular file (dashsim.files),
in the shared checker and in every command of both packages.

Every command case here fails before any rendering or simulation, so no kernel compiles;
inputs are small files made in tmp_path (the shared data is never a write target).
"""

from __future__ import annotations

import json
import os
import socket
import stat
from pathlib import Path

import numpy as np
import pytest

from conftest import run_cli
from dashsim import files as F
from dashsim.errors import OutputError


def _digest(p: Path) -> bytes:
    return p.read_bytes()


@pytest.fixture
def den(tmp_path):
    """A small .den volume: an input of volren's commands."""
    from volren.formats import write_den

    p = tmp_path / "scan.den"
    write_den(p, np.arange(8 * 8 * 4, dtype=np.uint8).reshape(8, 8, 4))
    return p


@pytest.fixture
def record(tmp_path):
    """A small TileWork record: an input of dashsim's commands."""
    from dashsim.work import synthetic_head

    p = tmp_path / "tw.npz"
    synthetic_head(size=32, tile=4).save(p)
    return p


# --- the checker ---------------------------------------------------------------------------


def test_missing_target_in_an_existing_folder_is_allowed(tmp_path):
    assert F.check_output(tmp_path / "new.json") == tmp_path / "new.json"
    with pytest.raises(OutputError, match="does not exist"):
        F.check_output(tmp_path / "no" / "new.json")


def test_targets_that_are_not_regular_files_are_refused(tmp_path):
    with pytest.raises(OutputError, match="is a directory"):
        F.check_output(tmp_path)
    if os.path.exists(os.devnull) and stat.S_ISCHR(os.stat(os.devnull).st_mode):
        with pytest.raises(OutputError, match="character device"):
            F.check_output(os.devnull)
    if hasattr(os, "mkfifo"):
        fifo = tmp_path / "pipe.json"
        os.mkfifo(fifo)
        with pytest.raises(OutputError, match="named pipe"):  # refused, not opened (which would hang)
            F.check_output(fifo)
    sock_path = tmp_path / "s.png"
    if hasattr(socket, "AF_UNIX"):
        with socket.socket(socket.AF_UNIX) as s:
            s.bind(str(sock_path))
            with pytest.raises(OutputError, match="socket"):
                F.check_output(sock_path)
    link = tmp_path / "to_dir.json"
    link.symlink_to(tmp_path, target_is_directory=True)
    with pytest.raises(OutputError, match="is a directory"):  # a link is what it points to
        F.check_output(link)


def test_an_input_is_refused_under_every_spelling(tmp_path):
    src = tmp_path / "in.npz"
    src.write_bytes(b"data")
    hard = tmp_path / "hard.npz"
    os.link(src, hard)
    soft = tmp_path / "soft.npz"
    soft.symlink_to(src)
    (tmp_path / "sub").mkdir()
    other = tmp_path / "other.npz"
    other.write_bytes(b"x")
    with F.protecting_inputs([src]):
        for p in (src, tmp_path / "sub" / ".." / "in.npz", hard, soft, Path(os.path.relpath(src))):
            with pytest.raises(OutputError, match="is an input of this run"):
                F.check_output(p, "--json")
        assert F.check_output(other) == other  # an existing file that is no input may be replaced
    assert F.check_output(src) == src  # outside a run (library use): inputs are not tracked


def test_a_folder_input_protects_its_files(tmp_path):
    series = tmp_path / "series"
    series.mkdir()
    for i in range(3):
        (series / f"s{i}.dcm").write_bytes(b"slice")
    with F.protecting_inputs([series]), pytest.raises(OutputError, match="input"):
        F.check_output(series / "s1.dcm")


def test_an_input_announced_later_is_refused_at_the_move(tmp_path):
    """check_output runs again just before the move: a file read while the output was
    being made (a reader's note_input) is not replaced, the temporary file is removed."""
    src = tmp_path / "volume.den"
    src.write_bytes(b"voxels")
    with F.protecting_inputs(), pytest.raises(OutputError, match="input"), F.atomic_target(src, "--stats") as tmp:
        F.note_input(src)
        tmp.write_bytes(b"{}")
    assert src.read_bytes() == b"voxels"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["volume.den"]


def test_note_input_outside_a_run_is_a_no_op(tmp_path):
    p = tmp_path / "a.txt"
    p.write_text("a")
    F.note_input(p)
    F.write_text(p, "b")
    assert p.read_text() == "b"


def test_volren_atomic_raises_volrens_error(tmp_path):
    from volren.atomic import atomic_target
    from volren.errors import OutputError as VolrenOutputError
    from volren.errors import VolrenError

    with pytest.raises(VolrenOutputError, match="is a directory") as ei, atomic_target(tmp_path):
        pass
    assert isinstance(ei.value, VolrenError) and isinstance(ei.value, OSError)


# --- volren's commands -----------------------------------------------------------------------


def _refused(rc, out, err, *needles):
    assert rc == 2, err
    assert "Traceback" not in err + out
    line = err.strip().splitlines()[-1]
    assert line.startswith("volren: error: "), err
    for n in needles:
        assert n in line, (n, err)


def test_render_stats_onto_the_input_volume(tmp_path, capsys, den):
    before = _digest(den)
    _refused(*run_cli(capsys, "render", den, "-o", tmp_path / "out.png", "--stats", den), "--stats", "input")
    # another spelling of the same file
    _refused(
        *run_cli(capsys, "render", den, "-o", tmp_path / "out.png", "--stats", tmp_path / "." / "scan.den"), "input"
    )
    assert _digest(den) == before
    assert not (tmp_path / "out.png").exists()


def test_render_image_onto_a_link_to_the_input(tmp_path, capsys, den):
    before = _digest(den)
    hard = tmp_path / "out.png"
    os.link(den, hard)  # out.png is scan.den under another name
    _refused(*run_cli(capsys, "render", den, "-o", hard), "output", "input")
    soft = tmp_path / "soft.tif"
    soft.symlink_to(den)
    _refused(*run_cli(capsys, "render", den, "-o", soft), "input")
    assert _digest(den) == before


def test_render_numbered_frames_onto_the_input(tmp_path, capsys, den):
    """A sequence writes OUT_000 ... OUT_002: one of them being the input is refused before
    the first frame."""
    os.link(den, tmp_path / "seq_001.png")
    _refused(*run_cli(capsys, "render", den, "-o", tmp_path / "seq.png", "--frames", "1"), "input")
    assert not (tmp_path / "seq_000.png").exists()


def test_render_outputs_that_are_not_files(tmp_path, capsys, den):
    _refused(*run_cli(capsys, "render", den, "-o", tmp_path / "out.png", "--stats", os.devnull), "device")
    if hasattr(os, "mkfifo"):
        os.mkfifo(tmp_path / "pipe.json")
        _refused(
            *run_cli(capsys, "render", den, "-o", tmp_path / "out.png", "--stats", tmp_path / "pipe.json"), "named pipe"
        )
    (tmp_path / "d.png").mkdir()
    _refused(*run_cli(capsys, "render", den, "-o", tmp_path / "d.png"), "is a directory")


def test_render_onto_a_data_set_source(tmp_path, capsys, monkeypatch):
    """A data set named by its name (head-scaleddown4): its source file is an input."""
    from volren.formats import write_den

    monkeypatch.setenv("VOLREN_DATA", str(tmp_path))
    src = tmp_path / "head-scaleddown4.den"
    write_den(src, np.zeros((8, 8, 4), np.uint8))
    before = _digest(src)
    _refused(*run_cli(capsys, "render", "head-scaleddown4", "-o", tmp_path / "o.png", "--stats", src), "input")
    assert _digest(src) == before


def test_render_work_record_onto_an_input(tmp_path, capsys):
    """A volume file with an .npz name is not a format; a .npy volume and --work naming its
    hard link is."""
    vol = tmp_path / "v.npy"
    np.save(vol, np.zeros((8, 8, 4), np.uint8))
    os.link(vol, tmp_path / "w.npz")
    _refused(*run_cli(capsys, "render", vol, "-o", tmp_path / "o.png", "--work", tmp_path / "w.npz"), "--work", "input")


# --- dashsim's commands ----------------------------------------------------------------------


def _dash(capsys, *argv):
    from dashsim.cli import main

    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def _dash_refused(rc, out, err, *needles):
    assert rc == 2, err
    assert "Traceback" not in err + out
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dashsim: error: "), err
    for n in needles:
        assert n in lines[0], (n, err)


@pytest.mark.parametrize("flag", ["--json", "--timeline", "--owners"])
def test_dashsim_run_outputs_onto_the_record(tmp_path, capsys, record, flag):
    before = _digest(record)
    _dash_refused(*_dash(capsys, "run", record, "--P", "4", flag, record), flag, "input")
    os.link(record, tmp_path / "same.png")
    _dash_refused(*_dash(capsys, "run", record, "--P", "4", flag, tmp_path / "same.png"), "input")
    assert _digest(record) == before


def test_dashsim_outputs_onto_the_costs_file(tmp_path, capsys):
    costs = tmp_path / "costs.json"
    from dashsim.costs import default_costs

    costs.write_text(json.dumps(default_costs().as_dict()))
    before = _digest(costs)
    _dash_refused(*_dash(capsys, "run", "synthetic:32", "--P", "4", "--costs", costs, "--json", costs), "input")
    _dash_refused(*_dash(capsys, "sweep", "synthetic:32", "--P", "1,4", "--costs", costs, "--json", costs), "input")
    assert _digest(costs) == before


def test_dashsim_sweep_and_fit_outputs(tmp_path, capsys, record):
    before = _digest(record)
    _dash_refused(*_dash(capsys, "sweep", record, "--P", "1,4", "--no-progress", "--json", record), "input")
    _dash_refused(*_dash(capsys, "fit", "--json", os.devnull), "device")
    assert _digest(record) == before
    if hasattr(os, "mkfifo"):
        os.mkfifo(tmp_path / "p.json")
        _dash_refused(*_dash(capsys, "run", record, "--P", "4", "--json", tmp_path / "p.json"), "named pipe")


def test_dashsim_plots_are_written_atomically(tmp_path, capsys):
    """sweep --plots: every picture through the atomic writer (no temporary file left)."""
    rc, _out, err = _dash(
        capsys,
        "sweep",
        "synthetic:32",
        "--P",
        "1,4",
        "--schemes",
        "task-queue",
        "--no-progress",
        "--plots",
        tmp_path / "plots",
    )
    assert rc == 0, err
    names = sorted(p.name for p in (tmp_path / "plots").iterdir())
    assert "speedups.png" in names and not [n for n in names if n.startswith(".")]
