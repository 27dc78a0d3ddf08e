"""Shared fixtures.  Scenes are prepared once per session (preparation is cached in
volren.render too) and tests reuse a few fixed image and volume shapes, so the jitted
kernel compiles only a handful of times for the whole suite."""

from __future__ import annotations

import types

import numpy as np
import pytest

from volren import shading
from volren.volume import data_dir


def have_data(name: str) -> bool:
    return (data_dir() / name).exists()


def need_data(name: str):
    return pytest.mark.skipif(not have_data(name), reason=f"shared data file {data_dir() / name} is absent")


def hand_classified(opacity: np.ndarray, code: int = shading.ZERO_NORMAL_CODE, colour=(1.0, 1.0, 1.0)):
    """A hand-made classification: given opacity (uint8), one normal code, one colour."""
    opacity = np.asarray(opacity, np.uint8)
    lut = np.tile(np.asarray(colour, np.float32), (256, 1))
    return types.SimpleNamespace(opacity=opacity, normal_code=np.full(opacity.shape, code, np.uint16),
                                 colour_index=np.zeros(opacity.shape, np.uint8), colour_lut=lut,
                                 shape=opacity.shape, c_reference=False)


@pytest.fixture(scope="session")
def head2_volume():
    if not have_data("head-scaleddown2.den"):
        pytest.skip(f"shared data file {data_dir() / 'head-scaleddown2.den'} is absent")
    from volren.volume import dataset
    return dataset("head-scaleddown2")


@pytest.fixture(scope="session")
def head2_cref(head2_volume):
    from volren.render import prepare
    return prepare(head2_volume, c_reference=True)


@pytest.fixture(scope="session")
def head2(head2_volume):
    from volren.render import prepare
    return prepare(head2_volume)


@pytest.fixture(scope="session")
def records(tmp_path_factory):
    """Work records with access traces of head-scaleddown4 (volren.accesses): ``frame`` the
    C-reference nonadaptive TileWork, ``trace`` the default-mode adaptive AdaptiveTrace,
    ``plain`` that frame's TileWork without traces; paths.  Writing them checks the replay
    against the kernel's counters on every ray."""
    if not have_data("head-scaleddown4.den"):
        pytest.skip("shared data head-scaleddown4 is absent")
    from volren import accesses, adaptive, render
    from volren.camera import orthographic
    from volren.volume import dataset

    tmp = tmp_path_factory.mktemp("memory_records")
    vol = dataset("head-scaleddown4")
    out = {}
    scene = render.prepare(vol, c_reference=True)
    cam = orthographic(scene.shape, 90, -36)
    f = render.render(scene, cam)
    accesses.save_work(tmp / "head4.npz", f, scene, cam, accesses=True)
    out["frame"] = tmp / "head4.npz"
    scene = render.prepare(vol)
    f = adaptive.render_adaptive(scene, cam, adaptive=adaptive.AdaptiveOptions())
    accesses.save_work(tmp / "head4-trace.npz", f, scene, cam, accesses=True)
    out["trace"] = tmp / "head4-trace.npz"
    f.work.save(tmp / "head4-plain.npz")  # a record without accesses
    out["plain"] = tmp / "head4-plain.npz"
    return out


