"""The paper's tables and figures from simulated DASH frames (dashsim) of volren's records.

Each function takes a :class:`repro.records.Records` and the compute costs
(:func:`fitted_costs`) and returns ``(rows, detail)``: the report's rows
(:mod:`repro.rows`) and what a plot needs (per-P curves, per-frame series, the
48-processor results).  Every frame runs with the DASH memory model
(``dashsim.DashMemory("dash")``: caches, page placement, latencies), a fresh model per
frame unless a sequence keeps its caches (Fig. 7), and task queues of 8 x 8 tiles unless
a scheme says otherwise.  Speedups are against the modelled SGI 4D/320 uniprocessor, as
the paper's.

``pool`` (a :class:`dashsim.cluster.Pool`; ``bench/report.py --workers N`` or
``--scheduler ADDRESS``) runs a table's simulations on Dask workers, one job per frame
(per Fig. 7 sequence: its chain of frames), which load the records themselves; without
one they run here, one after another.  The rows are the same either way, in the same order.

The compute costs are fitted once (:func:`fitted_costs`): cycles per ray and per sample
such that the head's modelled uniprocessor frames (compute + modelled stall) take the
paper's Table 1 uniprocessor times (time x speedup).  So the head's uniprocessor times
are calibrated; its 48-processor times, the speedups, every other data set, Tables 2 and
3 and Fig. 7 are predictions of the model.
"""

from __future__ import annotations

from dataclasses import replace
from functools import partial
from typing import cast

import numpy as np

import dashsim
from dashsim import cluster, overhead, paper
from dashsim.calibration import calibrate_hidden_misses, fit_with_memory
from dashsim.costs import INSTRUCTIONS_PER_SAMPLE, PRIORS, PRIORS_NO_WALK, default_costs
from dashsim.memory import DashMemory
from dashsim.queueing import with_queueing

from .records import MODES, Records
from .rows import row

TASK_QUEUE = "task-queue:8"


def fitted_costs(rec: Records):
    """The compute costs fitted on the head's two frames (see the module docstring).

    The quick setting's stand-in head is not the paper's head, so there the simulator's
    default costs (:func:`dashsim.costs.default_costs`, fitted on the C reference's counts
    without a memory model) are used instead."""
    if rec.setting.quick:
        return default_costs()
    head = rec.work("head", "nonadaptive")
    k = calibrate_hidden_misses(head)  # the one calibrated stall parameter: the SGI's nonadaptive share
    fit = fit_with_memory([head, rec.work("head", "adaptive")], hidden_misses=k)
    return replace(fit.costs, hidden_misses=k)


def _hidden(costs) -> float:
    return getattr(costs, "hidden_misses", 0.0) if costs is not None else 0.0


def simulate(work, P: int, scheme: str = TASK_QUEUE, costs=None, memory: str | None = "dash", **kw):
    """One frame on P processors with a fresh memory model (``memory=None``: no stalls)."""
    name, _, tile = scheme.partition(":")
    model = DashMemory(memory, hidden_misses=_hidden(costs)) if memory else None
    return dashsim.simulate(work, P, name, costs=costs, memory=model, tile=int(tile) if tile else None, **kw)


def totals(work) -> dict:
    fw = work.framework() if hasattr(work, "framework") else work
    return fw.totals()


def paper_row(name: str, mode: str) -> dict:
    return paper.TABLE1.get((name, mode), {})


def _frame(rec: Records, pool, case, mode: str, **kw):
    """A frame as a job takes it: loaded here (serial), else its record's path for a worker."""
    return rec.work(case, mode, **kw) if pool is None else rec.spec(case, mode, **kw)


def _run(calls: list, pool, desc: str) -> list:
    return cluster.run(calls, pool, desc=desc, unit="frame")


# ----------------------------------------------------------------------------- Table 1


def _totals_and_frame(work, P: int, costs):
    return totals(work), simulate(work, P, costs=costs)


def table1(rec: Records, costs, P: int = 48, pool=None):
    """Rays, samples, P-processor time and speedup per data set and mode."""
    rows, results = [], {}
    keys = [(case, mode) for case in rec.setting.cases for mode in MODES]
    got = _run([(_totals_and_frame, _frame(rec, pool, c, m), P, costs) for c, m in keys], pool, "Table 1")
    for (case, mode), (t, r) in zip(keys, got):
        results[(case.name, mode)] = r
        p = paper_row(case.name, mode)
        rows += [
            row("1", case.name, mode, TASK_QUEUE, "rays", P, t["rays_traced"], p.get("rays")),
            row("1", case.name, mode, TASK_QUEUE, "samples", P, t["samples"], p.get("samples")),
            row("1", case.name, mode, TASK_QUEUE, "time_ms", P, r.frame_ms, p.get("ms")),
            row("1", case.name, mode, TASK_QUEUE, "speedup", P, r.speedup, p.get("speedup")),
        ]
    return rows, results


