"""The report's prose: how each table was made and why ours differs, with the measured numbers.

Each function takes the section's rows and returns Markdown; the numbers in it are read
from the rows, so the text never states a figure the run did not produce.
"""

from __future__ import annotations

from .rows import select

INTRO = """\
Every frame is rendered by volren (the work records: per-tile counts and every traced
ray's memory reads) and simulated by dashsim on a model of the 48-processor Stanford DASH
(clusters of 4 MIPS R3000 at 33 MHz, direct-mapped 64 KB / 256 KB caches, 16-byte lines,
pages interleaved over the clusters in use, latencies 1 / 14 / 30 / 100 / 135 cycles).
Speedups are against the modelled SGI 4D/320 uniprocessor (64-byte lines, local memory),
as the paper's.  The head and headsmall are resampled from the real CT scan
`head-scaleddown2` (128 x 128 x 56, 1 x 1 x 2) to the paper's 256 x 256 x 226 and
128 x 128 x 113, and rendered in the C reference's geometry (423 x 423 and 209 x 209:
178,929 and 43,681 rays against the paper's 173,056 and 43,681).  The paper's
ribonuclease map is not available: "ribonuclease" is the electron density of ubiquitin
(1UBI) on a 300 x 300 x 91 grid, rendered as concentric semi-transparent isovalue
surfaces at 432 x 432, so its row compares the shape of a workload, not the same data.
"""

PARETO = """\
Each point changes one knob from the default (step 1, cutoff 0.95, octree on,
nonadaptive, 8 x 8 tiles).  The error is against the float64 reference at step 1/4
compositing every sample (the truth); time here is the steady-state frame on this
machine (compilation apart), DASH time the simulated 48-processor frame (task queues,
compute costs only).  "front": no other point is both faster here and closer to the
truth.
"""


def _get(rows, **m):
    got = select(rows, **m)
    return got[0] if got else None


def _pct(x):
    return "n/a" if x is None else f"{100 * x:.1f}%"


def costs(c, st) -> str:
    if st.quick:
        return (
            "Compute costs: the simulator's default fit (quick setting), "
            f"{c.ray:.0f} cycles per ray and {c.sample:.0f} per sample.\n"
        )
    hidden = getattr(c, "hidden_misses", 0.0)
    cal = (
        f"  One stall parameter is calibrated, and declared here: {hidden:.2f} hidden misses per "
        "interpolated sample (reads the access trace does not hold, going to memory: "
        "`dashsim.memory.DashMemory(hidden_misses=...)`), fitted so that the SGI's nonadaptive "
        "memory share is the paper's 20%.  "
        if hidden
        else "  "
    )
    walk = (
        f"  The other costs are priors, instruction counts of the C loops: {c.miss_cost:.0f} per ray "
        f"that misses the volume, {c.descend:.0f} / {c.box:.0f} / {c.position:.0f} per descent / box / "
        f"sample position of the C program's pyramid walk (counted from the access traces), {c.tile:.0f} per tile "
        f"(`dashsim fit` prints each with its source and the fit's residuals).  "
        if getattr(c, "walks", False)
        else "  "
    )
    return (
        f"Compute costs, fitted once: {c.ray:.0f} cycles per ray and {c.sample:.0f} per sample "
        f"(the paper: about 320 instructions per sample), chosen so that the head's two modelled "
        f"uniprocessor frames (compute plus modelled memory stall) take the paper's uniprocessor "
        f"times (Table 1 time x speedup).{walk}{cal.lstrip()}The rows marked fitted in `report.json` "
        f"(`basis`) are "
        f"those: the head's uniprocessor times{' and its SGI nonadaptive shares' if hidden else ''}; "
        f"everything else below (48-processor times, speedups, the other data sets, Tables 2 and 3, "
        f"Fig. 7, the projection) is predicted by the model.\n"
    )


