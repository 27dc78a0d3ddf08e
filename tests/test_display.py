"""Display: Frame.srgb8(), Frame._repr_png_ (Jupyter), animated GIFs of rotation sequences."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

import volren
from volren import images as I
from volren.phantoms import phantom_orientation

SHAPE = (24, 24, 24)
SIZE = 32


@pytest.fixture(scope="module")
def frames():
    scene = volren.prepare(phantom_orientation(SHAPE))
    cref = volren.prepare(phantom_orientation(SHAPE), c_reference=True)
    cam = volren.orthographic(scene.shape, 90, -36, size=SIZE)
    return volren.render(scene, cam), volren.render(cref, cam)


def test_srgb8_is_what_a_png_holds(tmp_path, frames):
    f, _ = frames
    img = f.srgb8()
    assert img.shape == (SIZE, SIZE, 3) and img.dtype == np.uint8 and img.max() > 0
    I.write_image(tmp_path / "f.png", f.rgba)
    np.testing.assert_array_equal(np.rint(I.read_image(tmp_path / "f.png", linear=False) * 255), img)


def test_c_reference_srgb8_is_its_8bit_output(frames):
    _, c = frames
    img = c.srgb8()
    for ch in range(3):
        np.testing.assert_array_equal(img[..., ch], c.pixels8())


def test_repr_png(tmp_path, frames):
    f, _ = frames
    data = f._repr_png_()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    (tmp_path / "r.png").write_bytes(data)
    np.testing.assert_array_equal(np.rint(I.read_image(tmp_path / "r.png", linear=False) * 255), f.srgb8())


def test_write_gif(tmp_path, frames):
    iio = pytest.importorskip("imageio.v3")
    f, c = frames
    I.write_gif(tmp_path / "a.gif", [f.srgb8(), c.srgb8()], fps=10)
    back = iio.imread(tmp_path / "a.gif")
    assert back.shape == (2, SIZE, SIZE, 3)
    assert not [p for p in tmp_path.iterdir() if ".tmp" in p.name]
    with pytest.raises(ValueError, match="unsupported image extension"):
        I.write_gif(tmp_path / "a.png", [f.srgb8()])


def test_gif_needs_the_display_extra(tmp_path, frames, monkeypatch):
    monkeypatch.setitem(sys.modules, "imageio.v3", None)
    monkeypatch.setitem(sys.modules, "imageio", None)
    with pytest.raises(ValueError, match=r"pip install 'volren\[display\]'"):
        I.write_gif(tmp_path / "a.gif", [frames[0].srgb8()])


def test_cli_rotation_sequence_as_gif(tmp_path, capsys):
    iio = pytest.importorskip("imageio.v3")
    from volren.cli import main

    np.save(tmp_path / "v.npy", phantom_orientation(SHAPE).data)
    out, stats = tmp_path / "seq.gif", tmp_path / "s.json"
    assert (
        main(
            [
                "render",
                str(tmp_path / "v.npy"),
                "--size",
                str(SIZE),
                "--frames",
                "2",
                "-o",
                str(out),
                "--stats",
                str(stats),
                "--fps",
                "5",
            ]
        )
        == 0
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.json", "seq.gif", "v.npy"]  # no numbered files
    d = json.loads(stats.read_text())
    assert d["outputs"] == [str(out)] and len(d["frames"]) == 6
    # GIF writers merge identical consecutive frames (the third sequence holds its view)
    assert iio.imread(out).shape[1:] == (SIZE, SIZE, 3) and 2 <= iio.imread(out).shape[0] <= 6
    assert main(["render", str(tmp_path / "v.npy"), "--fps", "5", "-o", str(tmp_path / "x.png")]) == 2
    capsys.readouterr()