# ----------------------------------------------------------------------------- Fig. 6


def fig6(rec: Records, costs, cases=None, pool=None):
    """Speedup against P for every case and mode, and with the octree off for
    ``setting.octree_off_cases`` (the paper: still nearly linear).  The paper's figure is
    given at P = 48 only (Table 1's speedups)."""
    cases = [c.name for c in rec.setting.cases] if cases is None else list(cases)
    runs = [(c, m, True) for c in cases for m in MODES] + [
        (c, m, False) for c in rec.setting.octree_off_cases for m in MODES
    ]
    rows, curves = [], {}
    calls = [
        (simulate, _frame(rec, pool, name, mode, octree=octree), P, TASK_QUEUE, costs)
        for name, mode, octree in runs
        for P in rec.setting.P
    ]
    got = iter(_run(calls, pool, "Fig. 6"))
    for name, mode, octree in runs:
        variant = None if octree else "octree off"
        pts = []
        for P in rec.setting.P:
            r = next(got)
            pts.append((P, r.speedup, r.frame_ms))
            pap = paper_row(name, mode).get("speedup") if (P == 48 and octree) else None
            rows.append(row("fig6", name, mode, TASK_QUEUE, "speedup", P, r.speedup, pap, variant))
        curves[(name, mode, variant)] = np.array(pts)
    return rows, curves


def plot_fig6(curves, ax=None):
    """Figure 6: speedup over the SGI uniprocessor against P."""
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(5.5, 4.5))
    top = 1
    for (name, mode, variant), pts in curves.items():
        style = "--" if mode == "adaptive" else "-"
        lab = f"{name} {mode}" + (f" ({variant})" if variant else "")
        ax.plot(pts[:, 0], pts[:, 1], style, marker="o" if variant is None else "x", ms=3, label=lab)
        top = max(top, pts[:, 0].max())
    ax.plot([0, top], [0, top], "k:", lw=0.8, label="linear")
    for mode, mk in (("nonadaptive", "s"), ("adaptive", "^")):
        ax.plot(
            [48],
            [paper.TABLE1[("head", mode)]["speedup"]],
            mk,
            color="k",
            mfc="none",
            ms=8,
            label=f"paper, head {mode}",
        )
    ax.set_xlabel("processors")
    ax.set_ylabel("speedup over the SGI 4D/320")
    ax.legend(fontsize="x-small")
    ax.grid(alpha=0.3)
    return ax


# ----------------------------------------------------------------------------- Table 2


def table2(rec: Records, costs, P: int = 48, case: str = "head", pool=None):
    """Load distribution at P: per-processor time range and variation ((max - min) / max)
    under task queues, static contiguous, static interleaved (every tile size of the
    setting; the best frame time is marked "best tile", as the paper reported) and a
    central queue, both modes.  The 4 x 4 rows simulate a 4 x 4 render, the rest the 8 x 8
    record (coarsened for larger tiles).  Results keep timelines (``record=True``)."""
    tiles = rec.setting.interleaved_tiles
    schemes = (
        [TASK_QUEUE, "task-queue-cref:8", "static-contiguous:8"]
        + [f"static-interleaved:{t}" for t in tiles]
        + ["central-queue:8"]
    )
    rows, results = [], {}
    recorded = partial(simulate, record=True)
    calls = [
        (
            recorded,
            _frame(rec, pool, case, mode, tile=4) if s.endswith(":4") else _frame(rec, pool, case, mode),
            P,
            s,
            costs,
        )
        for mode in MODES
        for s in schemes
    ]
    got = iter(_run(calls, pool, "Table 2"))
    for mode in MODES:
        res = {s: next(got) for s in schemes}
        inter = [s for s in schemes if s.startswith("static-interleaved")]
        best = min(inter, key=lambda s: res[s].frame_cycles)
        for s in schemes:
            r, ld = res[s], res[s].load()
            pap = paper.TABLE2.get(s) if mode == "nonadaptive" and case == "head" else None
            # (the paper's adaptive figure is a bound, "below 4%": the notes compare with it)
            var_paper = pap["variation_ms"] / pap["max_ms"] if pap else None
            tag = "best tile" if s == best else None
            rows += [
                row("2", case, mode, s, "time_ms", P, r.frame_ms, None, tag),
                row("2", case, mode, s, "time_ms", P, ld["min_ms"], pap and pap["min_ms"], "min over processors"),
                row("2", case, mode, s, "time_ms", P, ld["max_ms"], pap and pap["max_ms"], "max over processors"),
                row("2", case, mode, s, "variation", P, ld["variation"], var_paper, tag),
            ]
            if s == TASK_QUEUE:  # the granularity that bounds the end-of-frame imbalance
                longest = r.machine.ms(int((r.tile_end - r.tile_start).max()))
                rows.append(row("2", case, mode, s, "time_ms", P, longest, None, "longest tile"))
                rows.append(row("2", case, mode, s, "time_ms", P, last_tile_ms(r), None, "last tile, mean"))
        results[mode] = res
    return rows, results