def table1(rows, st) -> str:
    lines = []
    for r in select(rows, quantity="speedup"):
        if not r["paper"]:
            continue
        t = _get(rows, dataset=r["dataset"], mode=r["mode"], quantity="time_ms")
        off = r["ratio"] - 1
        lines.append(
            f"- {r['dataset']} {r['mode']}: {t['ours']:.0f} ms (paper {t['paper']:.0f}), speedup "
            f"{r['ours']:.1f} against {r['paper']:.0f}: {100 * off:+.0f}%, "
            f"{'within' if abs(off) <= 0.10 else 'outside'} 10%"
        )
    text = "\n".join(lines) + "\n\n"
    hr = _get(rows, dataset="head", mode="nonadaptive", quantity="rays")
    hs = _get(rows, dataset="head", mode="nonadaptive", quantity="samples")
    ha = _get(rows, dataset="head", mode="adaptive", quantity="samples")
    if hr and hs and ha and not st.quick:
        text += (
            f"Why the counts differ: our head image is 423 x 423, the C reference's view geometry (the "
            f"paper does not give its own), so {100 * (hr['ratio'] - 1):+.0f}% rays; samples "
            f"({100 * (hs['ratio'] - 1):+.0f}% nonadaptive, {100 * (ha['ratio'] - 1):+.0f}% adaptive) "
            f"follow the classification and view, and are the C reference's own counts for the same "
            f"algorithm within 0.02% (docs/c-reference.md, Counts).  "
        )
    rb = _get(rows, dataset="ribonuclease", mode="nonadaptive", quantity="samples")
    if rb and rb["paper"]:
        text += (
            f"The 1UBI map takes {rb['ours']:,.0f} samples against the ribonuclease map's "
            f"{rb['paper']:,.0f} ({rb['ratio']:.2f}x): different data, so its times compare the "
            f"kind of workload, not the figure.  "
        )
    if not st.quick:
        text += (
            "Times: the costs are fitted so that the head's uniprocessor frames take the paper's; its "
            "48-processor times then differ from the paper's by exactly the speedup's difference.  "
            "Where our speedup is above the paper's, the modelled memory overhead is the reason: it "
            "is smaller than DASH's (Table 3 below), so the stall that grows with P costs less."
        )
    return text + "\n"


def fig6(rows, st) -> str:
    on = [r for r in rows if r["variant"] is None and r["P"] == max(x["P"] for x in rows)]
    off = [r for r in rows if r["variant"] == "octree off"]
    text = "Speedup at the largest P: " + ", ".join(f"{r['dataset']} {r['mode']} {r['ours']:.1f}" for r in on) + ".  "
    if off:
        top = max(r["P"] for r in off)
        text += (
            "With the octree off (more samples per ray, the same rays): "
            + ", ".join(f"{r['dataset']} {r['mode']} {r['ours']:.1f} at {top}" for r in off if r["P"] == top)
            + "; the paper reports nearly linear speedups without the octree too.\n"
        )
    return text + "\n"


def table2(rows, st) -> str:
    lines = []
    for mode in ("nonadaptive", "adaptive"):
        tq = _get(rows, mode=mode, scheme="task-queue:8", quantity="variation")
        best = _get(rows, mode=mode, quantity="variation", variant="best tile")
        si8 = _get(rows, mode=mode, scheme="static-interleaved:8", quantity="variation")
        if tq and si8:
            ok = "below" if tq["ours"] < 0.04 else "above"
            lines.append(
                f"{mode}: task-queue variation {_pct(tq['ours'])} ({ok} the paper's 4%); static "
                f"interleaved 8 x 8 {_pct(si8['ours'])} ({si8['ours'] / tq['ours']:.1f}x), best "
                f"interleaved tile {best['scheme'].split(':')[1]} x {best['scheme'].split(':')[1]} "
                f"{_pct(best['ours'])}"
            )
    text = "; ".join(lines) + ".\n\n"
    text += (
        "Variation is (max - min) / max of the per-processor rendering time (everything but the final barrier wait).  "
    )
    for mode in ("nonadaptive", "adaptive"):
        lt = _get(rows, mode=mode, scheme="task-queue:8", variant="longest tile")
        last = _get(rows, mode=mode, scheme="task-queue:8", variant="last tile, mean")
        ft = _get(rows, mode=mode, scheme="task-queue:8", quantity="time_ms", variant=None)
        tq = _get(rows, mode=mode, scheme="task-queue:8", quantity="variation")
        cq = _get(rows, mode=mode, scheme="central-queue:8", quantity="variation")
        cr = _get(rows, mode=mode, scheme="task-queue-cref:8", quantity="variation")
        if lt and last and ft and tq and tq["ours"] >= 0.04:
            text += (
                f"Why task queues vary more than 4% here ({mode}): when the queues run dry the "
                f"processors are all stealing the remaining tiles of the last unfinished blocks, "
                f"and the last tile each processor takes lasts {last['ours']:.0f} ms "
                f"on average ({last['ours'] / ft['ours']:.0%} of the {ft['ours']:.0f} ms frame; the "
                f"longest 8 x 8 tile takes {lt['ours']:.0f} ms), so they finish about that far apart.  "
            )
            if cq and cq["ours"] < 0.04:
                text += (
                    f"With the same tile costs a central queue, which hands out the whole image in "
                    f"scan-line order, varies {_pct(cq['ours'])}: the spread is the task queues' end "
                    f"game on this data, whose costly tiles are clustered, not a defect of the tile "
                    f"costs alone.  "
                )
            elif cq:
                text += (
                    f"A central queue with the same tile costs varies {_pct(cq['ours'])} too, so in "
                    f"this mode the tile costs themselves bound how evenly a dynamic scheme ends.  "
                )
            if cr:
                text += (
                    f"With the C reference's arrangement of the blocks (SPLASH volrend's main.c: "
                    f"12 x 4 at 48 processors, task-queue-cref) the variation is {_pct(cr['ours'])}.  "
                )
    text += (
        "The ordering of the schemes the paper compares is the paper's: task queues vary less "
        "than static interleaving, contiguous blocks most.  The paper's absolute times "
        "are its own; ours come from the fitted cost model, so the ratio column of the time rows "
        "mostly carries the Table 1 difference.\n"
    )
    return text + "\n"


