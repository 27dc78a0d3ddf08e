"""volren: a JAX volume ray tracer after Nieh & Levoy (1992).

Module names (``volren.render``, ``volren.classify``, ...) are never shadowed by the
functions re-exported here.

The public names, re-exported from the small modules that define them::

    vol = volren.load("head-scaleddown2")          # or a path, or "phantom"
    scene = volren.prepare(vol)                     # classify, shade codes, octree (cached)
    cam = volren.orthographic(scene.shape, 90, -36) # the paper's view, C reference geometry
    frame = volren.render.render(scene, cam)        # frame.rgba, frame.work (TileWork)
"""

import os as _os

# One XLA CPU device per core (up to 8), set before JAX starts its backend: a frame's tiles
# are split among them and traced at once, which uses the cores far better than XLA's
# intra-op threads do on the small per-step operations of the ray pool.  Skipped when
# XLA_FLAGS already sets a device count; VOLREN_CPU_DEVICES=N picks N (1: no split).
if "xla_force_host_platform_device_count" not in _os.environ.get("XLA_FLAGS", ""):
    _n = int(_os.environ.get("VOLREN_CPU_DEVICES", "0") or 0) or min(_os.cpu_count() or 1, 8)
    _os.environ["XLA_FLAGS"] = (_os.environ.get("XLA_FLAGS", "")
                                + f" --xla_force_host_platform_device_count={_n}").strip()

from .camera import Camera, look_at, orthographic, reference_sequence, rotation_sequence
from .classify import IsoContour, IsoContours, RegionBoundary
from . import render  # the module: volren.render.render(scene, camera, options)
from .render import Frame, RenderOptions, Scene, prepare, render_sequence, scene_from_classified
from .tilework import TileWork
from .volume import Volume, dataset, load

__all__ = ["Camera", "Frame", "IsoContour", "IsoContours", "RegionBoundary", "RenderOptions", "Scene",
           "TileWork", "Volume", "dataset", "load", "look_at", "orthographic", "prepare",
           "reference_sequence", "render", "render_sequence", "rotation_sequence",
           "scene_from_classified"]
