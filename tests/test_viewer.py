"""volren.view: the ipywidgets viewer renders on every slider move (no frontend needed)."""

from __future__ import annotations

import numpy as np
import pytest

import volren
from volren.phantoms import phantom_orientation


def test_viewer_follows_the_sliders():
    pytest.importorskip("ipywidgets")
    scene = volren.prepare(phantom_orientation((24, 24, 24)))
    box = volren.view(scene, size=32)
    first = box.children[1].value
    assert first[:8] == b"\x89PNG\r\n\x1a\n"
    a = box.frame.rgba.copy()
    box.children[0].children[1].value = 10.0  # angle y
    assert not np.array_equal(box.frame.rgba, a)
    assert box.children[1].value != first and "32 x 32" in box.children[2].value


def test_viewer_names_its_extra(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "ipywidgets", None)
    with pytest.raises(ImportError, match=r"volren\[notebooks\]"):
        volren.view(None)
