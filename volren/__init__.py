"""volren: a JAX volume ray tracer after Nieh & Levoy (1992).

The user-facing API::

    volren.use_cpu_devices()                        # optional, first: one XLA CPU device per core
    vol = volren.load("head-scaleddown2")           # or a path, or "phantom"
    scene = volren.prepare(vol)                     # classify, normal codes, octree (cached)
    cam = volren.orthographic(scene.shape, 90, -36) # the paper's view, C reference geometry
    frame = volren.render(scene, cam)               # frame.rgba, frame.work (TileWork)
    af = volren.render_adaptive(scene, cam, adaptive=volren.AdaptiveOptions(wmax=4))

Data flow: volume -> scene (:mod:`volren.scene`) -> kernels (:mod:`volren.kernels`) ->
frame (:mod:`volren.frame`, :mod:`volren.adaptive`) -> TileWork / AdaptiveTrace records,
which ``dashsim`` replays.
"""

from . import errors, images
from .adaptive import AdaptiveOptions, AdaptiveTrace, render_adaptive
from .camera import Camera, look_at, orthographic, reference_sequence, rotation_sequence
from .classify import IsoContour, IsoContours, RegionBoundary
from .devices import use_compilation_cache, use_cpu_devices
from .errors import CameraError, OptionsError, RecordError, VolrenError, VolumeError
from .frame import Frame, RenderOptions, render, render_sequence
from .images import read_image, write_image
from .scene import Scene, prepare, scene_from_classified
from .tilework import TileWork
from .viewer import view
from .volume import Volume, dataset, load

__all__ = ["AdaptiveOptions", "AdaptiveTrace", "Camera", "CameraError", "Frame", "IsoContour", "IsoContours",
           "OptionsError", "RecordError", "RegionBoundary", "RenderOptions", "Scene", "TileWork", "Volume",
           "VolrenError", "VolumeError", "dataset", "errors", "images",
           "load", "look_at", "orthographic", "prepare", "read_image", "reference_sequence",
           "render", "render_adaptive", "render_sequence", "rotation_sequence",
           "scene_from_classified", "use_compilation_cache", "use_cpu_devices", "view", "write_image"]
