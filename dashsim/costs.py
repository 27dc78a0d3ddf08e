"""Compute cost model: processor cycles per unit of rendering work, fitted to the paper.

Contract
--------
``Costs(ray, sample, cell, pixel, entry, miss, hidden_misses, descend, box, position, tile)``
charges, in cycles of the 33 MHz R3000,

* ``ray``    per traced ray that meets the volume (``rays_hit``): its set-up beyond a
  missed ray's, the composite onto its pixel, and whatever per ray the other units leave;
* ``miss``   per traced ray that misses the volume (``FrameWork.rays`` less ``rays_hit``):
  the pixel's ray start and its box clip, after which ``Trace_Ray`` returns.  ``None``
  (the class default) charges a miss what a ray costs, as the model did before it told
  them apart; the fits below fix it at ``MISS_CYCLES``,
* ``sample`` per sample trilinearly interpolated and composited,
* ``descend``, ``box``, ``position``: the C program's pyramid walk, counted per ray from the
  access trace (:mod:`dashsim.walk`): a read of a set pyramid bit above the lowest level
  (the walk drops a level), every other box of levels 2-5 (the far boundary on three axes
  and the step to the next box), every sample position of an occupied level-2 box (its
  level-0 bit).  A frame without an access trace has no walk counts: zero cycles,
* ``tile``   per tile of pixels (``rays_cast`` > 0: a synthetic frame of direct cycles,
  ``FrameWork.from_cycles``, has none): the tile loop's set-up (the scheduler charges the
  queue operation itself, :mod:`dashsim.partition`),
* ``cell``   per octree node of the kernel's own count (``cells_visited``: its descents from
  the root at every leap, not the C walk); 0 in every fit,
* ``pixel``  per untraced pixel filled by bilinear interpolation (adaptive mode; charged in
  the interpolation phase, not to the tile),
* ``entry``  per shading-table entry (the shading phase).

A tile costs ``ray * hits + miss * (rays - hits) + sample * samples + cell * cells_visited
+ descend * descents + box * box_steps + position * positions + tile`` rounded to an
integer, plus the tile's directly charged ``FrameWork.cycles`` (a frame without
``rays_hit`` counts every ray as a hit).  In the adaptive protocol (:mod:`dashsim.protocol`)
the tile's ``tile`` is charged when it starts and the rest per ray, each ray rounded on its
own (:meth:`Costs.ray_cycles`), so a pixel becomes traced when its own ray is done; an
adaptive trace has no per-pixel box test, so there a ray the kernel did not march (no
sample, no octree visit or leap: it missed the box, or its tile sees no occupied block) is
charged as a miss, plus its walk.  These are *compute* cycles only (CPU busy time, the
R3000's latencies in the coefficients); memory stall is the memory model's
(:mod:`dashsim.memory`), never part of this fit.

Priors (``PRIORS``; :data:`PRIOR_SOURCES` has each count, ``dashsim fit`` prints them):
instruction counts of the C loops (SPLASH volrend raytrace.c, adaptive.c) on the R3000
and R3010 (one instruction a cycle, 12-cycle integer multiplies, 35-cycle divides, MIPS I's
float-to-integer truncation through the FPU's rounding mode): ``miss`` = 150,
``descend`` = 45, ``box`` = 250, ``position`` = 90, ``tile`` = 130, ``pixel`` = 60,
``entry`` = 300 (0.3% of the frame, so the value hardly matters).

The fit
-------
Targets are the CPU share of the paper's uniprocessor (SGI 4D/320) times: Table 1 time x
speedup, times Table 3's CPU utilization on one processor (80% nonadaptive, 76%
adaptive), at 33,000 cycles per ms.  For the head: 700 ms x 40 x 0.80 = 22.4 s = 739.2 M
cycles (nonadaptive) and 340 ms x 33 x 0.76 = 8.53 s = 281.4 M cycles (adaptive).
Table 3 is measured on the head only; headsmall's targets assume the same shares
(120 x 40 x 0.80 -> 126.7 M; 90 x 30 x 0.76 -> 67.7 M cycles).

Two head cases give two equations, so two coefficients are fitted (``ray``, ``sample``)
and the others are the priors.  :func:`fit` re-runs with any coefficients free;
:func:`fit_tilework` takes frames and their target cycles.

Counts: the default fit uses the C reference's counts for the head at 423 x 423
(docs/c-reference.md) and the walk counted from the access traces of the same frames
(``CREF_COUNTS``), the geometry this project renders.  :func:`report` (``dashsim fit``)
prints every cost with its source, and each case's residual (predicted / target - 1: zero
on the head by construction, two equations and two unknowns; headsmall predicted), for
that fit, the same on the paper's own Table 1 counts (the walk scaled from ours by the
rays traced), the model without the walk and the tile (the octree folded into ``ray``, as
before them), and the check below.

Per-sample check: the paper counts ~320 instructions per interpolated sample; at the
assumed CPI of 1 that is 320 cycles.  The report prints the fitted ``sample`` against it,
and a fit with ``sample`` fixed at 320 (``ray`` and ``box`` free): the two head frames do
not pin the split between a sample and the walk (docs/simulator.md, "Compute costs").

With the memory model (:func:`dashsim.calibration.fit_with_memory`, ``dashsim fit --memory dash HEAD.npz
HEAD_TRACE.npz``) the targets are instead the paper's *whole* uniprocessor times (Table 1
time x speedup) less the modelled stall cycles of the same frames on the SGI baseline,
so compute and memory are each counted once, and the CPU-share assumption goes.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from functools import cache

import numpy as np

from .errors import OptionsError, RecordError
from .fit_data import (  # the declared data of the fits (re-exported: dashsim.costs.CREF_COUNTS, ...)
    CREF_COUNTS,
    CREF_PIXELS,
    CREF_TABLE_ENTRIES,
    PAPER_CPU_SHARE,
    PAPER_PIXELS,
    PAPER_TABLE1,
    PAPER_TABLE_ENTRIES,
    PRIOR_SOURCES,
    TILE,
    WALK_ONLY,
)
from .machine import CLOCK_HZ

CYCLES_PER_MS = CLOCK_HZ / 1000
INSTRUCTIONS_PER_SAMPLE = 320  # the paper's disassembly count
ASSUMED_CPI = 1.0  # R3000: single issue; what the per-sample check compares against

MISS_CYCLES = 150.0  # a ray that misses the volume (see the module docstring)
# The pyramid walk and the tile loop (dashsim.walk; each an instruction count of the C loop,
# cycles of the 33 MHz R3000 with the R3010's latencies: see PRIOR_SOURCES)
DESCEND_CYCLES = 45.0
BOX_CYCLES = 250.0
POSITION_CYCLES = 90.0
TILE_CYCLES = 130.0
# A coefficient at most this many cycles per unit of work (16 ms of the R3000): far above
# any fit (a scaled-down head's ray, whose stall the memory fit takes out, is about 10^5),
# and low enough that a frame's cycles stay inside int64 while its counters sum to < 2^42.
MAX_COST = float(1 << 19)
# Hidden misses per sample at most this many (a sample makes 25 reads; the fit gives about 2).
MAX_HIDDEN_MISSES = 1000.0
COST_FIELDS = ("ray", "sample", "cell", "pixel", "entry")
# per-unit costs a costs JSON may leave out (0: a cost file written before they existed)
WALK_FIELDS = ("descend", "box", "position", "tile")

# The work units each coefficient multiplies, named as in FrameWork.totals (``rays_missed``
# = rays - rays_hit: :func:`split_rays`).
UNIT_OF = {
    "ray": "rays_hit",
    "sample": "samples",
    "cell": "cells_visited",
    "pixel": "pixels_interpolated",
    "entry": "shading_entries",
    "miss": "rays_missed",
    "descend": "descents",
    "box": "box_steps",
    "position": "positions",
    "tile": "tiles",
}


def split_rays(totals: dict) -> dict:
    """``totals`` with ``rays_hit`` and ``rays_missed`` of its traced ``rays`` (every ray a hit
    when ``rays_hit`` is absent)."""
    out = dict(totals)
    rays = int(out.get("rays", 0))
    hit = min(int(out.get("rays_hit", rays)), rays)
    out["rays_hit"], out["rays_missed"] = hit, rays - hit
    return out


@dataclass(frozen=True)
class Costs:
    """Cycles per unit of work; see the module docstring."""

    ray: float = 0.0
    sample: float = 0.0
    cell: float = 0.0
    pixel: float = 60.0
    entry: float = 300.0
    miss: float | None = None
    # not a compute cost: the memory model's one calibrated parameter (hidden misses per
    # sample, dashsim.memory.DashMemory), carried with the fitted costs so that every model
    # built from one fit uses it; tile_cycles and ray_cycles ignore it
    hidden_misses: float = 0.0
    # the C program's pyramid walk (dashsim.walk, counted from the access trace) and a tile's
    # loop set-up; 0 unless given (PRIORS holds the instruction counts)
    descend: float = 0.0
    box: float = 0.0
    position: float = 0.0
    tile: float = 0.0

    def __post_init__(self):
        # a cost file's numbers arrive here: each a finite number of cycles in [0, MAX_COST]
        # (checked, not converted: the arithmetic stays what the caller's numbers give)
        for k in COST_FIELDS + WALK_FIELDS + (("miss",) if self.miss is not None else ()):
            _number(getattr(self, k), k, MAX_COST)
        _number(self.hidden_misses, "hidden_misses", MAX_HIDDEN_MISSES)

    @classmethod
    def load(cls, path) -> Costs:
        """From a costs JSON (``dashsim fit --json``): ``ray``, ``sample``, ``cell``, ``pixel``,
        ``entry``, optionally ``miss``, ``hidden_misses`` and the walk's and tile's costs
        (:data:`WALK_FIELDS`, 0 when absent); each field checked and named."""
        import json
        from pathlib import Path

        try:
            d = json.loads(Path(path).read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise RecordError(f"{path}: not a costs JSON ({type(e).__name__}: {e})") from None
        if not isinstance(d, dict):
            raise RecordError(f"{path}: a costs JSON is an object of coefficients, got {type(d).__name__}")
        missing = [k for k in COST_FIELDS if k not in d]
        if missing:
            raise RecordError(f"{path}: the costs JSON has no {missing}")
        try:
            return cls(
                **{k: d[k] for k in COST_FIELDS},
                miss=d.get("miss"),
                hidden_misses=d.get("hidden_misses") or 0.0,
                **{k: d.get(k, 0.0) for k in WALK_FIELDS},
            )
        except RecordError as e:
            raise RecordError(f"{path}: {e}") from None

    @property
    def miss_cost(self) -> float:
        return self.ray if self.miss is None else self.miss

    @property
    def walks(self) -> bool:
        """Whether the pyramid walk is charged (any of its three costs non-zero)."""
        return bool(self.descend or self.box or self.position)

    def walk_cycles(self, counts: dict):
        """``descend * descents + box * box_steps + position * positions`` (float, elementwise)."""
        return (
            self.descend * np.asarray(counts["descents"])
            + self.box * np.asarray(counts["box_steps"])
            + self.position * np.asarray(counts["positions"])
        )

    def tile_cycles(self, work) -> np.ndarray:
        """Compute cycles per tile, (tiles_y, tiles_x) int64 (pixels excluded: see module doc)."""
        rays = work.rays
        hits = np.minimum(work.counts["rays_hit"], rays) if "rays_hit" in work.counts else rays
        c = (
            self.ray * hits
            + self.miss_cost * (rays - hits)
            + self.sample * work.count("samples")
            + self.cell * work.count("cells_visited")
            + self.tile * (work.count("rays_cast") > 0)
        )
        if self.walks:
            from .walk import tile_walk

            c = c + self.walk_cycles(tile_walk(work))
        return np.rint(c).astype(np.int64) + work.cycles

    def ray_cycles(self, samples, cells_visited, hit=True, walk: dict | None = None) -> np.ndarray:
        """Compute cycles of single rays (the adaptive protocol charges each ray on its own):
        ``rint(ray + sample * samples + cell * cells_visited)`` per element where ``hit``,
        ``rint(miss)`` elsewhere, plus the ray's pyramid walk (``walk``: per-ray counts of
        :data:`dashsim.walk.WALK_UNITS`; a ray that misses the box has none); int64."""
        c = self.ray + self.sample * np.asarray(samples) + self.cell * np.asarray(cells_visited)
        c = np.where(hit, c, self.miss_cost)
        if walk is not None and self.walks:
            c = c + self.walk_cycles(walk)
        return np.rint(c).astype(np.int64)

    def cycles(self, totals: dict) -> float:
        """Compute cycles of a whole frame from summed counts (``FrameWork.totals``)."""
        t = split_rays(totals)
        return sum(
            getattr(self, k) * float(t.get(u, 0)) for k, u in UNIT_OF.items() if k != "miss"
        ) + self.miss_cost * float(t["rays_missed"])

    def as_dict(self) -> dict:
        """The coefficients by name (``miss`` resolved: what a miss is charged)."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["miss"] = self.miss_cost
        return d


