"""What ``import volren`` and the command line's start import (issue 21, item 9).

Not timings: which modules a fresh process holds, so that a new top-level import cannot
silently bring back seconds of start-up (colour-science alone pulls in matplotlib and scipy).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# heavy or optional: each imported only where it is used
HEAVY = ("jax", "jaxlib", "colour", "OpenImageIO", "matplotlib", "scipy", "tqdm", "imageio", "PIL")


def _loaded(code: str) -> list[str]:
    """The HEAVY top-level packages in sys.modules after running ``code`` in a fresh process."""
    script = (
        f"import sys\n{code}\nimport json\n"
        f"print(json.dumps(sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r}))))"
    )
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    out = subprocess.run([sys.executable, "-c", script], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_import_volren_imports_nothing_heavy():
    assert _loaded("import volren") == []


def test_host_side_modules_stay_light():
    # loading a volume, making a camera, classifying and the command line's parser need none
    # of them either (jax comes with volren.scene / volren.rendering, scipy with resampling)
    code = (
        "import volren.volume, volren.camera, volren.classify, volren.images, volren.tilework, "
        "volren.devices, volren.cli\nvolren.use_cpu_devices()"
    )
    assert _loaded(code) == []


@pytest.mark.parametrize("name", ["render", "prepare", "Frame", "render_adaptive"])
def test_render_names_bring_jax_only(name):
    assert _loaded(f"import volren\nvolren.{name}") == ["jax", "jaxlib"]


def test_write_image_brings_openimageio_not_colour(tmp_path):
    code = (
        f"import numpy as np, volren\nvolren.write_image({str(tmp_path / 'a.png')!r}, np.zeros((2, 3, 4), np.float32))"
    )
    assert _loaded(code) == ["OpenImageIO"]


def test_lazy_names_are_the_public_api():
    import volren

    for name in volren.__all__:
        assert getattr(volren, name) is not None, name
    assert set(volren.__all__) <= set(dir(volren))
    assert not {"_LAZY", "_SUBMODULES", "__getattr__", "__dir__"} & set(dir(volren))
    from volren import images, write_image

    assert write_image is images.write_image
    with pytest.raises(AttributeError):
        volren.no_such_name  # noqa: B018