def last_tile_ms(r) -> float:
    """Mean over processors of the duration of the last tile each one traced (ms): how far
    apart the processors' finishing times can be when the queues run dry."""
    owner, end = r.owner.ravel(), r.tile_end.ravel()
    dur = end - r.tile_start.ravel()
    last = [int(dur[owner == p][np.argmax(end[owner == p])]) for p in range(r.P) if np.any(owner == p)]
    return r.machine.ms(float(np.mean(last))) if last else 0.0


# ----------------------------------------------------------------------------- Table 3


def _table3_frame(work, costs, P: int):
    """Table 3 of one frame (:func:`dashsim.overhead.table3`) and its samples."""
    return overhead.table3(work, costs, P=P, hidden_misses=_hidden(costs)), totals(work)["samples"]


def _without_caches(work, P: int, costs, stack: bool = False):
    """The frame without caches: every read crosses a cluster bus, so it is iterated with the
    buses' and mesh ports' queueing until its time settles (:func:`dashsim.queueing.with_queueing`).
    ``stack``: the program's stack loads go to memory too (:mod:`dashsim.stack_traffic`: the
    bracket's other end, all data uncached; False: the shared data only)."""
    name, _, tile = TASK_QUEUE.partition(":")
    return with_queueing(
        lambda m: dashsim.simulate(work, P, name, costs=costs, memory=m, tile=int(tile)),
        DashMemory("no-cache", hidden_misses=_hidden(costs), stack=stack),
    )


def table3(rec: Records, costs, P: int = 48, case: str = "head", pool=None):
    """Table 3's shares on the SGI uniprocessor and on P DASH processors, both modes, and
    the nonadaptive frame without caches (against a cacheless uniprocessor), and beside it
    the same with the stack uncached too (the bracket of what "data caching off" covers)."""
    rows, detail = [], {}
    keys = (
        ("cpu", "utilization"),
        ("memory", "memory_overhead"),
        ("increase", "memory_increase"),
        ("sync_idle", "sync_idle"),
    )
    calls: list[tuple] = [(_table3_frame, _frame(rec, pool, case, mode), costs, P) for mode in MODES]
    calls.append((_without_caches, _frame(rec, pool, case, "nonadaptive"), P, costs))
    calls.append((_without_caches, _frame(rec, pool, case, "nonadaptive"), P, costs, True))
    got = _run(calls, pool, "Table 3")
    for mode, (t3, samples) in zip(MODES, got):
        detail[mode] = t3
        pap = paper.TABLE3[mode] if case == "head" else None
        for plat, scheme, p_ in (("1 proc SGI", "sgi-4d320", 1), (f"{P} proc DASH", TASK_QUEUE, P)):
            ppl = pap[plat if plat == "1 proc SGI" else "48 proc DASH"] if pap and (p_ == 1 or P == 48) else None
            for k, q in keys:
                if p_ == 1 and k == "increase":
                    continue  # zero by definition
                rows.append(row("3", case, mode, scheme, q, p_, t3[plat][k], ppl and ppl[k]))
            rows.append(
                row(
                    "3",
                    case,
                    mode,
                    scheme,
                    "time_ms",
                    p_,
                    t3[plat]["frame_ms"],
                    None if p_ == 1 else paper_row(case, mode).get("ms"),
                )
            )
            if p_ == 1:  # the work the shares are of (the notes relate the stall to it)
                rows.append(row("3", case, mode, scheme, "samples", p_, samples, paper_row(case, mode).get("samples")))
    off, all_data = got[-2], got[-1]
    detail["no-cache"], detail["no-cache, stack uncached too"] = off, all_data
    nc = paper.NO_CACHE if case == "head" and P == 48 else {}
    rows += [
        row("3", case, "nonadaptive", TASK_QUEUE, "time_ms", P, off.frame_ms, nc.get("time_ms"), "no cache"),
        row("3", case, "nonadaptive", TASK_QUEUE, "speedup", P, off.speedup, nc.get("speedup"), "no cache"),
        # the bracket's other end: no paper value of its own (the paper's run is the default's)
        row(
            "3", case, "nonadaptive", TASK_QUEUE, "time_ms", P, all_data.frame_ms, None, "no cache, stack uncached too"
        ),
        row("3", case, "nonadaptive", TASK_QUEUE, "speedup", P, all_data.speedup, None, "no cache, stack uncached too"),
    ]
    return rows, detail


