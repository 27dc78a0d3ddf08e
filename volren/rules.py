"""The rules a scene is rendered by, decided once: the project's own or the C reference's.

``prepare(volume, tf, c_reference=...)`` makes the :class:`Rules` (:func:`rules_for`) and the
:class:`volren.scene.Scene` carries it; every later stage asks ``scene.rules`` what it does
where the two differ, rather than testing a flag:

================ ========================================== =========================================
stage            :data:`DEFAULT`                            :data:`C_REFERENCE` (docs/c-reference.md)
================ ========================================== =========================================
voxel spacing    resampled to cubic voxels (``resample``)   the C program's index space
classification   ``np.rint`` of the float opacity           its ``NINT`` and integer tables
                 (``classify(..., c_reference=False)``)
normals, shading rounded codes, unit normals, float table   truncated codes, its integer table
light            rotated with the view (:meth:`light`)      its translated light (``M4``)
sample positions clamped to ``n - 1`` (:meth:`limit`)       to ``n - 1 - C_CLAMP``
box clip         decided in float64 (``host_clip``)         its own float32 arithmetic
pixels           float                                      8-bit (``round8``): the kernel rounds
                                                            them, adaptive corners compare and
                                                            blend on the 0-255 scale
adaptive split   ``difference > threshold`` (``compare``)   ``>=``
shading table    ``TABLE_SIZE`` entries (``table_entries``) its ``LOOKUP_SIZE`` (``N_CODES``)
shown as         sRGB-encoded colour (:meth:`display8`)     its 8-bit grey codes as they are
MIP              offered (``mip``)                          not part of it
================ ========================================== =========================================

The records keep the choice as the boolean ``c_reference`` (``Rules.c_reference``), the key
dashsim reads.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import shading

__all__ = ["C_CLAMP", "DEFAULT", "C_REFERENCE", "Rules", "rules_for"]

# Coordinate clamp of the C reference: n - 1 - 1e-5 - 1/255 (docs/c-reference.md).
C_CLAMP = 1e-5 + 1.0 / 255.0


@dataclass(frozen=True)
class Rules:
    """What the renderer does where the default and the C reference's rules differ."""

    name: str  # "default" or "c-reference"
    c_reference: bool  # the C reference's rules (the records' ``c_reference``)
    clamp: float  # how far below n - 1 a sample's position is clamped, in voxels
    round8: bool  # pixels are 8-bit values (the kernel rounds them; adaptive corners are 8-bit)
    host_clip: bool  # the box clip decided in float64 (the C reference: in its own float32 arithmetic)
    resample: bool  # a volume of non-cubic voxels resampled to cubic ones before classification
    compare: str  # the adaptive split's comparison, ">" (the paper) or ">=" (the C reference)
    table_entries: int  # the shading table's entries (what an access trace lays out)
    mip: bool  # maximum-intensity projection is offered

    def limit(self, shape) -> np.ndarray:
        """float32 (3,): the largest coordinate a sample may have on each axis of a working
        volume of ``shape`` (x, y, z): ``n - 1``, less :data:`C_CLAMP` in the C reference."""
        hi = np.asarray(shape, np.float32) - 1
        return (hi - np.float32(self.clamp)).astype(np.float32)  # (x - 0 is x: the default's n - 1)

    def light(self, camera) -> tuple[np.ndarray, np.ndarray]:
        """The light and halfway vectors ``(L, H)`` of ``camera``'s view
        (:func:`volren.shading.light_vectors`, or the C reference's
        :func:`volren.shading.light_vectors_c_reference` of its matrix)."""
        if self.c_reference:
            light, halfway = shading.light_vectors_c_reference(camera.matrix)
        else:
            light, halfway = shading.light_vectors(camera.rotation)
        return np.asarray(light), np.asarray(halfway)

    def display8(self, rgba: np.ndarray) -> np.ndarray:
        """uint8 (h, w, 3): a frame as it is shown (:func:`volren.images.display8`)."""
        from .images import display8

        return display8(rgba, c_reference=self.c_reference)


DEFAULT = Rules(
    name="default",
    c_reference=False,
    clamp=0.0,
    round8=False,
    host_clip=True,
    resample=True,
    compare=">",
    table_entries=shading.TABLE_SIZE,
    mip=True,
)
C_REFERENCE = Rules(
    name="c-reference",
    c_reference=True,
    clamp=C_CLAMP,
    round8=True,
    host_clip=False,
    resample=False,
    compare=">=",
    table_entries=shading.N_CODES,
    mip=False,
)


def rules_for(c_reference: bool) -> Rules:
    """:data:`C_REFERENCE` or :data:`DEFAULT`."""
    return C_REFERENCE if c_reference else DEFAULT