def table3(rows, st, costs=None) -> str:
    parts = []
    for mode in ("nonadaptive", "adaptive"):
        m1 = _get(rows, mode=mode, P=1, quantity="memory_overhead")
        m48 = _get(rows, mode=mode, scheme="task-queue:8", quantity="memory_overhead", variant=None)
        inc = _get(rows, mode=mode, quantity="memory_increase")
        if m1 and m48 and inc:
            parts.append(
                f"{mode}: memory overhead {_pct(m1['ours'])} / {_pct(m48['ours'])} (paper "
                f"{_pct(m1['paper'])} / {_pct(m48['paper'])}), increase {_pct(inc['ours'])} "
                f"(paper {_pct(inc['paper'])})"
            )
    nc = _get(rows, variant="no cache", quantity="speedup")
    nct = _get(rows, variant="no cache", quantity="time_ms")
    sc = _get(rows, variant="no cache, stack uncached too", quantity="speedup")
    sct = _get(rows, variant="no cache, stack uncached too", quantity="time_ms")
    text = "; ".join(parts) + ".\n\n"
    if nc and nct:
        text += (
            f"Caches off: {nct['ours']:.0f} ms, speedup {nc['ours']:.1f} against a cacheless "
            f"uniprocessor (paper {nct['paper']:.0f} ms, {nc['paper']:.0f}), with the cluster buses' "
            "and mesh ports' queueing: the shared data uncached, the program's stack still cached"
        )
        if sc and sct:
            text += (
                f"; with the stack's loads going to memory too (all data uncached: the rates measured "
                f"on the C program compiled for the R3000, dashsim.stack_traffic), {sct['ours']:.0f} ms "
                f"and {sc['ours']:.1f}"
            )
            lo, hi = sorted((nct["ours"], sct["ours"]))
            if nct["paper"] is not None and lo <= nct["paper"] <= hi:
                text += ": the paper's time lies between the two readings of 'data caching turned off'"
        text += ".\n\n"
    text += _memory_why(rows, st, getattr(costs, "hidden_misses", 0.0) if costs is not None else 0.0)
    text += _speedup_from_shares(rows)
    return text + "\n"


def shares_speedup(P: int, m1: float, increase: float, sync_idle: float) -> float:
    """The P-processor speedup that Table 3's shares imply: compute is the same on 1 and P
    processors, the summed stall is ``(1 + increase)`` times the uniprocessor's (share
    ``m1`` of its time) and ``sync_idle`` is the share of the P processors' summed time
    spent in synchronization and idle, so ``P T_P (1 - sync_idle) = T_1 (1 - m1) + T_1 m1
    (1 + increase)``: speedup ``T_1 / T_P = P (1 - sync_idle) / (1 + m1 increase)``."""
    return P * (1 - sync_idle) / (1 + m1 * increase)