# ----------------------------------------------------------------------------- brackets


def _bracket_frame(work, costs, P: int, options: dict):
    from dashsim.brackets import bracket_frame

    return bracket_frame(work, costs, P, options)


def brackets(rec: Records, costs, P: int = 48, case: str = "head", pool=None):
    """The head's central figures under each modelling choice (:mod:`dashsim.brackets`):
    ``(summary, results)``; "no calibration" refits the compute costs without it."""
    from dashsim.brackets import NO_CALIBRATION, VARIANTS, summary

    refit: dict = {}  # variant -> its refitted costs (the full setting only)
    if not rec.setting.quick:
        works = [rec.work(case, "nonadaptive"), rec.work(case, "adaptive")]
        k = _hidden(costs)
        for v, opts in VARIANTS:
            if v == NO_CALIBRATION:
                refit[v] = replace(fit_with_memory(works, hidden_misses=0.0).costs, hidden_misses=0.0)
            elif opts.get("costs") == "no-walk":
                refit[v] = replace(fit_with_memory(works, hidden_misses=k, fixed=PRIORS_NO_WALK).costs, hidden_misses=k)
            elif opts.get("costs") == "sample-320":
                f = fit_with_memory(
                    works,
                    hidden_misses=k,
                    free=("ray", "box"),
                    fixed=replace(PRIORS, sample=float(INSTRUCTIONS_PER_SAMPLE)),
                )
                refit[v] = replace(f.costs, hidden_misses=k)
    keys, calls = [], []
    for v, opts in VARIANTS:
        for mode in MODES:
            keys.append((v, mode))
            calls.append((_bracket_frame, _frame(rec, pool, case, mode), refit.get(v, costs), P, opts))
    got = _run(calls, pool, "brackets")
    results = dict(zip(keys, got))
    return summary(results, fitted=() if rec.setting.quick else (("nonadaptive", "sgi_memory"),)), results


# ----------------------------------------------------------------------------- Fig. 7


def _fig7_sequence(frames, costs, P: int):
    """One Fig. 7 sequence on a worker: its frames loaded one at a time, in order, each
    dropped after both its runs (a head frame holds about 1 GB of traces once simulated)."""
    return overhead.fig7((cluster.resolve(f, cache=False) for f in frames), costs, P=P, hidden_misses=_hidden(costs))


def _fig7_series(rec: Records, costs, P: int, pool):
    """``{(case, mode): overhead.fig7(...)}``: here, one sequence at a time (each dropped
    after), or every sequence (its chain of frames, caches kept and flushed) as one job."""
    F = rec.setting.fig7_frames
    keys = [(name, mode) for name in rec.setting.fig7_cases for mode in MODES]
    if pool is None:
        series = {}
        for name, mode in keys:
            frames = [rec.work(name, mode, view=k) for k in range(F)]
            series[(name, mode)] = overhead.fig7(frames, costs, P=P, hidden_misses=_hidden(costs))
            del frames
            rec.forget()  # a head sequence holds gigabytes of traces
        return series
    calls = [(_fig7_sequence, [rec.spec(name, mode, view=k) for k in range(F)], costs, P) for name, mode in keys]
    return dict(zip(keys, _run(calls, pool, "Fig. 7")))


