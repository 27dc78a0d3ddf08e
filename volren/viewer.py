"""``volren.view(scene)``: an ipywidgets viewer for Jupyter (the ``notebooks`` extra).

Two angle sliders (the paper's ``angle_x``, ``angle_y``, orthographic) and the frame as
a PNG image, re-rendered on every slider move.  A new view recompiles nothing (the
camera is traced), so after the first frame it runs at the renderer's frame rate:
``head-scaleddown2`` at 208 x 208 takes about 40 ms a frame on this 2-core machine
(measured 2026-12-16 under a load average of 5).
"""

from __future__ import annotations

from .formats import require

__all__ = ["view"]


def view(scene, *, size: int | None = None, angles=(90.0, -36.0), options=None, adaptive=None):
    """An ipywidgets ``VBox`` (sliders, image, a line of figures) showing ``scene``.

    ``size``: image side in pixels (default: the C reference's side for the scene);
    ``options``: :class:`volren.RenderOptions`; ``adaptive``: an
    :class:`volren.AdaptiveOptions` renders adaptively.  The box's ``update()`` renders
    the current angles again; its ``frame`` attribute is the last :class:`volren.Frame`.
    """
    widgets = require("ipywidgets", "volren.view", extra="notebooks")
    from .adaptive import render_adaptive
    from .camera import orthographic
    from .rendering import render

    ax = widgets.FloatSlider(value=float(angles[0]), min=-180.0, max=180.0, step=1.0, description="angle x")
    ay = widgets.FloatSlider(value=float(angles[1]), min=-180.0, max=180.0, step=1.0, description="angle y")
    image = widgets.Image(format="png")
    figures = widgets.Label()
    box = widgets.VBox([widgets.HBox([ax, ay]), image, figures])

    def update(change=None):
        cam = orthographic(scene.shape, ax.value, ay.value, size=size)
        frame = render(scene, cam, options) if adaptive is None else render_adaptive(scene, cam, options, adaptive)
        image.value = frame._repr_png_()
        s = frame.stats
        figures.value = (
            f"{cam.width} x {cam.height}, {s['rays_traced']} rays, {s['samples']} samples, "
            f"{1e3 * float(s['seconds']):.0f} ms"
        )
        box.frame = frame

    ax.observe(update, names="value")
    ay.observe(update, names="value")
    box.update = update
    update()
    return box
