"""Benchmark of dashsim's memory model, and what it gives against the paper (Table 3, Fig. 7).

    .venv/bin/python bench/bench_memory.py [--records bench/out/records] [--repeat 3]
                                           [--fig7 headsmall] [--fig7-frames 10] [--json OUT.json]

1. Records: the head (256 x 256 x 226, C-reference mode, 423 x 423, the first view
   ``orthographic(scene.shape, 90, -36)``), nonadaptive and adaptive (wmax 4, the C
   reference's ">= 16"), with access traces (``volren.access_trace``), read from ``--records``
   or rendered there when absent (``head-acc.npz``, ``head-trace-acc.npz``).
2. Speed: one 48-processor frame with the memory model (``--memory dash``): seconds for
   the frame, for its SGI baseline and in all, and reads per second (best of --repeat).
3. The cost fit without double counting (``calibration.fit_with_memory``): compute cycles per
   sample next to the paper's ~320 instructions.
4. With those costs: Table 3 for both modes, the speedups at 48 (paper: 40 and 33), caching
   off (paper: speedup 23, 2.7 s) and all pages on one cluster with bus/mesh queueing.
5. Fig. 7 (``--fig7 DATASET``, default headsmall; ``--fig7 none`` skips it): a rotation of
   ``--fig7-frames`` frames, 3 degrees a frame about y, at 48 processors, caches kept
   between frames and flushed: L2 read misses per cluster (remote, within the cluster)
   and the frame-time difference.  Its records are rendered into ``--records`` too.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if __name__ == "__main__" and not __package__:  # run as a file (python bench/NAME.py), not -m:
    sys.path[0] = str(Path(__file__).resolve().parents[1])  # import bench and volren from the checkout

import numpy as np  # noqa: E402

import dashsim  # noqa: E402
from bench.cases import FIRST_VIEW  # noqa: E402
from bench.hostinfo import cpu_model  # noqa: E402
from dashsim import costs as C  # noqa: E402
from dashsim import overhead  # noqa: E402
from dashsim.calibration import fit_with_memory  # noqa: E402
from dashsim.memory import DashMemory  # noqa: E402
from dashsim.queueing import with_queueing  # noqa: E402


def machine_info() -> str:
    cpu = cpu_model(platform.processor() or platform.machine())
    return (
        f"{platform.platform()} | {cpu} | {os.cpu_count()} CPUs | Python {platform.python_version()} | "
        f"numpy {np.__version__}"
    )


def render_records(
    out: Path, dataset: str = "head", views=(FIRST_VIEW,), adaptive_too: bool = True, stem: str | None = None
) -> list:
    """Render ``dataset`` (C-reference mode) at ``views`` and save work records with traces."""
    from volren import access_trace, adaptive, prepare, render
    from volren.camera import orthographic
    from volren.volume import dataset as load_dataset

    scene = prepare(load_dataset(dataset), c_reference=True)
    paths = []
    for i, (ax, ay) in enumerate(views):
        cam = orthographic(scene.shape, ax, ay)
        name = stem or dataset
        suffix = "" if len(views) == 1 else f"-{i:02d}"
        f = render(scene, cam)
        p = out / f"{name}{suffix}-acc.npz"
        access_trace.save_work(p, f, scene, cam, accesses=True)
        paths.append(p)
        if adaptive_too:
            fa = adaptive.render_adaptive(scene, cam, adaptive=adaptive.AdaptiveOptions(compare=">="))
            pa = out / f"{name}{suffix}-trace-acc.npz"
            access_trace.save_work(pa, fa, scene, cam, accesses=True)
            paths.append(pa)
        print(f"  rendered {dataset} view {ax:g} {ay:g} -> {p.name}", flush=True)
    return paths


def speed(work, repeat: int) -> dict:
    best = None
    for _ in range(repeat):
        m = DashMemory("dash")
        t0 = time.perf_counter()
        r = dashsim.simulate(work, 48, memory=m)
        total = time.perf_counter() - t0
        if best is None or total < best["total_s"]:
            best = dict(total_s=total, frame_s=r.wall_s, baseline_s=total - r.wall_s, result=r)
    reads = work.accesses.reads
    best["reads"] = reads
    best["reads_per_s_frame"] = reads / best["frame_s"]
    best["reads_per_s_total"] = 2 * reads / best["total_s"]  # the frame and its baseline each serve every read
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--records",
        type=Path,
        default=ROOT / "bench" / "out" / "records",
        help="directory of the records (rendered there when absent)",
    )
    ap.add_argument("--repeat", type=int, default=3, help="timed runs of the speed test (best is shown)")
    ap.add_argument("--fig7", default="headsmall", help="dataset of the Fig. 7 rotation ('none': skip)")
    ap.add_argument("--fig7-frames", type=int, default=10, help="frames of the Fig. 7 rotation")
    ap.add_argument("--json", type=Path, help="write every figure as JSON")
    args = ap.parse_args(argv)
    out = args.records
    out.mkdir(parents=True, exist_ok=True)
    print("machine:", machine_info())
    report: dict = {"machine": machine_info()}

    paths = [out / "head-acc.npz", out / "head-trace-acc.npz"]
    if not all(p.exists() for p in paths):
        print("rendering the head records with access traces (volren) ...", flush=True)
        render_records(out, "head")
    t0 = time.perf_counter()
    fw = dashsim.FrameWork.load(paths[0])
    aw = dashsim.AdaptiveWork.load(paths[1])
    print(
        f"records: {fw.accesses.rays} rays / {fw.accesses.reads:,} reads (nonadaptive), "
        f"{aw.accesses.rays} rays / {aw.accesses.reads:,} reads (adaptive); layout "
        f"{fw.accesses.layout.total_bytes / 2**20:.1f} MB; loaded in {time.perf_counter() - t0:.2f} s"
    )

    print(f"\n== speed: head 423^2, 48 processors, --memory dash (best of {args.repeat}) ==")
    for label, w in (("nonadaptive", fw), ("adaptive", aw)):
        s = speed(w, args.repeat)
        print(
            f"{label:12s} frame {s['frame_s']:.2f} s + SGI baseline {s['baseline_s']:.2f} s = "
            f"{s['total_s']:.2f} s; {s['reads_per_s_frame'] / 1e6:.1f} M reads/s in the frame, "
            f"{s['reads_per_s_total'] / 1e6:.1f} M reads/s in all"
        )
        report[f"speed_{label}"] = {k: v for k, v in s.items() if k != "result"}

    print("\n== cost fit with the memory model (compute + modelled SGI stall = Table 1 time x speedup) ==")
    f = fit_with_memory([fw, aw])
    print(f.table())
    costs = f.costs
    report["fit"] = dict(
        costs=costs.as_dict(),
        stall=f.stall,
        cycles_per_sample=costs.sample,
        paper_instructions_per_sample=C.INSTRUCTIONS_PER_SAMPLE,
        cpu_share_fit=C.default_costs().as_dict(),
    )
    print(f"(the fit without the model, on the paper's CPU share: {C.default_costs().sample:.0f} cycles per sample)")

    print("\n== Table 3 (head, 48 processors, task queue, fitted costs) ==")
    for label, w in (("nonadaptive", fw), ("adaptive", aw)):
        rows = overhead.table3(w, costs)
        d = rows["48 proc DASH"]
        paper = C.PAPER_TABLE1[("head", label)]
        print(
            f"-- {label}: frame {d['frame_ms']:.0f} ms (paper {paper['ms']}), speedup {d['speedup']:.1f} "
            f"(paper {paper['speedup']}); SGI frame {rows['1 proc SGI']['frame_ms']:.0f} ms"
        )
        print(overhead.format_table3(rows, overhead.PAPER_TABLE3[label]))
        report[f"table3_{label}"] = {k: v for k, v in rows.items() if k != "result"}

    print("\n== caching off, and one cluster holding every page (head, nonadaptive, 48) ==")
    on = dashsim.simulate(fw, 48, costs=costs, memory=DashMemory("dash"))
    off = dashsim.simulate(fw, 48, costs=costs, memory=DashMemory("no-cache"))
    one = with_queueing(lambda m: dashsim.simulate(fw, 48, costs=costs, memory=m), DashMemory("one-cluster"))
    for label, r in (("dash", on), ("no-cache", off), ("one-cluster", one)):
        util = r.memory.bus_lines * (r.memory.line_bytes / (64e6 / 33e6)) / r.frame_cycles
        print(
            f"{label:12s} frame {r.frame_ms:7.0f} ms  speedup {r.speedup:5.1f}  stall share "
            f"{100 * r.breakdown()['stall']:5.1f}%  busiest cluster bus {100 * util.max():5.1f}% "
            f"(cluster {int(util.argmax())}), mean {100 * util.mean():4.1f}%"
        )
    print(
        f"no-cache / cache frame time: {off.frame_cycles / on.frame_cycles:.2f}x (paper: 2.7 s, 3.9x; "
        f"speedup 23 against the uncached uniprocessor)"
    )
    print(f"one-cluster queueing iterations (frame cycles): {one.extra['queueing']['frame_cycles']}")
    report["switches"] = {
        k: dict(frame_ms=r.frame_ms, speedup=r.speedup, shares=r.shares())
        for k, r in (("dash", on), ("no-cache", off), ("one-cluster", one))
    }

    if args.fig7 != "none":
        print(f"\n== Fig. 7: {args.fig7}, {args.fig7_frames} frames rotating 3 degrees about y, 48 processors ==")
        views = [(FIRST_VIEW[0], FIRST_VIEW[1] + 3.0 * k) for k in range(args.fig7_frames)]
        rot = [out / f"{args.fig7}-rot-{k:02d}-acc.npz" for k in range(args.fig7_frames)]
        if not all(p.exists() for p in rot):
            render_records(out, args.fig7, views, adaptive_too=True, stem=f"{args.fig7}-rot")
        for label, pat in (("nonadaptive", "{:02d}-acc"), ("adaptive", "{:02d}-trace-acc")):
            frames = []
            for k in range(args.fig7_frames):
                p = out / f"{args.fig7}-rot-{pat.format(k)}.npz"
                frames.append(dashsim.FrameWork.load(p) if label == "nonadaptive" else dashsim.AdaptiveWork.load(p))
            g = overhead.fig7(frames, costs)
            kept, fl = g["kept"], g["flushed"]
            print(f"-- {label}: per frame, L2 read misses per cluster (mean of 12 clusters)")
            print("frame  remote kept  remote flushed  within kept  within flushed   ms kept  ms flushed  diff ms")
            for k in range(args.fig7_frames):
                print(
                    f"{k:5d} {kept['remote'][k]:12.0f} {fl['remote'][k]:15.0f} {kept['within'][k]:12.0f} "
                    f"{fl['within'][k]:15.0f} {kept['frame_ms'][k]:9.1f} {fl['frame_ms'][k]:11.1f} "
                    f"{g['frame_ms_difference'][k]:8.2f}"
                )
            later = slice(1, None)
            red = 1 - kept["remote"][later].mean() / fl["remote"][later].mean()
            print(
                f"frames 1..: remote misses {100 * red:.0f}% fewer with kept caches; within-cluster "
                f"{100 * (1 - kept['within'][later].mean() / fl['within'][later].mean()):.0f}% fewer; "
                f"frame time {g['frame_ms_difference'][later].mean():.2f} ms longer flushed (max "
                f"{g['frame_ms_difference'][later].max():.2f})"
            )
            report[f"fig7_{label}"] = {
                k: (v.tolist() if isinstance(v, np.ndarray) else {a: b.tolist() for a, b in v.items()})
                for k, v in g.items()
            }
    if args.json:
        args.json.write_text(json.dumps(report, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