def fig7(rec: Records, costs, P: int = 48, pool=None):
    """Fig. 7: a rotation of ``setting.fig7_frames`` views 3 degrees apart at P, caches
    kept between frames and flushed before each.  Rows (frames after the first, where
    kept caches can matter): remote L2 read misses per cluster with each, their cut, and
    the largest frame-time difference (flushed - kept)."""
    rows, series = [], _fig7_series(rec, costs, P, pool)
    for name in rec.setting.fig7_cases:
        for mode in MODES:
            g = series[(name, mode)]
            later = slice(1, None)
            kept, fl = g["kept"]["remote"][later].mean(), g["flushed"]["remote"][later].mean()
            cut = 1 - kept / fl if fl else 0.0
            pcut = paper.FIG7["remote_reduction_max"] if (name, mode) == ("headsmall", "adaptive") else None
            slow = cast(dict, paper.FIG7["slower_ms_max"]).get(name)  # (paper.FIG7 mixes value types)
            rows += [
                row("fig7", name, mode, TASK_QUEUE, "remote_misses", P, kept, None, "caches kept"),
                row("fig7", name, mode, TASK_QUEUE, "remote_misses", P, fl, None, "caches flushed"),
                row("fig7", name, mode, TASK_QUEUE, "remote_miss_reduction", P, cut, pcut),
                row(
                    "fig7",
                    name,
                    mode,
                    TASK_QUEUE,
                    "time_ms",
                    P,
                    float(g["frame_ms_difference"][later].max()),
                    slow,
                    "flushed - kept, max",
                ),
                # the task-queue load variation over the views of the rotation (Table 2's view is frame 0)
                row(
                    "fig7",
                    name,
                    mode,
                    TASK_QUEUE,
                    "variation",
                    P,
                    float(g["kept"]["variation"].min()),
                    None,
                    "min over the rotation",
                ),
                row(
                    "fig7",
                    name,
                    mode,
                    TASK_QUEUE,
                    "variation",
                    P,
                    float(g["kept"]["variation"].max()),
                    None,
                    "max over the rotation",
                ),
            ]
    return rows, series


def plot_fig7(series, axes=None):
    """Remote and within-cluster L2 read misses per cluster per frame, kept against flushed."""
    import matplotlib.pyplot as plt

    if axes is None:
        _, axes = plt.subplots(1, len(series), figsize=(3.2 * len(series), 3.2), squeeze=False)
        axes = axes[0]
    for ax, ((name, mode), g) in zip(axes, series.items()):
        f = np.arange(len(g["kept"]["remote"]))
        ax.plot(f, g["kept"]["remote"], "o-", ms=3, label="remote, kept")
        ax.plot(f, g["flushed"]["remote"], "o--", ms=3, label="remote, flushed")
        ax.plot(f, g["kept"]["within"], "s-", ms=3, label="within cluster, kept")
        ax.plot(f, g["flushed"]["within"], "s--", ms=3, label="within, flushed")
        ax.set_title(f"{name} {mode}", fontsize="small")
        ax.set_xlabel("frame")
    axes[0].set_ylabel("L2 read misses per cluster")
    axes[0].legend(fontsize="xx-small")
    return axes


# ----------------------------------------------------------------------------- projection


def projection(rec: Records, costs, P: int = 64, pool=None):
    """The paper's 64-processor projection (4 frames/s at 256^3, 15 at 128^3: its
    adaptive 48-processor times scaled by 48/64), against the simulated 64-processor DASH
    for the head and headsmall as made here and for the setting's cubic volumes."""
    rows, results = [], {}
    cases = [rec.case("head"), rec.case("headsmall")] + list(rec.setting.projection_cases)
    keys = [(case, mode) for case in cases for mode in MODES]
    got = _run([(simulate, _frame(rec, pool, c, m), P, TASK_QUEUE, costs) for c, m in keys], pool, "projection")
    for (case, mode), r in zip(keys, got):
        results[(case.name, mode)] = r
        key = {"head": "head", "headsmall": "headsmall", "cube256": "head", "cube128": "headsmall"}.get(case.name)
        projection = cast(dict, paper.PROJECTION)  # (its values mix types)
        pt = projection["time_ms"].get(key) if mode == "adaptive" and key else None
        pf = projection["fps"].get(key) if mode == "adaptive" and key else None
        rows += [
            row("projection", case.name, mode, TASK_QUEUE, "time_ms", P, r.frame_ms, pt),
            row("projection", case.name, mode, TASK_QUEUE, "fps", P, 1000.0 / r.frame_ms, pf),
            row("projection", case.name, mode, TASK_QUEUE, "speedup", P, r.speedup),
        ]
    return rows, results
