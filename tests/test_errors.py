"""Issue 11: one validation layer per package -- each bad input raises its specific type
(volren.errors / dashsim.errors), still a ValueError (or TypeError for a wrong type), and the
command lines turn those into exit status 2 and anything else into exit status 1."""

from __future__ import annotations

import numpy as np
import pytest

import dashsim
from dashsim import errors as DE
from volren import errors as E
from volren.adaptive import AdaptiveOptions
from volren.camera import look_at, orthographic
from volren.classify import ct_ramp_tf, iso_tf
from volren.rendering import RenderOptions
from volren.volume import Volume, VolumeFormatError, load


def test_hierarchy_keeps_the_old_names_and_bases():
    from volren.cli import CLIError
    from volren.formats import MissingDependencyError
    from volren.images import ImageWriteError

    assert VolumeFormatError is E.VolumeFormatError and issubclass(VolumeFormatError, E.VolumeError)
    assert issubclass(MissingDependencyError, ImportError) and issubclass(MissingDependencyError, E.VolrenError)
    assert issubclass(ImageWriteError, OSError) and issubclass(ImageWriteError, E.VolrenError)
    assert issubclass(CLIError, E.VolrenError)
    for cls in (E.VolumeError, E.CameraError, E.OptionsError, E.RecordError, E.TransferFunctionError):
        assert issubclass(cls, E.VolrenError) and issubclass(cls, ValueError)
    assert issubclass(E.OptionsTypeError, TypeError) and issubclass(E.CameraTypeError, TypeError)
    assert issubclass(DE.RecordError, DE.DashsimError) and issubclass(DE.DashsimError, ValueError)


@pytest.mark.parametrize(
    "make, exc",
    [
        (lambda: Volume(np.zeros((4, 4)), name="flat"), E.VolumeError),
        (lambda: Volume(np.zeros((4, 4, 4), dtype=complex)), E.VolumeError),
        (lambda: Volume(np.zeros((4, 4, 4)), spacing=(1, 0, 1)), E.VolumeError),
        (lambda: load("no-such-volume"), E.VolumeError),
        (lambda: orthographic((20, 20, 20), size=1), E.CameraError),
        (lambda: orthographic((20, 20, 20), float("nan")), E.CameraError),
        (lambda: orthographic((20, 20, 20), size=2.5), E.CameraTypeError),
        (lambda: look_at((20, 20, 20), (10, 10, 10), (10, 10, 10)), E.CameraError),
        (lambda: RenderOptions(tile=0), E.OptionsError),
        (lambda: RenderOptions(step="1"), E.OptionsTypeError),
        (lambda: AdaptiveOptions(wmax=3), E.OptionsError),
        (lambda: AdaptiveOptions(wmax=2.0), E.OptionsTypeError),
        (lambda: ct_ramp_tf(10, 5), E.TransferFunctionError),
        (lambda: iso_tf([]), E.TransferFunctionError),
    ],
)
def test_inputs_raise_their_type(make, exc):
    with pytest.raises(exc):
        make()


def test_bad_files_are_volume_errors(tmp_path):
    bad = tmp_path / "bad.npy"
    bad.write_bytes(b"\x93NUMPY garbage")
    with pytest.raises(E.VolumeFormatError):
        load(bad)
    bad = tmp_path / "bad.den"
    bad.write_bytes(b"\x00" * 7)
    with pytest.raises(E.VolumeFormatError):
        load(bad)


def test_truncated_records_are_record_errors(tmp_path):
    from volren.adaptive import AdaptiveTrace
    from volren.tilework import TileWork

    dashsim.synthetic_head(size=16, tile=4).save(tmp_path / "tw.npz")
    cut = tmp_path / "cut.npz"
    cut.write_bytes((tmp_path / "tw.npz").read_bytes()[:200])
    for read in (TileWork.load, AdaptiveTrace.load):
        with pytest.raises(E.RecordError, match=r"cut.npz"):
            read(cut)
    with pytest.raises(DE.RecordError):
        dashsim.FrameWork.load(cut)
    with pytest.raises(DE.RecordError):  # a TileWork is not an adaptive trace: missing keys
        dashsim.AdaptiveWork.load(tmp_path / "tw.npz")
    with pytest.raises(FileNotFoundError):
        dashsim.FrameWork.load(tmp_path / "none.npz")


def test_dashsim_options_raise_their_type():
    fw = dashsim.synthetic_head(size=16, tile=4)
    with pytest.raises(DE.OptionsError):
        dashsim.simulate(fw, P=65)
    with pytest.raises(DE.OptionsTypeError):
        dashsim.simulate(fw, P=2.0)
    with pytest.raises(DE.OptionsError):
        dashsim.simulate(fw, P=4, scheme="bogus")
    with pytest.raises(DE.OptionsError):
        dashsim.DashMemory("bogus")


def test_cli_maps_library_errors_to_2_and_bugs_to_1(tmp_path, capsys, monkeypatch):
    """A library VolrenError is exit 2; a plain ValueError from inside (a bug) is exit 1."""
    from conftest import run_cli
    from volren import rendering as F

    def bad_input(*a, **k):
        raise E.CameraError("simulated bad camera")

    monkeypatch.setattr(F, "render", bad_input)
    rc, _out, err = run_cli(capsys, "render", "orientation", "-o", tmp_path / "a.png")
    assert rc == 2 and "simulated bad camera" in err and "internal" not in err

    def bug(*a, **k):
        raise ValueError("numpy said no")

    monkeypatch.setattr(F, "render", bug)
    rc, _out, err = run_cli(capsys, "render", "orientation", "-o", tmp_path / "a.png")
    assert rc == 1 and "internal error: ValueError: numpy said no" in err


def test_dashsim_cli_maps_bugs_to_1(tmp_path, capsys, monkeypatch):
    import dashsim.cli as dcli
    import dashsim.commands as dcommands

    dashsim.synthetic_head(size=16, tile=4).save(tmp_path / "tw.npz")

    def bug(*a, **k):
        raise IndexError("simulated bug")

    monkeypatch.setattr(dcommands, "simulate", bug)
    assert dcli.main(["run", str(tmp_path / "tw.npz")]) == 1
    assert "internal error: IndexError: simulated bug" in capsys.readouterr().err
    with pytest.raises(IndexError):
        dcli.main(["--debug", "run", str(tmp_path / "tw.npz")])
