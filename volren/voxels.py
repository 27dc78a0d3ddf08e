"""The :class:`Volume` container: a 3-D array of voxels with its spacing, name and kind.

Its contract is in :mod:`volren.volume`'s docstring (which re-exports it, with the data
sets and the loaders); it lives in a module of its own so that the readers
(:mod:`volren.formats`, :mod:`volren.density`, :mod:`volren.phantoms`) can make volumes
without importing the module that loads them.  Pure NumPy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import VolumeError

__all__ = ["KINDS", "Volume"]

KINDS = ("ct", "density")


@dataclass(frozen=True, eq=False)
class Volume:
    """A scalar voxel volume.

    Attributes:
        data: ``(nx, ny, nz)`` array, indexed ``data[x, y, z]``; stored as a read-only,
            C-contiguous view.  ``uint8`` for CT and density maps.  A bool mask becomes
            ``uint8`` 0 (False) / 255 (True).
        spacing: voxel size per axis ``(sx, sy, sz)``, positive.
        name: a label (file stem or data set name).
        kind: ``"ct"`` (region-boundary classification) or ``"density"``
            (isovalue-contour classification).

    Equality and hashing are by identity (``eq=False``): comparing voxel arrays with
    ``==`` would be ambiguous, and identity hashing lets later stages cache per volume.
    """

    data: np.ndarray
    spacing: tuple[float, float, float] = (1.0, 1.0, 1.0)
    name: str = ""
    kind: str = "ct"

    def __post_init__(self) -> None:
        data = np.asarray(self.data)
        label = f"volume {self.name!r}" if self.name else "volume"
        if data.ndim != 3:
            raise VolumeError(f"{label}: data must be 3-D (nx, ny, nz), got shape {data.shape}")
        if min(data.shape) < 3:
            raise VolumeError(
                f"{label}: every side must be >= 3 voxels (central differences need both "
                f"neighbours), got shape {data.shape}"
            )
        if data.dtype.kind not in "biuf":
            raise VolumeError(f"{label}: data must be numeric (bool/int/float), got dtype {data.dtype}")
        if data.dtype.kind == "b":
            # a mask: 0 outside, 255 inside, so the 8-bit transfer functions see its boundary
            data = data.astype(np.uint8) * np.uint8(255)
        if data.dtype.kind == "f":
            finite = np.isfinite(data)
            if not finite.all():
                bad = ~finite
                n_nan = int(np.isnan(data).sum())
                n_inf = int(bad.sum()) - n_nan
                first = tuple(int(i) for i in np.argwhere(bad)[0])
                raise VolumeError(
                    f"{label}: {int(bad.sum())} non-finite voxels ({n_nan} NaN, {n_inf} inf); "
                    f"first at index (x, y, z) = {first}"
                )
        try:
            spacing = tuple(float(s) for s in self.spacing)
        except TypeError as exc:
            raise VolumeError(f"{label}: spacing must be 3 numbers, got {self.spacing!r}") from exc
        if len(spacing) != 3 or not all(np.isfinite(s) and s > 0 for s in spacing):
            raise VolumeError(f"{label}: spacing must be 3 positive finite numbers, got {self.spacing!r}")
        if self.kind not in KINDS:
            raise VolumeError(f"{label}: kind must be one of {KINDS}, got {self.kind!r}")
        # A read-only view: the caller's own array keeps its flags, and volumes that
        # are cached (dataset()) cannot be modified in place by accident.
        view = np.ascontiguousarray(data).view()
        view.flags.writeable = False
        object.__setattr__(self, "data", view)
        object.__setattr__(self, "spacing", spacing)
        object.__setattr__(self, "name", str(self.name))

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(nx, ny, nz)``."""
        return tuple(int(n) for n in self.data.shape)  # type: ignore[return-value]

    def __repr__(self) -> str:
        return (
            f"Volume(name={self.name!r}, shape={self.shape}, dtype={self.data.dtype}, "
            f"spacing={self.spacing}, kind={self.kind!r})"
        )
