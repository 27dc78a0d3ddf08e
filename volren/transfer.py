"""Transfer functions: what a voxel's value and gradient map to (opacity and colour).

:class:`RegionBoundary` (Levoy's region boundaries, for CT), :class:`IsoContour` /
:class:`IsoContours` (isovalue contours, for density maps), the defaults, and the
data-driven choices (:func:`ct_tf_for`, :func:`density_tf_for`, :func:`iso_tf`).
:mod:`volren.classify` applies them to a volume.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

import numpy as np

from .errors import TransferFunctionError, TransferFunctionTypeError


@dataclass(frozen=True)
class RegionBoundary:
    """Levoy's region-boundary opacity for CT (docs/paper.md, "The paper's configuration"); defaults are the paper's.

    ``low``/``high``: density ramp of ``a_d``; ``grad_scale``: ``|grad|`` at which ``a_g``
    reaches 1 (``|grad|`` = half the un-halved difference length); ``min_density``,
    ``min_grad_sq``: opacity only where ``density > min_density`` and the squared
    un-halved difference length ``> min_grad_sq``; ``colour``: RGB in [0, 1] of every voxel.
    """

    low: float = 95.0
    high: float = 135.0
    grad_scale: float = 70.0
    min_density: float = 96
    min_grad_sq: float = 1
    colour: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def __post_init__(self):
        if not self.high > self.low:
            raise TransferFunctionError(f"RegionBoundary: need high > low, got low={self.low}, high={self.high}")
        if not self.grad_scale > 0:
            raise TransferFunctionError(f"RegionBoundary: grad_scale must be > 0, got {self.grad_scale}")
        _check_colour(self.colour, "RegionBoundary.colour")


@dataclass(frozen=True)
class IsoContour:
    """One isovalue contour surface: isovalue ``value`` f_v, peak ``opacity`` a_v in [0, 1],
    ``thickness`` r > 0 (voxels), ``colour`` RGB in [0, 1]."""

    value: float
    opacity: float
    thickness: float
    colour: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def __post_init__(self):
        if not 0.0 <= self.opacity <= 1.0:
            raise TransferFunctionError(f"IsoContour: opacity must lie in [0, 1], got {self.opacity}")
        if not self.thickness > 0:
            raise TransferFunctionError(f"IsoContour: thickness must be > 0, got {self.thickness}")
        if not np.isfinite(self.value):
            raise TransferFunctionError(f"IsoContour: value must be finite, got {self.value}")
        _check_colour(self.colour, "IsoContour.colour")


@dataclass(frozen=True)
class IsoContours:
    """Several isovalue contours, combined as ``1 - prod(1 - a_n)``.

    ``value_range``: the data range mapped onto the 256 colour indices, ``(lo, hi)`` ->
    index ``clip(rint((f - lo) 255 / (hi - lo)), 0, 255)``.  The default ``(0, 255)``
    makes the index the 8-bit density itself (uint8 data).  Isovalues are in data units.
    """

    surfaces: tuple[IsoContour, ...]
    value_range: tuple[float, float] = (0.0, 255.0)

    def __post_init__(self):
        if len(self.surfaces) == 0:
            raise TransferFunctionError("IsoContours: need at least one surface")
        if not all(isinstance(s, IsoContour) for s in self.surfaces):
            raise TransferFunctionTypeError("IsoContours: surfaces must be IsoContour instances")
        lo, hi = self.value_range
        if not hi > lo:
            raise TransferFunctionError(f"IsoContours: value_range must have hi > lo, got {self.value_range}")


def _check_colour(c, what):
    if len(c) != 3 or not all(0.0 <= float(v) <= 1.0 for v in c):
        raise TransferFunctionError(f"{what}: need 3 components in [0, 1], got {c}")


def default_ct_tf() -> RegionBoundary:
    """The paper's CT transfer function (density ramp 95-135, |grad| ramp to 70), white."""
    return RegionBoundary()


def default_density_tf() -> IsoContours:
    """Three concentric semi-transparent surfaces for an 8-bit electron density map (1UBI).

    Increasing density inwards: a faint blue outer envelope, a green middle shell and a
    nearly opaque orange core; the outermost is the most transparent so the inner ones
    show through.
    """
    return IsoContours(
        surfaces=(
            IsoContour(value=40.0, opacity=0.15, thickness=1.5, colour=(0.35, 0.55, 1.0)),
            IsoContour(value=100.0, opacity=0.4, thickness=1.5, colour=(0.35, 0.9, 0.45)),
            IsoContour(value=170.0, opacity=0.85, thickness=1.5, colour=(1.0, 0.6, 0.2)),
        )
    )


def data_range(data, low_pct: float = 0.5, high_pct: float = 99.5) -> tuple[float, float]:
    """A robust value range of ``data``: its ``low_pct`` and ``high_pct`` percentiles (of
    every 2nd voxel per axis on large volumes), widened to min / max where they meet."""
    a = np.asarray(data)
    sample = a[::2, ::2, ::2] if a.size > 1 << 20 else a
    lo, hi = (float(v) for v in np.percentile(sample, [low_pct, high_pct]))
    if not hi > lo:
        lo, hi = float(a.min()), float(a.max())
    if not hi > lo:
        hi = lo + 1.0
        if not hi > lo:  # |lo| >= 2^53: 1 is below its ulp
            hi = lo + abs(lo) * 2.0**-20
    return lo, hi


