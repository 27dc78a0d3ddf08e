"""Shared fixtures.  Scenes are prepared once per session (preparation is cached in
volren.scene too) and tests reuse a few fixed image and volume shapes, so the jitted
kernel compiles only a handful of times for the whole suite."""

from __future__ import annotations

import os
import types
from pathlib import Path

import numpy as np
import pytest

import volren
from volren import shading
from volren.volume import data_dir

ROOT = Path(__file__).resolve().parents[1]

# No persistent compilation cache for the in-process command-line tests (the user's cache
# stays untouched; test_devices.py checks the cache in a subprocess of its own).
os.environ["VOLREN_CACHE_DIR"] = "off"

# The suite runs as the command line does: one XLA CPU device per core (at least 2, so the
# multi-device path is always exercised).
volren.use_cpu_devices(max(2, volren.devices.default_count()))


def have_data(name: str) -> bool:
    return (data_dir() / name).exists()


def need_data(name: str):
    return pytest.mark.skipif(not have_data(name), reason=f"shared data file {data_dir() / name} is absent")


def hand_classified(opacity: np.ndarray, code: int = shading.ZERO_NORMAL_CODE, colour=(1.0, 1.0, 1.0)):
    """A hand-made classification: given opacity (uint8), one normal code, one colour."""
    opacity = np.asarray(opacity, np.uint8)
    lut = np.tile(np.asarray(colour, np.float32), (256, 1))
    return types.SimpleNamespace(
        opacity=opacity,
        normal_code=np.full(opacity.shape, code, np.uint16),
        colour_index=np.zeros(opacity.shape, np.uint8),
        colour_lut=lut,
        shape=opacity.shape,
        c_reference=False,
    )


@pytest.fixture(scope="session")
def head2_volume():
    if not have_data("head-scaleddown2.den"):
        pytest.skip(f"shared data file {data_dir() / 'head-scaleddown2.den'} is absent")
    from volren.volume import dataset

    return dataset("head-scaleddown2")


@pytest.fixture(scope="session")
def head2_cref(head2_volume):
    from volren import prepare

    return prepare(head2_volume, c_reference=True)


@pytest.fixture(scope="session")
def head2(head2_volume):
    """head-scaleddown2 in the default mode, in its voxel geometry (unit spacing, so the
    scene has the C-reference scene's shape and the two share compiled kernels); the
    tests of physical spacing (test_spacing.py) render it with its real spacing."""
    from volren import Volume, prepare

    return prepare(Volume(head2_volume.data, name=head2_volume.name, kind=head2_volume.kind))


@pytest.fixture(scope="session")
def records(tmp_path_factory):
    """Work records with access traces of head-scaleddown4 (volren.access_trace): ``frame`` the
    C-reference nonadaptive TileWork, ``trace`` the default-mode adaptive AdaptiveTrace,
    ``plain`` that frame's TileWork without traces; paths.  Writing them checks the replay
    against the kernel's counters on every ray."""
    if not have_data("head-scaleddown4.den"):
        pytest.skip("shared data head-scaleddown4 is absent")
    from volren import access_trace, adaptive, prepare, render
    from volren.camera import orthographic
    from volren.volume import dataset

    tmp = tmp_path_factory.mktemp("memory_records")
    vol = dataset("head-scaleddown4")
    out = {}
    scene = prepare(vol, c_reference=True)
    cam = orthographic(scene.shape, 90, -36)
    f = render(scene, cam)
    access_trace.save_work(tmp / "head4.npz", f, scene, cam, accesses=True)
    out["frame"] = tmp / "head4.npz"
    scene = prepare(vol)
    cam = orthographic(scene.shape, 90, -36)
    f = adaptive.render_adaptive(scene, cam, adaptive=adaptive.AdaptiveOptions())
    access_trace.save_work(tmp / "head4-trace.npz", f, scene, cam, accesses=True)
    out["trace"] = tmp / "head4-trace.npz"
    f.work.save(tmp / "head4-plain.npz")  # a record without accesses
    out["plain"] = tmp / "head4-plain.npz"
    return out


@pytest.fixture(scope="session")
def quick_records(tmp_path_factory):
    """The quick reproduction's records (repro), rendered on first use into
    ``$VOLREN_RECORDS`` when set, else a temporary folder."""
    from repro.records import Records
    from repro.setting import setting

    folder = os.environ.get("VOLREN_RECORDS") or tmp_path_factory.mktemp("records")
    return Records(setting(quick=True), folder, progress=False)


@pytest.fixture(scope="session")
def quick_report(quick_records, tmp_path_factory):
    """``bench/report.py --quick --skip pareto`` run here (serial): its output folder."""
    from bench import report

    out = tmp_path_factory.mktemp("report")
    assert report.main(["--out", str(out), "--quick", "--records", str(quick_records.folder), "--skip", "pareto"]) == 0
    return out


def run_cli(capsys, *argv):
    """``volren`` command line in process: (exit status, stdout, stderr)."""
    from volren import cli

    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def files(d) -> list[str]:
    """Names of the files in folder ``d``, sorted."""
    return sorted(p.name for p in d.iterdir())


# Property tests (tests/test_properties.py): hypothesis profiles.  "ci" (the default) is
# fast and derandomized, so the suite repeats; "nightly" (HYPOTHESIS_PROFILE=nightly) runs
# at least 1000 random cases per invariant.  JAX's compilations dominate: those tests keep
# every compiled shape fixed across examples.
try:
    from hypothesis import HealthCheck, settings

    _common = dict(
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.function_scoped_fixture],
        print_blob=True,
    )
    settings.register_profile("ci", max_examples=12, derandomize=True, **_common)
    settings.register_profile("nightly", max_examples=1000, **_common)
    settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
except ImportError:  # hypothesis is in the test extra; without it test_properties.py is skipped
    pass
