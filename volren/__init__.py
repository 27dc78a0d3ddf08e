"""volren: a JAX volume ray tracer after Nieh & Levoy (1992).

Module names (``volren.render``, ``volren.classify``, ...) are never shadowed by the
functions re-exported here.

The public names, re-exported from the small modules that define them::

    vol = volren.load("head-scaleddown2")          # or a path, or "phantom"
    scene = volren.prepare(vol)                     # classify, shade codes, octree (cached)
    cam = volren.orthographic(scene.shape, 90, -36) # the paper's view, C reference geometry
    frame = volren.render.render(scene, cam)        # frame.rgba, frame.work (TileWork)
"""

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
