"""Options parse as a user types them (no rendering: the parser and the transfer function
the options make)."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from conftest import run_cli
from volren.cli.parser import build_parser


def _render_args(*extra):
    return build_parser().parse_args(["render", "x.den", "-o", "o.png", *extra])


@pytest.mark.parametrize(
    "typed, expect",
    [
        (["--ct-ramp", "-5e2", "3e2"], [-500.0, 300.0]),
        (["--ct-ramp", "-1.5E-3", "-.5"], [-0.0015, -0.5]),
        (["--ct-ramp", "-1024", "3071"], [-1024.0, 3071.0]),
    ],
)
def test_negative_numbers_in_every_notation_are_values(typed, expect):
    assert _render_args(*typed).ct_ramp == expect


def test_negative_angles_and_isovalues():
    a = _render_args("--angles", "-3.6e1", "-1E1", "--iso", "-0.5:0.3", "--iso", "-1e-3", "--iso", "-2:1e-1")
    assert a.angles == [-36.0, -10.0]
    assert a.iso == [(-0.5, 0.3), (-0.001, None), (-2.0, 0.1)]


def test_an_unknown_dash_word_is_still_an_option_error(capsys):
    rc, _out, err = run_cli(capsys, "render", "x.den", "-o", "o.png", "--ct-ramp", "-x", "3")
    assert rc == 2 and "--ct-ramp" in err and "Traceback" not in err


def test_c_reference_takes_a_ramp_the_user_can_type():
    """--c-reference --ct-ramp 95 130: the gradient scale scaled with the ramp (1.75 x 35 =
    61.25) rounded to the whole units of the C tables, so preparing the scene works."""
    from volren.cli.inputs import _transfer_function
    from volren.scene import prepare
    from volren.volume import Volume

    args = _render_args("--c-reference", "--ct-ramp", "95", "130")
    vol = Volume(np.random.default_rng(0).integers(0, 255, (12, 12, 8), dtype=np.uint8), kind="ct")
    tf = _transfer_function(args, vol)
    assert (tf.low, tf.high, tf.grad_scale) == (95.0, 130.0, 61.0)
    prepare(vol, tf, c_reference=True)  # the C reference's tables accept it


@pytest.mark.parametrize("ramp", [("95.5", "130"), ("-5", "130"), ("95", "300")])
def test_c_reference_ramp_outside_its_tables_names_the_option(capsys, tmp_path, ramp):
    rc, _out, err = run_cli(capsys, "render", "phantom", "-o", tmp_path / "o.png", "--c-reference", "--ct-ramp", *ramp)
    assert rc == 2 and "--ct-ramp" in err and "grad_scale" not in err
    assert not (tmp_path / "o.png").exists()


def test_the_parser_class_is_used_by_both_commands():
    p = build_parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    for name in ("render", "info"):
        assert sub.choices[name]._negative_number_matcher.match("-5e2")


@pytest.mark.parametrize("fps", ["0.001", "150"])
def test_gif_frame_rate_outside_what_a_gif_holds_fails_before_rendering(capsys, tmp_path, fps):
    """GIF delays are 16-bit hundredths of a second: --fps 0.001 (1000 s a frame) used to
    render every frame and then lose them all."""
    rc, _out, err = run_cli(capsys, "render", "phantom", "-o", tmp_path / "a.gif", "--frames", "1", "--fps", fps)
    assert rc == 2 and "--fps" in err and "frames a second" in err
    assert list(tmp_path.iterdir()) == []


def test_write_gif_refuses_the_rate_itself(tmp_path):
    from volren.errors import VolrenError
    from volren.images import GIF_FPS_RANGE, write_gif

    frames = [np.full((4, 4, 3), v, np.uint8) for v in (0, 200)]
    with pytest.raises(VolrenError, match="frames a second"):
        write_gif(tmp_path / "a.gif", frames, fps=0.001)
    write_gif(tmp_path / "b.gif", frames, fps=GIF_FPS_RANGE[0])  # the slowest rate a GIF holds
    assert (tmp_path / "b.gif").stat().st_size > 0
    # identical frames in a row become one frame of their summed delay: refused where it overflows
    with pytest.raises(VolrenError, match="identical frames"):
        write_gif(tmp_path / "c.gif", [frames[0]] * 3, fps=0.002)
    assert not (tmp_path / "c.gif").exists()
