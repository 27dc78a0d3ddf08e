"""What the reproduction runs: the full setting (the default) or the quick one (CI).

The full setting is the paper's: the head (256 x 256 x 226) and headsmall (128 x 128 x
113), both resampled from the real CT scan ``head-scaleddown2`` and rendered in the C
reference's geometry (423 x 423 and 209 x 209, whose counts are known: docs/c-reference.md, Counts), and
"ribonuclease", replaced by the 1UBI density map (300 x 300 x 91, in voxel index space
as the paper's map) at 432 x 432; P = 1 ... 64.

The quick setting (``VOLREN_QUICK=1``, or ``quick=True``) runs the same code on small
stand-ins, so that every notebook and the report finish in seconds: head-scaleddown2
(128 x 128 x 56, 186 x 186) for the head, head-scaleddown4 for headsmall, and the 1UBI map
at 144 x 144; fewer processor counts, frames and Pareto points.  Its numbers are not
comparisons with the paper.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

QUICK_ENV = "VOLREN_QUICK"


@dataclass(frozen=True)
class Case:
    """One data set as the experiments render it.

    ``name``: the paper's name (head, headsmall, ribonuclease); ``source``: the volren
    data set (:data:`volren.volume.DATASETS`); ``c_reference``: the C reference's
    geometry and rules (CT only); ``size``: image side (None: the camera's own, one
    pixel per voxel); ``unit_spacing``: render in voxel index space (the paper's maps).
    """

    name: str
    source: str
    c_reference: bool = True
    size: int | None = None
    unit_spacing: bool = False
    shape: tuple[int, int, int] | None = None

    @property
    def label(self) -> str:
        return self.name if self.source == self.name else f"{self.name} ({self.source})"


@dataclass(frozen=True)
class Setting:
    """Every knob of the reproduction; :func:`setting` gives the full or the quick one."""

    quick: bool
    cases: tuple[Case, ...]
    P: tuple[int, ...] = (1, 2, 4, 8, 16, 32, 48, 64)
    interleaved_tiles: tuple[int, ...] = (4, 8, 16, 24, 32)  # Table 2's sweep (4: its own render)
    fig7_frames: int = 10
    fig7_cases: tuple[str, ...] = ("head", "headsmall")
    octree_off_cases: tuple[str, ...] = ("headsmall",)
    pareto_case: str = "headsmall"
    pareto_steps: tuple[float, ...] = (0.5, 1.0, 1.5, 2.0)
    pareto_cutoffs: tuple[float, ...] = (0.9, 0.95, 0.99, 1.0)
    pareto_thresholds: tuple[float, ...] = (0.0, 8.0, 16.0, 32.0, 64.0)
    pareto_wmax: tuple[int, ...] = (2, 4, 8)
    pareto_tiles: tuple[int, ...] = (4, 8, 16)
    timing_rounds: int = 5
    projection_cases: tuple[Case, ...] = ()

    def case(self, name: str) -> Case:
        for c in self.cases:
            if c.name == name:
                return c
        raise KeyError(f"no case {name!r} in this setting ({', '.join(c.name for c in self.cases)})")


FULL_CASES = (
    Case("head", "head"),
    Case("headsmall", "headsmall"),
    Case("ribonuclease", "1ubi", c_reference=False, size=432, unit_spacing=True),
)
QUICK_CASES = (
    Case("head", "head-scaleddown2"),
    Case("headsmall", "head-scaleddown4"),
    Case("ribonuclease", "1ubi", c_reference=False, size=144, unit_spacing=True),
)


PROJECTION_CASES = (
    Case("cube256", "head-scaleddown2", shape=(256, 256, 256)),
    Case("cube128", "head-scaleddown2", shape=(128, 128, 128)),
)
QUICK_PROJECTION_CASES = (Case("cube64", "head-scaleddown2", shape=(64, 64, 64)),)


def is_quick() -> bool:
    """True when ``$VOLREN_QUICK`` is set to anything but 0/no/off/false/empty."""
    return os.environ.get(QUICK_ENV, "").strip().lower() not in ("", "0", "no", "off", "false")


def setting(quick: bool | None = None) -> Setting:
    """The full setting, or the quick one (``quick=None``: from ``$VOLREN_QUICK``)."""
    quick = is_quick() if quick is None else bool(quick)
    if not quick:
        return Setting(False, FULL_CASES, projection_cases=PROJECTION_CASES)
    return Setting(
        True,
        QUICK_CASES,
        P=(1, 8, 48, 64),
        interleaved_tiles=(4, 8, 16),
        fig7_frames=3,
        fig7_cases=("headsmall",),
        octree_off_cases=("headsmall",),
        pareto_case="headsmall",
        pareto_steps=(1.0, 2.0),
        pareto_cutoffs=(0.95,),
        pareto_thresholds=(0.0, 16.0),
        pareto_wmax=(4,),
        pareto_tiles=(8,),
        timing_rounds=2,
        projection_cases=QUICK_PROJECTION_CASES,
    )
