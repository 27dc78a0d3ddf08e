"""Run time against error: which settings of the optimizations buy speed for how much error.

:func:`sweep` renders one case (``setting.pareto_case``) under every knob the paper's
optimizations expose, one at a time from the default (step 1, cutoff 0.95, octree on,
nonadaptive, 8 x 8 tiles): the sample step, the early-termination cutoff, the octree
off, adaptive sampling over threshold x w_max, and the tile size.  Each point gets

- the error against the "truth", the float64 reference (``volren.reference``) at step
  1/4 with every sample composited (no cutoff, no octree): CIEDE2000 mean and 99th
  percentile and the RGB RMSE (:func:`volren.images.error_stats`);
- the real time on this machine (steady state, best of ``setting.timing_rounds``,
  compilation apart), and
- the simulated 48-processor DASH time of its work record (task queues, the simulator's
  default compute costs, no memory stalls: a memory trace per point would cost more
  than the whole sweep).

:func:`pareto_front` marks the points no other point beats on both time and error.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from .records import Records, adaptive_options, camera_of, scene_of, source_hash

TRUTH_STEP = 0.25


@dataclass
class Point:
    knob: str  # which knob this point varies ("default", "step", "cutoff", ...)
    label: str
    options: dict
    ms: float  # real time on this machine
    compile_s: float
    dash_ms: float  # simulated 48-processor DASH time
    rays: int
    samples: int
    error: dict  # error_stats against the truth
    front: bool = False

    def as_dict(self) -> dict:
        return dict(
            knob=self.knob,
            label=self.label,
            options=self.options,
            ms=self.ms,
            compile_s=self.compile_s,
            dash_ms=self.dash_ms,
            rays=self.rays,
            samples=self.samples,
            error=self.error,
            front=self.front,
        )


def truth(rec: Records, case) -> np.ndarray:
    """The float64 reference at step 1/4 (cached beside the records: minutes to make)."""
    from volren.datacache import cached_array
    from volren.reference import render_reference

    case = rec.case(case)
    scene, cam = scene_of(case), camera_of(case)

    def build():
        if rec.progress:
            print(f"float64 reference of {case.label} at step {TRUTH_STEP} -> {rec.folder}", flush=True)
        return render_reference(scene, cam, step=TRUTH_STEP)

    # keyed like the records: the case, the camera and volren's source
    version = repr((case, TRUTH_STEP, cam.width, source_hash()))
    return cached_array(f"truth-{case.name}-{case.source}", version, [], build, folder=rec.folder)


def configurations(setting) -> list[tuple[str, str, dict]]:
    """(knob, label, options) for every point: RenderOptions fields plus ``adaptive``
    (threshold, wmax) or None."""
    base: dict[str, Any] = dict(step=1.0, cutoff=0.95, octree=True, tile=8, adaptive=None)
    out = [("default", "default", base)]
    out += [("step", f"step {s:g}", {**base, "step": s}) for s in setting.pareto_steps if s != 1.0]
    out += [("cutoff", f"cutoff {c:g}", {**base, "cutoff": c}) for c in setting.pareto_cutoffs if c != 0.95]
    out += [("octree", "octree off", {**base, "octree": False})]
    out += [
        ("adaptive", f"adaptive {t:g} / w {w}", {**base, "adaptive": (t, w)})
        for w in setting.pareto_wmax
        for t in setting.pareto_thresholds
    ]
    out += [("tile", f"tile {t}", {**base, "tile": t}) for t in setting.pareto_tiles if t != 8]
    return out


def _render(scene, cam, opts: dict, case):
    from volren import RenderOptions, render, render_adaptive

    ro = RenderOptions(tile=opts["tile"], step=opts["step"], cutoff=opts["cutoff"], octree=opts["octree"])
    if opts["adaptive"] is None:
        return lambda: render(scene, cam, ro)
    t, w = opts["adaptive"]
    ao = adaptive_options(case, threshold=t, wmax=w)
    return lambda: render_adaptive(scene, cam, ro, ao)


def sweep(rec: Records, case=None, progress: bool = True) -> list[Point]:
    """Every configuration's point (see the module docstring)."""
    from tqdm import tqdm

    import dashsim
    from volren.images import error_stats

    case = rec.case(case or rec.setting.pareto_case)
    scene, cam = scene_of(case), camera_of(case)
    ref = truth(rec, case)
    points = []
    for knob, label, opts in tqdm(configurations(rec.setting), desc="pareto", unit="point", disable=not progress):
        run = _render(scene, cam, opts, case)
        t0 = time.perf_counter()
        frame = run()
        first = time.perf_counter() - t0
        best = float("inf")
        for _ in range(rec.setting.timing_rounds):
            t0 = time.perf_counter()
            frame = run()
            np.asarray(frame.rgba)  # on the host: render() returns after the transfer
            best = min(best, time.perf_counter() - t0)
        work = frame.trace if frame.trace is not None else frame.work  # dashsim's input
        sim = dashsim.simulate(dashsim.load_work(work), 48)
        tot = frame.work.totals()
        err = error_stats(np.asarray(frame.rgba, np.float64), ref)
        points.append(
            Point(
                knob,
                label,
                dict(opts),
                1000 * best,
                max(0.0, first - best),
                sim.frame_ms,
                int(tot["rays_traced"]),
                int(tot["samples"]),
                err,
            )
        )
    pareto_front(points)
    return points


def pareto_front(points: list[Point], error: str = "ciede2000_mean", time_key: str = "ms") -> list[Point]:
    """Mark (``front``) and return the points that no other point beats in both time and
    error (ties kept)."""
    for p in points:
        t, e = getattr(p, time_key), p.error[error]
        p.front = not any(
            (getattr(q, time_key) <= t and q.error[error] <= e) and (getattr(q, time_key) < t or q.error[error] < e)
            for q in points
        )
    return [p for p in points if p.front]


def markdown(points: list[Point]) -> str:
    lines = [
        "| point | time here (ms) | DASH 48 (ms) | rays | samples | ΔE00 mean | ΔE00 p99 | RMSE | front |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for p in points:
        e = p.error
        lines.append(
            f"| {p.label} | {p.ms:.1f} | {p.dash_ms:.1f} | {p.rays:,} | {p.samples:,} | "
            f"{e['ciede2000_mean']:.3f} | {e['ciede2000_p99']:.2f} | {e['rmse']:.4f} | "
            f"{'yes' if p.front else ''} |"
        )
    return "\n".join(lines) + "\n"


def plot(points: list[Point], axes=None):
    """Error against real time and against simulated DASH time, front joined."""
    import matplotlib.pyplot as plt

    if axes is None:
        _, axes = plt.subplots(1, 2, figsize=(10, 4))
    knobs = sorted({p.knob for p in points})
    for ax, tkey, xlabel in (
        (axes[0], "ms", "time on this machine (ms)"),
        (axes[1], "dash_ms", "simulated DASH, 48 processors (ms)"),
    ):
        for k in knobs:
            pts = [p for p in points if p.knob == k]
            ax.plot([getattr(p, tkey) for p in pts], [p.error["ciede2000_mean"] for p in pts], "o", ms=4, label=k)
        front = sorted(pareto_front([replace(p) for p in points], time_key=tkey), key=lambda p: getattr(p, tkey))
        ax.plot(
            [getattr(p, tkey) for p in front], [p.error["ciede2000_mean"] for p in front], "k-", lw=0.8, label="front"
        )
        ax.set_xlabel(xlabel)
        ax.set_ylabel("CIEDE2000 mean against float64 step 1/4")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize="x-small")
    return axes