def _number(v, field: str, hi: float) -> float:
    """``v`` as a float: a real number (not a bool or a string), finite, in [0, hi]."""
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise RecordError(f"costs: {field} must be a number, got {type(v).__name__} {str(v)[:40]!r}")
    try:
        f = float(v)
    except OverflowError:  # a JSON integer beyond any float
        f = float("inf")
    if not (np.isfinite(f) and 0 <= f <= hi):
        raise RecordError(f"costs: {field} must be a finite number of cycles in [0, {hi:g}], got {f!r}")
    return f


PRIORS = Costs(
    ray=0.0,
    sample=0.0,
    cell=0.0,
    pixel=60.0,
    entry=300.0,
    miss=MISS_CYCLES,
    descend=DESCEND_CYCLES,
    box=BOX_CYCLES,
    position=POSITION_CYCLES,
    tile=TILE_CYCLES,
)
# The model before the walk and the tile were charged (the octree folded into ``ray``)
PRIORS_NO_WALK = replace(PRIORS, descend=0.0, box=0.0, position=0.0, tile=0.0)


def paper_target_cycles(dataset: str, mode: str) -> float:
    """CPU cycles of the paper's uniprocessor frame: ms x speedup x CPU share x 33,000."""
    row = PAPER_TABLE1[(dataset, mode)]
    return row["ms"] * row["speedup"] * PAPER_CPU_SHARE[mode] * CYCLES_PER_MS