def ct_ramp_tf(low: float, high: float, grad_scale: float | None = None, colour=(1.0, 1.0, 1.0)) -> RegionBoundary:
    """Region boundaries with the density ramp ``low`` ... ``high`` (data units) and the
    paper's other parameters scaled with it: opacity only above ``low + (high - low) / 40``
    and where the squared un-halved gradient exceeds ``((high - low) / 40)^2``, ``a_g``
    reaching 1 at ``grad_scale`` (default ``1.75 (high - low)``).  ``ct_ramp_tf(95, 135)``
    is the paper's :func:`default_ct_tf`."""
    low, high = float(low), float(high)
    if not high > low:
        raise TransferFunctionError(f"CT ramp: need HIGH > LOW, got {low:g} {high:g}")
    unit = (high - low) / 40.0
    return RegionBoundary(
        low=low,
        high=high,
        grad_scale=1.75 * (high - low) if grad_scale is None else grad_scale,
        min_density=low + unit,
        min_grad_sq=_square(unit),
        colour=tuple(colour),
    )


def _square(x: float) -> float:
    """x^2, saturated at float64's largest value: for data ranges above ~1e155 the squared-
    gradient threshold cannot be represented (inf would make every voxel transparent)."""
    return min(x * x, sys.float_info.max)


def ct_tf_for(data) -> RegionBoundary:
    """The CT transfer function that fits ``data``: the paper's (:func:`default_ct_tf`) for
    uint8; otherwise the paper's 0-255 parameters mapped onto the data's robust range
    (:func:`data_range`), so a float volume in [0, 1] or CT in Hounsfield units shows its
    boundaries the way an 8-bit scan does."""
    a = np.asarray(data)
    if a.dtype == np.uint8:
        return default_ct_tf()
    lo, hi = data_range(a)
    k, at = _scale_of(lo, hi)
    return RegionBoundary(low=at(95), high=at(135), grad_scale=70 * k, min_density=at(96), min_grad_sq=_square(k))


def _scale_of(lo: float, hi: float):
    """``k = (hi - lo) / 255`` and ``at(x) = lo + x k``: the data value at ``x`` on the
    0-255 scale; for a range spanning most of float64's (where those overflow) the same
    quantities from halves and weighted sums."""
    k = (hi - lo) / 255.0
    if math.isfinite(k) and math.isfinite(lo + 255 * k):
        return k, lambda x: lo + x * k
    return hi / 255.0 - lo / 255.0, lambda x: lo * (1.0 - x / 255.0) + hi * (x / 255.0)


def density_tf_for(data) -> IsoContours:
    """The density-map transfer function that fits ``data``: :func:`default_density_tf`
    for uint8, otherwise its three isovalues placed at the same fractions of the data's
    robust range, which also sets the colour range."""
    a = np.asarray(data)
    base = default_density_tf()
    if a.dtype == np.uint8:
        return base
    lo, hi = data_range(a)
    _, at = _scale_of(lo, hi)
    return IsoContours(
        surfaces=tuple(
            IsoContour(value=at(s.value), opacity=s.opacity, thickness=s.thickness, colour=s.colour)
            for s in base.surfaces
        ),
        value_range=(lo, hi),
    )


def colormap_colours(name: str, fractions) -> list[tuple[float, float, float]]:
    """RGB in [0, 1] of matplotlib colormap ``name`` at ``fractions`` (each in [0, 1]).
    matplotlib is optional (the ``display`` extra); a missing one or an unknown name is a
    ValueError that says so."""
    try:
        import matplotlib
    except ImportError:
        raise TransferFunctionError("colormaps need matplotlib: pip install 'volren[display]'") from None
    try:
        cmap = matplotlib.colormaps[name]
    except KeyError:
        raise TransferFunctionError(
            f"unknown colormap {name!r} (matplotlib's names: viridis, magma, coolwarm, ...)"
        ) from None
    return [(float(r), float(g), float(b)) for r, g, b, *_ in (cmap(float(np.clip(f, 0, 1))) for f in fractions)]


def iso_tf(
    values, opacities=None, thickness: float = 1.5, *, value_range=None, colormap: str | None = None, data=None
) -> IsoContours:
    """Isovalue surfaces at ``values`` (data units), each of opacity ``opacities[i]``
    (default: rising from 0.2 for the lowest to 0.85 for the highest, so the outer ones
    show the inner) and ``thickness`` voxels.  Colours: from matplotlib ``colormap`` at
    each value's place in ``value_range`` (default: the data's robust range, or 0-255),
    else the default palette of :func:`default_density_tf` (blue, green, orange)."""
    values = [float(v) for v in values]
    if not values:
        raise TransferFunctionError("isovalue surfaces: need at least one value")
    n = len(values)
    if opacities is None:
        order = np.argsort(values)
        ramp = np.linspace(0.2, 0.85, n) if n > 1 else np.array([0.85])
        opacities = [0.0] * n
        for rank, i in enumerate(order):
            opacities[i] = float(ramp[rank])
    if value_range is None:
        value_range = (0.0, 255.0) if data is None or np.asarray(data).dtype == np.uint8 else data_range(data)
    lo, hi = (float(v) for v in value_range)
    fr = [(v - lo) / (hi - lo) for v in values]
    if colormap is not None:
        colours = colormap_colours(colormap, fr)
    else:
        pal = default_density_tf().surfaces
        xs = np.linspace(0, 1, len(pal))

        def colour(f) -> tuple[float, float, float]:
            r, g, b = (float(np.interp(np.clip(f, 0, 1), xs, [p.colour[c] for p in pal])) for c in range(3))
            return r, g, b

        colours = [colour(f) for f in fr]
    return IsoContours(
        surfaces=tuple(
            IsoContour(value=v, opacity=float(o), thickness=float(thickness), colour=c)
            for v, o, c in zip(values, opacities, colours)
        ),
        value_range=(lo, hi),
    )


# --------------------------------------------------------------------------------------
# result
# --------------------------------------------------------------------------------------
