"""Sequences of views: :func:`render_sequence` (one compiled kernel for all of them; over
several processes split by tiles or by frames, :mod:`volren.distributed`)."""

from __future__ import annotations

from collections.abc import Iterator

from . import distributed
from .adaptive import AdaptiveOptions, render_adaptive
from .rendering import Frame, RenderOptions, render
from .scene import Scene


def render_sequence(
    scene: Scene,
    cameras,
    options: RenderOptions | None = None,
    progress: bool = False,
    *,
    adaptive: AdaptiveOptions | None = None,
    split: str = "tiles",
) -> Iterator[Frame]:
    """Render several views; yields their Frames in order (:func:`volren.render`, or
        :func:`volren.render_adaptive` with ``adaptive``).

        ``split`` matters after :func:`volren.distributed.initialize`: ``"tiles"`` (default)
        splits each frame's tiles over the devices of every process; ``"frames"`` gives each
        process every N-th frame on its own devices, then shares them, so every process
        yields every frame either way (the same frames: a frame does not depend on where it
        is traced).  In one process both are the same.  Options are checked at the call; the
    frames are rendered as they are asked for.
    """
    distributed.check_split(split)
    if adaptive is not None and not isinstance(adaptive, AdaptiveOptions):
        from .errors import OptionsTypeError

        raise OptionsTypeError(f"adaptive must be AdaptiveOptions or None, got {type(adaptive).__name__}")

    def one(cam) -> Frame:
        return render(scene, cam, options) if adaptive is None else render_adaptive(scene, cam, options, adaptive)

    cams = list(cameras)
    frames = (
        distributed.split_frames(one, cams)
        if split == "frames" and distributed.process_count() > 1
        else (one(cam) for cam in cams)
    )
    if progress:
        from tqdm import tqdm

        frames = tqdm(frames, total=len(cams), desc="frames", unit="frame")
    return iter(frames)