def _speedup_from_shares(rows) -> str:
    """How the speedup's difference from the paper's splits between the uniprocessor memory
    share and the rest (the growth of stall with P, synchronization)."""
    parts, split = [], []
    for mode in ("nonadaptive", "adaptive"):
        m1 = _get(rows, mode=mode, P=1, quantity="memory_overhead")
        inc = _get(rows, mode=mode, quantity="memory_increase")
        sy = _get(rows, mode=mode, scheme="task-queue:8", quantity="sync_idle")
        if not (m1 and inc and sy) or m1["paper"] is None or inc["paper"] is None or sy["paper"] is None:
            continue
        P = sy["P"]
        ours = shares_speedup(P, m1["ours"], inc["ours"], sy["ours"])
        base = shares_speedup(P, m1["paper"], inc["ours"], sy["ours"])
        paper = shares_speedup(P, m1["paper"], inc["paper"], sy["paper"])
        parts.append(
            f"{mode}: the shares give speedup {ours:.1f} (the simulated frame's); with the "
            f"paper's uniprocessor share ({_pct(m1['paper'])}) and our increase and "
            f"synchronization it would be {base:.1f}; the paper's three shares give {paper:.1f}"
        )
        split.append(
            f"{mode} {ours - paper:+.1f}: {ours - base:+.1f} from the uniprocessor share, "
            f"{base - paper:+.1f} from the increase and synchronization"
        )
    if not parts:
        return ""
    return (
        "\n\nWhat the shares do to the speedup (P (1 - sync idle) / (1 + share x increase), exact "
        "since compute is the same on 1 and P processors): " + "; ".join(parts) + ".  So the "
        "speedups differ from the paper's by " + "; ".join(split) + ".\n"
    )


def _memory_why(rows, st, hidden: float = 0.0) -> str:
    """What the memory model charges and where its shares stand against the paper's, from the
    uniprocessor rows; ``hidden`` is the calibrated hidden misses per sample (0: none)."""
    from dashsim.machine import Machine
    from volren.access_trace import READS_PER_SAMPLE

    sgi = Machine.sgi_4d320()
    mem_read = sgi.local - sgi.l1_hit  # a read served from the SGI's memory stalls this long
    hidden_cyc = hidden * (sgi.local + sgi.fill_cycles)  # a hidden miss: memory and the line fill
    text = (
        "What the memory model charges: the reads the C program makes of its data (per "
        "interpolated sample 8 opacities, 8 normal codes, the 8 shades they index and the "
        "depth-cueing factor; the pyramid nodes of its octree walk, levels 5 down to 2 per box "
        "and level 0 at every position of an occupied level-2 box, option.c's defaults; per "
        "composited ray its pixel; the pixel states and the shading table) at the addresses the C "
        "program gives them, each at its level's latency, with writes buffered, and the R3000's "
        "TLB refills" + (f", and the {hidden:.2f} calibrated hidden misses per sample" if hidden else "") + ".  "
    )
    for mode in ("nonadaptive", "adaptive"):
        m1 = _get(rows, mode=mode, P=1, quantity="memory_overhead")
        t1 = _get(rows, mode=mode, P=1, quantity="time_ms")
        n = _get(rows, mode=mode, P=1, quantity="samples")
        if not (m1 and t1 and n and m1["paper"] and n["paper"]) or st.quick:
            continue
        cyc = 1e-3 * sgi.clock_hz
        ours = m1["ours"] * t1["ours"] * cyc / n["ours"]
        paper = m1["paper"] * t1["ours"] * cyc / n["paper"]  # the uniprocessor time is the paper's (fitted)
        text += (
            f"{mode.capitalize()}, one processor: the paper's {_pct(m1['paper'])} of its "
            f"{t1['ours'] / 1000:.1f} s is {paper:.0f} stall cycles per interpolated sample "
            f"({n['paper']:,.0f} samples), the model's {_pct(m1['ours'])} is {ours:.0f} "
            f"({n['ours']:,.0f})"
        )
        if hidden:
            text += (
                f", of which {hidden_cyc:.0f} are the hidden misses and {ours - hidden_cyc:.0f} the "
                f"traced reads and TLB refills"
            )
        text += (
            f"; a read served from the SGI's memory stalls {mem_read} cycles, so the paper's figure "
            f"from data reads alone would need {paper / mem_read:.1f} of every sample's "
            f"{READS_PER_SAMPLE} reads to miss both caches, while consecutive samples of a ray "
            f"share half their corners and neighbouring rays the rest.  "
        )
    text += (
        "The paper measured with MTOOL [7], which counts as memory overhead the time beyond its "
        "instruction-count estimate, so its shares include stalls outside the data reads (stack "
        "and other non-voxel data, which the paper found dominate the 320 instructions of a "
        "sample, the write buffer, bus contention) that neither the paper nor the C source "
        "quantifies"
        + (
            ": the hidden misses stand for them, fitted on the SGI's nonadaptive share "
            "alone, so the adaptive share and every 48-processor figure test the model"
            if hidden
            else ", and the model leaves out"
        )
        + ".\n"
    )
    return text


