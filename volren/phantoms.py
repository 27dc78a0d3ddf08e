"""Deterministic synthetic volumes: a CT-like head and the orientation phantom.

Pure NumPy (never imports jax).  Both are uint8 volumes of kind ``"ct"``.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np

from .errors import VolumeError
from .voxels import Volume

__all__ = ["phantom_head", "phantom_orientation"]


def _soft(sd: np.ndarray, width: float) -> np.ndarray:
    """Inside-ness in [0, 1] from a signed distance (negative inside): a linear ramp of
    ``width`` voxels across the surface, so edges are a few voxels wide like a real CT."""
    return np.clip(0.5 - sd / width, 0.0, 1.0).astype(np.float32)


def _and(*masks: np.ndarray) -> np.ndarray:
    """Intersection of soft masks (broadcasting sparse-grid shapes)."""
    return functools.reduce(np.minimum, masks)


def _or(*masks: np.ndarray) -> np.ndarray:
    """Union of soft masks (broadcasting sparse-grid shapes)."""
    return functools.reduce(np.maximum, masks)


def _ellipsoid_sd(P, centre, axes) -> np.ndarray:
    """Approximate signed distance (in P's units) to an ellipsoid: (r - 1) / |grad r|,
    exact on the surface to first order, which is all the soft masks need."""
    q = [(P[i] - centre[i]) / axes[i] for i in range(3)]
    r = np.sqrt(q[0] ** 2 + q[1] ** 2 + q[2] ** 2)
    g = np.sqrt((q[0] / axes[0]) ** 2 + (q[1] / axes[1]) ** 2 + (q[2] / axes[2]) ** 2)
    return ((r - 1.0) * r / np.maximum(g, 1e-6)).astype(np.float32)


def phantom_head(shape: Sequence[int] = (128, 128, 112)) -> Volume:
    """A deterministic CT-like head phantom, uint8, kind "ct".

    Oriented like ``head-scaleddown2``: z = 0 is the crown and z grows towards the
    neck, the face looks towards y = 0, x runs across the head.  Values (0..255):
    air 0; scalp, face and neck soft tissue ~72 and brain ~58 (both transparent under
    the CT classification, which needs density > 95); bone 200-215 (cranium shell ~4
    voxels thick, orbit rims, maxilla, mandible, vertebrae) and teeth ~235; eye balls
    ~50 in open orbits; nasal cavity and maxillary sinuses air 0.  Every boundary is a
    linear ramp ~2.5 voxels wide.  Geometry is defined on a 128 x 128 x 112 grid and
    scaled per axis to ``shape``.
    """
    shape = tuple(int(n) for n in shape)
    if len(shape) != 3 or min(shape) < 8:
        raise VolumeError(f"phantom_head: shape must be 3 sides >= 8, got {shape}")
    ref = np.array([128.0, 128.0, 112.0])
    s = np.array(shape, dtype=np.float64) / ref
    # Coordinates in reference voxels, centred: X across, Y front(-) to back(+), Z crown(-) to neck(+).
    ax = [((np.arange(n, dtype=np.float32) - (n - 1) / 2) / np.float32(si)) for n, si in zip(shape, s)]
    P = np.meshgrid(*ax, indexing="ij", sparse=True)
    X, Y, Z = P
    w = 2.5  # transition width, reference voxels

    def ell(c, a):
        return _ellipsoid_sd(P, c, a)

    vol = np.zeros(shape, np.float32)

    def paint(mask, value):
        nonlocal vol
        vol = vol * (1.0 - mask) + np.float32(value) * mask

    # --- soft tissue envelope: scalp over the cranium, face, nose, neck
    cran_c, cran_a = (0.0, 6.0, -8.0), (40.0, 50.0, 40.0)
    # The skull base: a plane sloping down towards the back (anterior fossa high
    # behind the orbits, posterior fossa low above the neck).
    base = 10.0 + 0.25 * Y - Z  # > 0 above the base
    scalp = _soft(ell(cran_c, tuple(a + 4.0 for a in cran_a)), w)
    face = _soft(ell((0.0, -16.0, 12.0), (38.0, 36.0, 30.0)), w)
    nose = _soft(ell((0.0, -50.0, 8.0), (6.0, 8.0, 12.0)), w)
    neck_r = np.sqrt(X**2 + ((Y - 12.0) * (26.0 / 28.0)) ** 2)
    neck = _and(_soft(neck_r - 26.0, w), _soft(14.0 - Z, w))  # below Z = 14
    paint(_or(scalp, face, nose, neck), 72)

    # --- face skeleton: a bone block (orbits, cheek bones, maxilla) hollowed to a
    # shell, open at the back (the pharynx lies behind it)
    fb_c, fb_a = (0.0, -26.0, 8.0), (33.0, 20.0, 22.0)
    fb_front = _soft(Y + 14.0, w)  # in front of Y = -14
    paint(_and(_soft(ell(fb_c, fb_a), w), fb_front), 205)
    paint(_and(_soft(ell(fb_c, tuple(a - 3.5 for a in fb_a)), w), fb_front), 62)

    # --- cranium: solid bone above the base, then the brain inside leaves a ~4-voxel shell
    paint(_and(_soft(ell(cran_c, cran_a), w), _soft(-base, w)), 212)
    paint(_and(_soft(ell(cran_c, tuple(a - 4.0 for a in cran_a)), w), _soft(4.0 - base, w)), 58)

    # --- orbits: a bone cup (back of a sphere shell) holding an eye ball; the eye
    # ball cuts through the front of the face block, which leaves the socket's rim
    for ex in (-16.0, 16.0):
        c = (ex, -40.0, -2.0)
        rr = np.sqrt((X - c[0]) ** 2 + (Y - c[1]) ** 2 + (Z - c[2]) ** 2)
        paint(_and(_soft(rr - 13.0, w), _soft(c[1] - 2.0 - Y, w)), 200)  # behind Y = c_y - 2
        paint(_soft(rr - 9.5, w), 50)

    # --- nasal cavity (opening through the front: the nasal aperture) and maxillary
    # sinuses: air
    paint(_soft(ell((0.0, -38.0, 12.0), (4.5, 12.0, 10.0)), w), 0)
    for sx in (-12.0, 12.0):
        paint(_soft(ell((sx, -30.0, 12.0), (7.0, 8.0, 7.0)), w), 0)

    # --- teeth: a bright arc under the maxilla, front half of an ellipse
    teeth_d = (np.sqrt((X / 22.0) ** 2 + ((Y + 12.0) / 30.0) ** 2) - 1.0) * 26.0  # ~distance to the arc
    paint(_and(_soft(np.abs(teeth_d) - 2.5, w), _soft(np.abs(Z - 24.0) - 2.5, w), _soft(Y + 12.0, w)), 235)

    # --- mandible: a U-shaped bar open towards the back, with rami rising at its ends
    jaw_d = (np.sqrt((X / 27.0) ** 2 + ((Y + 6.0) / 36.0) ** 2) - 1.0) * 31.0
    bar = _and(_soft(np.abs(jaw_d) - 3.0, w), _soft(np.abs(Z - 31.0) - 4.5, w), _soft(Y + 6.0, w))
    rami = _and(
        _soft(np.abs(np.abs(X) - 27.0) - 2.5, w),
        _soft(np.abs(Y + 6.0) - 5.0, w),
        _soft(np.abs(Z - 20.0) - 14.0, w),
    )
    paint(_or(bar, rami), 205)

    # --- neck: airway, vertebral bodies separated by discs, spinal canal
    paint(_and(_soft(np.sqrt(X**2 + (Y - 4.0) ** 2) - 5.0, w), _soft(30.0 - Z, w)), 0)
    vr = np.sqrt(X**2 + (Y - 24.0) ** 2)
    period = 11.0
    zc = np.mod(Z - 20.0, period) - period / 2  # each body centred in its period
    paint(_and(_soft(vr - 8.0, w), _soft(np.abs(zc) - 3.5, w), _soft(18.0 - Z, w)), 200)
    paint(_and(_soft(np.sqrt(X**2 + (Y - 35.0) ** 2) - 4.0, w), _soft(16.0 - Z, w)), 40)

    data = np.clip(np.rint(vol), 0, 255).astype(np.uint8)
    return Volume(data, name="head-phantom", kind="ct")


def phantom_orientation(shape: Sequence[int] = (64, 64, 64), value: int = 200) -> Volume:
    """Orientation phantom (after yt's): background 0 and cubes of ``value`` laid
    along the positive axes from the centre: 1 cube on +x, 2 on +y, 3 on +z.

    With ``c = n // 2`` per axis, cube side ``a = max(1, min(shape) // 11)`` and gap
    ``g = max(1, a // 2)``, every cube spans ``c - a // 2 ... c - a // 2 + a - 1``
    across its axis, and cube ``k`` (0-based) on +axis starts at
    ``c + (a - a // 2) + g + k (a + g)`` along it.  The cubes are at least ``g`` voxels
    apart (also diagonally), so each is one 26-connected component.  Any flip or swap
    of axes in a renderer shows as a wrong count in a wrong place.
    """
    shape = tuple(int(n) for n in shape)
    if len(shape) != 3 or min(shape) < 12:
        raise VolumeError(f"phantom_orientation: shape must be 3 sides >= 12, got {shape}")
    a = max(1, min(shape) // 11)
    g = max(1, a // 2)
    c = [n // 2 for n in shape]
    data = np.zeros(shape, np.uint8)
    for axis, count in ((0, 1), (1, 2), (2, 3)):
        for k in range(count):
            sl = [slice(ci - a // 2, ci - a // 2 + a) for ci in c]
            start = c[axis] + (a - a // 2) + g + k * (a + g)
            sl[axis] = slice(start, start + a)
            if start + a > shape[axis]:
                raise VolumeError(f"phantom_orientation: shape {shape} too small for 3 cubes on +z")
            data[tuple(sl)] = value
    return Volume(data, name="orientation", kind="ct")
