"""volren: a JAX volume ray tracer after Nieh & Levoy (1992).

The user-facing API::

    volren.use_cpu_devices()                        # optional, first: one XLA CPU device per core
    vol = volren.load("head-scaleddown2")           # or a path, or "phantom"
    scene = volren.prepare(vol)                     # classify, normal codes, octree (cached)
    cam = volren.orthographic(scene.shape, 90, -36) # the paper's view, C reference geometry
    frame = volren.render(scene, cam)               # frame.rgba, frame.work (TileWork)
    af = volren.render_adaptive(scene, cam, adaptive=volren.AdaptiveOptions(wmax=4))

Data flow: volume -> scene (:mod:`volren.scene`) -> kernels (:mod:`volren.kernels`) ->
frame (:mod:`volren.rendering`, :mod:`volren.adaptive`) -> TileWork / AdaptiveTrace records,
which ``dashsim`` replays.

Importing ``volren`` is cheap: the names below are looked up in their modules on first
use (PEP 562), so jax is imported by the first ``volren.render`` / ``volren.prepare`` (or
``import volren.rendering``), OpenImageIO by the first image read or write, colour-science by
the first colour difference, scipy by the first resampling; ``tests/test_startup.py``
checks that ``import volren`` imports none of them.
"""

import importlib as _importlib

from . import errors
from .errors import CameraError, OptionsError, RecordError, VolrenError, VolumeError

# name -> the submodule that defines it (imported when the name is first asked for)
_LAZY = {
    "AdaptiveOptions": "adaptive",
    "AdaptiveTrace": "adaptive_trace",
    "render_adaptive": "adaptive",
    "Camera": "camera",
    "look_at": "camera",
    "orthographic": "camera",
    "reference_sequence": "camera",
    "rotation_sequence": "camera",
    "IsoContour": "classify",
    "IsoContours": "classify",
    "RegionBoundary": "classify",
    "use_compilation_cache": "devices",
    "use_cpu_devices": "devices",
    "Frame": "rendering",
    "RenderOptions": "rendering",
    "render": "rendering",
    "render_sequence": "sequence",
    "read_image": "images",
    "write_image": "images",
    "Scene": "scene",
    "prepare": "scene",
    "scene_from_classified": "scene",
    "TileWork": "tilework",
    "view": "viewer",
    "Volume": "volume",
    "dataset": "volume",
    "load": "volume",
}
# the submodules an eager ``import volren`` used to leave as attributes (dir() keeps them)
_SUBMODULES = (
    "access_trace",
    "adaptive",
    "atomic",
    "camera",
    "classify",
    "devices",
    "distributed",
    "errors",
    "formats",
    "images",
    "kernels",
    "octree",
    "rendering",
    "scene",
    "shading",
    "tilework",
    "transfer",
    "viewer",
    "volume",
)


def __getattr__(name: str):
    mod = _LAZY.get(name)
    if mod is not None:
        value = getattr(_importlib.import_module(f".{mod}", __name__), name)
        globals()[name] = value  # once: later lookups are plain attribute reads
        return value
    if name in _SUBMODULES:
        return _importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    """What an eager import showed: the public names, the submodules and the module dunders."""
    names = set(globals()) | set(_LAZY) | set(_SUBMODULES)
    return sorted(n for n in names if not n.startswith("_") or (n.endswith("__") and n not in _OWN))


_OWN = ("__getattr__", "__dir__")

__all__ = [
    "AdaptiveOptions",
    "AdaptiveTrace",
    "Camera",
    "CameraError",
    "Frame",
    "IsoContour",
    "IsoContours",
    "OptionsError",
    "RecordError",
    "RegionBoundary",
    "RenderOptions",
    "Scene",
    "TileWork",
    "Volume",
    "VolrenError",
    "VolumeError",
    "dataset",
    "errors",
    "images",
    "load",
    "look_at",
    "orthographic",
    "prepare",
    "read_image",
    "reference_sequence",
    "render",
    "render_adaptive",
    "render_sequence",
    "rotation_sequence",
    "scene_from_classified",
    "use_compilation_cache",
    "use_cpu_devices",
    "view",
    "write_image",
]