def fig7(rows, st) -> str:
    parts = []
    for r in select(rows, quantity="remote_miss_reduction"):
        d = _get(rows, dataset=r["dataset"], mode=r["mode"], quantity="time_ms")
        parts.append(
            f"{r['dataset']} {r['mode']}: kept caches cut remote misses by {_pct(r['ours'])}, "
            f"flushed frames at most {d['ours']:.1f} ms slower"
        )
    var = []
    for r in select(rows, quantity="variation", variant="min over the rotation"):
        hi = _get(rows, dataset=r["dataset"], mode=r["mode"], quantity="variation", variant="max over the rotation")
        var.append(f"{r['dataset']} {r['mode']} {_pct(r['ours'])} to {_pct(hi['ours'])}")
    text = (
        "; ".join(parts) + ".  The paper: up to 50% fewer remote misses (headsmall, adaptive), "
        "within-cluster misses nearly unchanged, and at most 20 ms (head) / under 10 ms "
        "(headsmall) slower without interframe effects.  Frames after the first are "
        "averaged: frame 0 starts cold either way."
    )
    if var:
        text += (
            "  Task-queue load variation over the views of the rotation (caches kept; Table 2 "
            "is its first view): " + ", ".join(var) + "."
        )
    return text + "\n\n"


def projection(rows, st) -> str:
    parts = []
    for r in select(rows, quantity="fps", mode="adaptive"):
        parts.append(f"{r['dataset']} {r['ours']:.1f} frames/s" + (f" (paper {r['paper']:.0f})" if r["paper"] else ""))
    return (
        "Adaptive frames at 64 processors: " + ", ".join(parts) + ".  The paper's projection "
        "is its 48-processor adaptive time scaled by 48/64, i.e. perfect scaling from 48 to "
        "64; the simulation runs 64 processors (16 clusters) and so includes the load "
        "imbalance, synchronization and remote-memory cost of the larger machine.  cube256 / "
        "cube128 are head-scaleddown2 resampled to 256^3 / 128^3 voxels.\n\n"
    )


def pareto(points) -> str:
    front = [p.label for p in points if p.front]
    d = next((p for p in points if p.label == "default"), None)
    text = f"On the front (time here): {', '.join(front)}.  "
    if d:
        text += (
            f"The default takes {d.ms:.1f} ms here at ΔE00 {d.error['ciede2000_mean']:.3f} (mean) against the truth.  "
        )
    ad = [p for p in points if p.knob == "adaptive" and p.ms < (d.ms if d else 0)]
    if d and not ad:
        text += (
            "No adaptive point is faster than the nonadaptive default on this machine (volren's "
            "adaptive frames cost more than full ones here, issue 18), though each traces fewer "
            "rays and is faster on the simulated DASH.  "
        )
    return text + "\n"


BRACKETS = (
    "Each modelling choice that the machine or the program leaves open is run alone, everything else "
    "at the default (`dashsim.brackets`): where the arrays lie (`record`: the record's own page-aligned "
    "arrays, against the C program's), the TLB (off; one TLB in the program's order with free "
    "page-table loads), cache indexing (`virtual`: by the program's addresses, against the frames each "
    "cluster hands out), the write buffer (off), the one calibrated stall parameter (none, the "
    "compute costs refitted without it) and the split of compute between samples and the C program's "
    "pyramid walk (the costs refitted, the calibration kept: without the walk and the tile, the model "
    "before them; with `sample` at the paper's 320 instructions and `ray` and `box` fitted).  The "
    "range column spans the default and every choice; the costs are the default's fitted ones (the "
    "refitted choices' their own), so a choice moves the uniprocessor times too.\n"
)