@dataclass(frozen=True)
class Case:
    """One frame's summed work (keys as ``UNIT_OF``'s values) and its target CPU cycles."""

    name: str
    totals: dict
    target: float


def paper_cases(counts: str = "cref") -> list[Case]:
    """Head and headsmall cases with the paper's targets; ``counts`` = "cref" or "paper"."""
    table, pixels, entries = {
        "cref": (CREF_COUNTS, CREF_PIXELS, CREF_TABLE_ENTRIES),
        "paper": ({k: v for k, v in PAPER_TABLE1.items() if k[0] != "ribonuclease"}, PAPER_PIXELS, PAPER_TABLE_ENTRIES),
    }[counts]
    out = []
    for (ds, mode), row in table.items():
        interp = pixels[ds] - row["rays"] if mode == "adaptive" else 0
        # the walk: the C reference's counts (the paper gives none), scaled by the rays traced
        cref = CREF_COUNTS.get((ds, mode)) or WALK_ONLY.get((ds, mode))
        scale = row["rays"] / cref["rays"] if cref else 0.0
        walk = {k: (cref[k] * scale if cref else 0.0) for k in ("descents", "box_steps", "positions")}
        side = -(-int(round(pixels[ds] ** 0.5)) // TILE)
        out.append(
            Case(
                f"{ds}-{mode}",
                {
                    "rays": row["rays"],
                    "rays_hit": row.get("rays_hit", row["rays"]),
                    "samples": row["samples"],
                    "pixels_interpolated": interp,
                    "shading_entries": entries,
                    "tiles": side * side,
                    **walk,
                },
                paper_target_cycles(ds, mode),
            )
        )
    return out


@dataclass(frozen=True)
class Fit:
    costs: Costs
    free: tuple
    fitted_on: tuple  # case names
    cases: tuple  # all cases, fitted and predicted
    predicted: dict  # name -> cycles
    residual: dict  # name -> predicted / target - 1
    stall: dict | None = None  # fit_with_memory: name -> modelled SGI stall cycles (not part of the targets above)

    def table(self) -> str:
        """Every cost with its value and where it comes from (fitted, or the prior's
        instruction count), then each case's target, model and residual."""
        d = self.costs.as_dict()
        lines = [f"{'cost':9s} {'cycles':>8s}  {'per':19s} source"]
        for k in ("ray", "miss", "sample", "descend", "box", "position", "tile", "cell", "pixel", "entry"):
            if k in self.free:
                src = "fitted"
            elif k == "cell":
                src = "not charged: the kernel's descents from the root are not the C walk" if not d[k] else "fixed"
            elif not d[k] and k in WALK_FIELDS:
                src = "not charged (the model without the walk)"
            else:
                src = "prior: " + PRIOR_SOURCES.get(k, "fixed")
            lines.append(f"{k:9s} {d[k]:8.1f}  {UNIT_OF[k]:19s} {src}")
        if self.costs.hidden_misses:
            lines.append(
                f"{'hidden':9s} {self.costs.hidden_misses:8.2f}  {'misses per sample':19s} "
                "the one calibrated stall parameter (dashsim.calibration)"
            )
        lines.append(f"{'case':26s} {'target Mcyc':>12s} {'model Mcyc':>11s} {'residual':>9s}  role")
        for c in self.cases:
            role = "fit" if c.name in self.fitted_on else "predict"
            lines.append(
                f"{c.name:26s} {c.target / 1e6:12.2f} {self.predicted[c.name] / 1e6:11.2f} "
                f"{100 * self.residual[c.name]:+8.2f}%  {role}"
            )
        for name, st in (self.stall or {}).items():
            whole = st + next(c.target for c in self.cases if c.name == name)
            lines.append(
                f"{name}: modelled SGI stall {st / 1e6:.2f} Mcyc = {100 * st / whole:.1f}% of the "
                f"paper's uniprocessor time {whole / 1e6:.2f} Mcyc (the target is the rest)"
            )
        s = self.costs.sample
        lines.append(
            f"per sample: {s:.0f} cycles = {s / INSTRUCTIONS_PER_SAMPLE:.2f} cycles per "
            f"instruction at the paper's {INSTRUCTIONS_PER_SAMPLE} instructions "
            f"(assumed CPI {ASSUMED_CPI:g} -> {ASSUMED_CPI * INSTRUCTIONS_PER_SAMPLE:.0f} cycles)"
        )
        return "\n".join(lines)


def fit(cases, free=("ray", "sample"), fixed: Costs = PRIORS, fit_on=None) -> Fit:
    """Least-squares fit of the ``free`` coefficients to the cases' target cycles.

    ``fit_on`` names the cases used for the fit (default: the head cases); the others are
    predicted.  Fixed coefficients come from ``fixed``.  The fit is on relative error
    (rows scaled by 1/target) so small frames weigh as much as large ones.  Raises if
    there are fewer fitted cases than free coefficients or a coefficient comes out negative.
    """
    cases = tuple(cases)
    free = tuple(free)
    for k in free:
        if k not in UNIT_OF:
            raise OptionsError(f"unknown coefficient {k!r}; choose from {list(UNIT_OF)}")
    if fit_on is None:
        fit_on = tuple(c.name for c in cases if c.name.startswith("head-"))
    used = [c for c in cases if c.name in fit_on]
    if len(used) < len(free):
        raise OptionsError(f"{len(used)} cases cannot determine {len(free)} coefficients {free}")
    fixed_part = replace(fixed, **{k: 0.0 for k in free})

    def units(c, k) -> float:  # what coefficient k multiplies (with miss=None a ray is a ray, hit or not)
        t = split_rays(c.totals)
        if k == "ray" and fixed.miss is None:
            return float(t["rays_hit"] + t["rays_missed"])
        return float(t.get(UNIT_OF[k], 0))

    if fixed.miss is None:
        fixed_part = replace(fixed_part, miss=0.0 if "ray" in free else None)
    A = np.array([[units(c, k) / c.target for k in free] for c in used])
    b = np.array([1.0 - fixed_part.cycles(c.totals) / c.target for c in used])
    x, *_ = np.linalg.lstsq(A, b, rcond=None)
    if np.any(x < 0):
        raise OptionsError(
            f"fit gives negative costs {dict(zip(free, x))}: the fixed priors "
            "leave no room, or the cases are inconsistent"
        )
    costs = replace(fixed, **{k: float(v) for k, v in zip(free, x)})
    pred = {c.name: costs.cycles(c.totals) for c in cases}
    res = {c.name: pred[c.name] / c.target - 1 for c in cases}
    return Fit(costs, free, tuple(fit_on), cases, pred, res)


def fit_tilework(records, free=("ray", "sample"), fixed: Costs = PRIORS, fit_on=None) -> Fit:
    """Fit on rendered frames: ``records`` = iterable of ``(name, work, target_cycles)``.

    ``work`` is anything :meth:`dashsim.work.FrameWork.load` accepts (a TileWork, its
    ``.npz``, a FrameWork); ``target_cycles`` e.g. :func:`paper_target_cycles`.  With
    ``fit_on=None`` all records are fitted.
    """
    from .walk import totals as walk_totals
    from .work import FrameWork

    cases = []
    for name, work, target in records:
        fw = FrameWork.load(work)
        t = {**fw.totals(), **walk_totals(fw)}
        cases.append(Case(name, split_rays(t), float(target)))
    return fit(cases, free, fixed, fit_on=fit_on if fit_on is not None else tuple(c.name for c in cases))


def paper_uniprocessor_cycles(dataset: str, mode: str) -> float:
    """The paper's whole uniprocessor (SGI) frame: Table 1 time x speedup, in cycles."""
    row = PAPER_TABLE1[(dataset, mode)]
    return row["ms"] * row["speedup"] * CYCLES_PER_MS


@cache
def default_fit() -> Fit:
    return fit(paper_cases("cref"))


def default_costs() -> Costs:
    """The C-reference-count fit (see the module docstring): the simulator's default."""
    return default_fit().costs


def report() -> str:
    """The fits (every cost with its source, every case's residual), as text: the default
    (C reference counts, the walk's priors, ray and sample free), the same on the paper's
    Table 1 counts, the model without the walk (the octree folded into ``ray``), and the
    sensitivity check with ``sample`` at the paper's 320 instructions (ray and box free)."""
    parts = [
        f"== {counts} counts, ray and sample free, the walk's and tile's priors ==\n" + fit(paper_cases(counts)).table()
        for counts in ("cref", "paper")
    ]
    parts.append(
        "== cref counts, without the walk and the tile (the octree folded into ray) ==\n"
        + fit(paper_cases("cref"), fixed=PRIORS_NO_WALK).table()
    )
    try:
        f = fit(
            paper_cases("cref"),
            free=("ray", "box"),
            fixed=replace(PRIORS, sample=INSTRUCTIONS_PER_SAMPLE * ASSUMED_CPI),
        ).table()
    except OptionsError as e:
        f = f"(no fit: {e})"
    parts.append(f"== cref counts, sample fixed at {INSTRUCTIONS_PER_SAMPLE} cycles, ray and box free ==\n" + f)
    return "\n\n".join(parts)
