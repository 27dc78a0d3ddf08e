"""Transfer functions that fit the data: defaults from the data's range for non-uint8
volumes, a warning for a volume that classifies to nothing, the CT ramp and isovalue
surfaces of the command line, matplotlib colormaps, and no recompilation when only the
transfer function changes."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import volren
from volren import classify as C
from volren import kernels
from volren.scene import TransparentVolumeWarning
from volren.volume import Volume

N = 24  # one volume shape and one image size for the whole file: few compilations
SIZE = 32


def _ball(values_air, values_shell, values_core) -> np.ndarray:
    x, y, z = np.meshgrid(*[np.arange(N) - (N - 1) / 2] * 3, indexing="ij")
    r = np.sqrt(x * x + y * y + z * z)
    out = np.where(r < 9, values_shell, values_air)
    return np.where(r < 7, values_core, out)


def _render(vol, tf=None):
    scene = volren.prepare(vol, tf)
    cam = volren.orthographic(scene.shape, 90, -36, size=SIZE)
    return volren.render(scene, cam)


def test_uint8_keeps_the_paper_defaults():
    assert C.ct_tf_for(np.zeros((4, 4, 4), np.uint8)) == C.default_ct_tf()
    assert C.density_tf_for(np.zeros((4, 4, 4), np.uint8)) == C.default_density_tf()
    assert C.ct_ramp_tf(95, 135) == C.default_ct_tf()


def test_float_unit_range_renders_by_default():
    vol = Volume(_ball(0.0, 0.9, 0.5).astype(np.float32), name="unit")
    with warnings.catch_warnings():
        warnings.simplefilter("error", TransparentVolumeWarning)
        f = _render(vol)
    assert f.stats["samples"] > 0
    assert f.rgba[..., 0].max() > 0.2


def test_int16_hounsfield_ct_renders_by_default():
    hu = _ball(-1000, 1200, 40).astype(np.int16)  # air, a bone shell, soft tissue inside
    tf = C.ct_tf_for(hu)
    assert -1000 < tf.low < tf.high < 1200
    f = _render(Volume(hu, name="hu"))
    assert f.stats["samples"] > 0 and f.rgba[..., 0].max() > 0.2


def test_transparent_volume_warns():
    vol = Volume(_ball(0, 200, 100).astype(np.uint8), name="dim")
    with pytest.warns(TransparentVolumeWarning, match="transparent"):
        volren.prepare(vol, C.ct_ramp_tf(230, 250))


def test_new_transfer_function_does_not_recompile():
    vol = Volume(_ball(0, 200, 120).astype(np.uint8), name="tf")
    a = _render(vol, C.ct_ramp_tf(95, 135))
    compiled = kernels.render_frame._cache_size()
    b = _render(vol, C.ct_ramp_tf(60, 110))
    c = _render(vol, C.ct_ramp_tf(150, 190))
    assert kernels.render_frame._cache_size() == compiled
    assert not np.array_equal(a.rgba, b.rgba) and not np.array_equal(a.rgba, c.rgba)


def test_isovalues_and_colormap():
    data = _ball(0.0, 2.0, 1.0).astype(np.float32)
    tf = C.iso_tf([0.5, 1.5], data=data)
    assert [s.opacity for s in tf.surfaces] == [0.2, 0.85]
    assert tf.value_range == C.data_range(data)
    pytest.importorskip("matplotlib")
    import matplotlib

    tf = C.iso_tf([0.5, 1.5], colormap="viridis", value_range=(0.0, 2.0))
    np.testing.assert_allclose(tf.surfaces[0].colour, matplotlib.colormaps["viridis"](0.25)[:3])
    with pytest.raises(ValueError, match="unknown colormap"):
        C.iso_tf([1.0], colormap="no-such-map")
    f = _render(Volume(data, name="iso", kind="density"), C.iso_tf([0.5, 1.5], colormap="magma", data=data))
    assert f.stats["samples"] > 0 and f.rgba[..., :3].max() > 0.1


def test_cli_transfer_function_options(tmp_path, capsys):
    from volren.cli import main

    np.save(tmp_path / "v.npy", _ball(0, 200, 120).astype(np.uint8))
    assert (
        main(
            [
                "render",
                str(tmp_path / "v.npy"),
                "--size",
                str(SIZE),
                "--ct-ramp",
                "230",
                "250",
                "-o",
                str(tmp_path / "a.png"),
            ]
        )
        == 0
    )
    err = capsys.readouterr().err
    assert "volren: warning:" in err and "transparent" in err
    assert (
        main(
            [
                "render",
                str(tmp_path / "v.npy"),
                "--size",
                str(SIZE),
                "--iso",
                "100",
                "--iso",
                "160:0.9",
                "-o",
                str(tmp_path / "b.png"),
                "--stats",
                str(tmp_path / "b.json"),
            ]
        )
        == 0
    )
    import json

    d = json.loads((tmp_path / "b.json").read_text())
    assert d["transfer_function"]["type"] == "IsoContours" and len(d["transfer_function"]["surfaces"]) == 2
    assert d["stats"]["samples"] > 0
    for bad in (
        ["--iso", "1:2"],
        ["--iso", "100", "--ct-ramp", "1", "2"],
        ["--colormap", "viridis"],
        ["--ct-ramp", "5", "1"],
    ):
        assert main(["render", str(tmp_path / "v.npy"), *bad, "-o", str(tmp_path / "c.png")]) == 2
        assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_block_count_far_apart_does_not_recompile():
    """Transfer functions whose occupied-block counts differ many times over (a small
    cube, or specks everywhere) share the kernel: the block list has one row
    per block cell whatever the transfer function (kernels.block_rows)."""
    rng = np.random.default_rng(3)
    n = 72  # 9^3 = 729 block cells: more than the 64-row minimum of a power-of-two padding
    data = np.where(rng.random((n, n, n)) < 0.02, 70, 0).astype(np.uint8)  # sparse specks everywhere
    data[30:34, 30:34, 30:34] = 250  # and one small dense cube
    vol = Volume(data, name="blocks")
    core = volren.prepare(vol, C.ct_ramp_tf(150, 190))  # the cube only
    every = volren.prepare(vol, C.ct_ramp_tf(40, 60))  # shell and specks too
    k = [int(np.sum(s.arrays.blocks[:, 0] >= 0)) for s in (core, every)]
    assert k[1] > 2 * k[0] > 0 and k[1] > 64  # more than a power of two apart
    cells = core.octree.levels[min(3, core.octree.top)].size
    assert core.arrays.blocks.shape == every.arrays.blocks.shape == (kernels.block_rows(cells), 3)
    cam = volren.orthographic(core.shape, 90, -36, size=SIZE)
    volren.render(core, cam)
    compiled = kernels.render_frame._cache_size()
    f = volren.render(every, cam)
    assert kernels.render_frame._cache_size() == compiled and f.stats["samples"] > 0
