"""The record of an adaptive frame (:class:`AdaptiveTrace`): its regions, splits and traced rays.

:func:`volren.adaptive.render_adaptive` makes it (``frame.trace``); the simulator reads the
same ``.npz`` as :class:`dashsim.AdaptiveWork` (keys: :data:`dashsim.schema.TRACE_KEYS`) to
replay the paper's parallel protocol.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .atomic import atomic_target
from .errors import reading_record
from .tilework import tile_grid


@dataclass(frozen=True, eq=False)
class AdaptiveTrace:
    """What an adaptive frame did, as plain NumPy arrays (for the simulator's replay).

    Regions, one row per region examined (every level), in level order:
    ``region_size`` (R,) side b; ``region_xy`` (R, 2) top-left pixel (x, y);
    ``region_tile`` (R,) scan-line tile index of that pixel; ``region_corners`` (R, 4)
    pixel indices ``y * width + x`` of the corners (x, y), (x+b, y), (x, y+b), (x+b, y+b),
    -1 where outside the image; ``region_split`` (R,) bool; ``region_parent`` (R,) index
    of the parent region (-1 at the top level).
    Pixels, (h, w): ``traced`` bool; ``traced_level`` int8 (the level whose kernel call
    traced it, 0 first; -1 untraced); ``samples``, ``cells_visited``, ``cells_skipped``
    int32 (each traced ray's own work); ``colour`` float32 (h, w, 4) of traced pixels.
    The rule: ``threshold``, ``compare``, ``metric``, ``c_reference``.
    """

    wmax: int
    tile: int
    width: int
    height: int
    region_size: np.ndarray
    region_xy: np.ndarray
    region_tile: np.ndarray
    region_corners: np.ndarray
    region_split: np.ndarray
    region_parent: np.ndarray
    traced: np.ndarray
    traced_level: np.ndarray
    samples: np.ndarray
    cells_visited: np.ndarray
    cells_skipped: np.ndarray
    colour: np.ndarray
    threshold: float = 16.0  # the rule that decided the splits
    compare: str = ">"
    metric: str = "maxdiff"
    c_reference: bool = False  # corner values were 8-bit (the C reference's pixels)
    level_seconds: list = field(default_factory=list)

    _ARRAYS = (
        "region_size",
        "region_xy",
        "region_tile",
        "region_corners",
        "region_split",
        "region_parent",
        "traced",
        "traced_level",
        "samples",
        "cells_visited",
        "cells_skipped",
        "colour",
    )

    def arrays(self) -> dict:
        """The ``.npz`` record (dashsim's ``dashsim.schema`` reads it)."""
        return dict(
            wmax=self.wmax,
            tile=self.tile,
            width=self.width,
            height=self.height,
            threshold=self.threshold,
            compare=self.compare,
            metric=self.metric,
            c_reference=self.c_reference,
            **{k: getattr(self, k) for k in self._ARRAYS},
        )

    def save(self, path: str | Path, extra: dict | None = None) -> None:
        """Write an ``.npz`` (atomically: temporary file, then rename); ``extra``: more
        arrays for the same file (e.g. the access trace, :mod:`volren.access_trace`)."""
        with atomic_target(path) as tmp, open(tmp, "xb") as fh:
            np.savez(fh, **self.arrays(), **(extra or {}))

    @classmethod
    def load(cls, path: str | Path) -> AdaptiveTrace:
        with reading_record(path, "AdaptiveTrace"), np.load(path) as z:
            from dashsim.schema import scalar, scalar_float, scalar_str  # the rule's fields, checked and named

            sizes = _checked_sizes(z)
            return cls(
                **sizes,
                threshold=scalar_float(z["threshold"], "threshold"),
                compare=scalar_str(z["compare"], "compare"),
                metric=scalar_str(z["metric"], "metric"),
                c_reference=bool(scalar(z["c_reference"], "c_reference")),
                **{k: z[k] for k in cls._ARRAYS},
            )


def _checked_sizes(z) -> dict:
    """An AdaptiveTrace record's sizing fields checked against each other and its arrays,
    by dashsim's checks of the same record (:mod:`dashsim.schema`, errors naming the
    field): ``wmax`` a power of two dividing ``tile``, the sides at most ``MAX_IMAGE_SIDE``,
    every per-pixel array (height, width), the region arrays one row per region.  Returns
    ``wmax``, ``tile``, ``width``, ``height``."""
    from dashsim.adaptive_work import _pixel_fields, _region_fields
    from dashsim.errors import RecordError  # (as the checks above: reading_record names the file)
    from dashsim.schema import MAX_IMAGE_SIDE, int_array, scalar_int

    wmax = scalar_int(z["wmax"], "wmax", 1, MAX_IMAGE_SIDE)
    tile = scalar_int(z["tile"], "tile", 1, MAX_IMAGE_SIDE)
    if wmax & (wmax - 1) or tile % wmax:
        raise RecordError(f"wmax: {wmax} must be a power of two dividing the tile {tile}")
    w = scalar_int(z["width"], "width", 1, MAX_IMAGE_SIDE)
    h = scalar_int(z["height"], "height", 1, MAX_IMAGE_SIDE)
    _pixel_fields(z, h, w)
    R = len(_region_fields(z, wmax, h, w)["region_size"])
    int_array(z["region_tile"], "region_tile", (R,), 0, int(np.prod(tile_grid((h, w), tile))) - 1)
    int_array(z["region_corners"], "region_corners", (R, 4), -1, w * h - 1)
    int_array(z["traced_level"], "traced_level", (h, w), -1, 64)
    return dict(wmax=wmax, tile=tile, width=w, height=h)
