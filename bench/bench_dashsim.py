"""Benchmark of dashsim: simulator speed (events/s, seconds per simulated frame).

    python bench/bench_dashsim.py [WORK.npz ...] [--repeat N] [--quick]
                                  [--adaptive TRACE.npz ... [--threshold T --compare '>' --c-reference]]

Without arguments it synthesizes head-like frames (dashsim.work.synthetic_head): the head
at 423 x 423 (2,809 tiles of 8 x 8, 53 x 53), built at 4 x 4 so static interleaving can
also run with 4 x 4 tiles; with TileWork .npz paths it uses those instead.

1. One 48-processor frame of the head under each scheme (best of --repeat).
2. The sweep P in {1, 2, 4, 8, 16, 32, 48, 64} for every scheme on the head.
3. The issue's target workload: that sweep for both modes on three datasets (head 423,
   headsmall 209, a 432 x 432 frame with ribonuclease-like sample counts), against the
   one-minute target.  The adaptive frames here are adaptive-*shaped* synthetic frames
   (traced corner lattice + rim rays, interpolation phase) without regions, so they run
   without the corner-pixel protocol.
4. The corner-pixel protocol on a real adaptive frame (``--adaptive``: an
   ``AdaptiveTrace.save`` .npz, e.g. the head at 423 x 423 rendered by volren, with the
   rule it was rendered with): the sweep P in {1, ..., 64} for every scheme, events/s and
   seconds per frame, and per scheme at 48 processors the wait-queue entries, busy waits
   and shared corners.  Skipped (with a message) when no trace is given.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

if __name__ == "__main__" and not __package__:  # run as a file (python bench/NAME.py), not -m:
    sys.path[0] = str(Path(__file__).resolve().parents[1])  # import bench and volren from the checkout

import numpy as np

import dashsim
from dashsim.experiment import PAPER_P

SCHEMES = ["task-queue:8", "static-contiguous:8", "static-interleaved:8", "static-interleaved:4", "central-queue:8"]


def machine_info() -> str:
    return (
        f"{platform.platform()} | {platform.processor() or platform.machine()} | "
        f"{os.cpu_count()} CPUs | Python {platform.python_version()} | numpy {np.__version__}"
    )


def datasets(paths):
    if paths:
        return {Path(p).stem: dashsim.FrameWork.load(p) for p in paths}
    head = dashsim.synthetic_head(423, tile=4)
    return {
        "head-nonadaptive": head,
        "head-adaptive": dashsim.synthetic_head(423, tile=4, samples=353_144, adaptive_rays=24_581),
        "headsmall-nonadaptive": dashsim.synthetic_head(209, tile=4, samples=101_436),
        "headsmall-adaptive": dashsim.synthetic_head(209, tile=4, samples=62_337, adaptive_rays=7_844),
        "ribo-like-nonadaptive": dashsim.synthetic_head(432, tile=4, samples=882_553, seed=1),
        "ribo-like-adaptive": dashsim.synthetic_head(432, tile=4, samples=456_258, adaptive_rays=38_141, seed=1),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("work", nargs="*", help="TileWork .npz files (default: synthetic frames)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="skip the full target workload")
    ap.add_argument(
        "--adaptive",
        nargs="*",
        default=[],
        metavar="TRACE.npz",
        help="AdaptiveTrace .npz files for the corner-pixel protocol sweep (section 4)",
    )
    # the rule defaults to the one each trace stores
    ap.add_argument("--threshold", type=float, default=None)
    ap.add_argument("--compare", choices=(">", ">="), default=None)
    ap.add_argument("--c-reference", action="store_true", default=None)
    ap.add_argument("--only-adaptive", action="store_true", help="run section 4 only")
    args = ap.parse_args(argv)

    print("machine:", machine_info())
    if args.only_adaptive:
        return adaptive_section(args)
    t = time.perf_counter()
    works = datasets(args.work)
    print(f"built {len(works)} frames in {time.perf_counter() - t:.2f} s")
    first_name, first = next(iter(works.items()))
    # schemes at 4 x 4 only if the record allows it
    schemes = [s for s in SCHEMES if int(s.split(":")[1]) % first.tile == 0]
    print(
        f"frame for 1-2: {first_name}: image {first.image_shape}, record tile {first.tile}, "
        f"{first.at_tile(8).ntiles} tiles of 8 x 8, totals {first.totals()}"
    )

    print(f"\n1. one 48-processor frame (best of {args.repeat}; record=False as in sweeps)")
    print(f"{'scheme':22s} {'events':>8s} {'wall ms':>8s} {'events/s':>10s} {'sim ms':>8s} {'speedup':>7s}")
    for spec in schemes:
        name, tile = spec.split(":")
        best = None
        for _ in range(args.repeat):
            r = dashsim.simulate(first, 48, name, tile=int(tile), record=False)
            best = r if best is None or r.wall_s < best.wall_s else best
        print(
            f"{spec:22s} {best.events:8d} {1e3 * best.wall_s:8.2f} {best.events / best.wall_s:10.0f} "
            f"{best.frame_ms:8.1f} {best.speedup:7.2f}"
        )
    r = dashsim.simulate(first, 48, "task-queue", tile=8, record=True)
    print(f"   (task-queue with timeline recording: {1e3 * r.wall_s:.2f} ms)")

    print(f"\n2. sweep P in {list(PAPER_P)}, every scheme, {first_name}")
    s = timed_sweep({first_name: first}, schemes)
    print(s.table())
    print()
    print(s.load_table(48))

    if not args.quick:
        print(
            f"\n3. target workload: {len(works)} frames x {len(schemes)} schemes x {len(PAPER_P)} P "
            "(target: under 60 s)"
        )
        full = timed_sweep(works, schemes, progress=True)
        print("\nat 48 processors (adaptive rows: phases only, no corner-pixel protocol):")
        rows = [d for d in full.rows() if d["P"] == 48]
        print(f"{'frame':24s} {'scheme':22s} {'ms':>8s} {'speedup':>7s} {'var%':>5s} {'sync+idle%':>10s}")
        for d in rows:
            print(
                f"{d['work']:24s} {d['scheme']:22s} {d['frame_ms']:8.1f} {d['speedup']:7.2f} "
                f"{100 * d['variation']:5.1f} {100 * d['sync_idle']:10.2f}"
            )
    return adaptive_section(args)


def timed_sweep(works, schemes, progress=False, prefix=""):
    """dashsim.sweep over PAPER_P, timed: prints frames, events/s and seconds per frame."""
    t = time.perf_counter()
    s = dashsim.sweep(works, PAPER_P, schemes, progress=progress)
    dt = time.perf_counter() - t
    ev = sum(r.events for r in s.results)
    print(
        f"{prefix}{len(s.results)} frames, {ev} events in {dt:.2f} s: {ev / dt:.0f} events/s, "
        f"{dt / len(s.results) * 1e3:.1f} ms per frame"
    )
    return s


def adaptive_section(args) -> int:
    print("\n4. corner-pixel protocol on real adaptive traces")
    if not args.adaptive:
        print(
            "   skipped: no adaptive trace given (--adaptive TRACE.npz, written by "
            "volren's AdaptiveTrace.save; e.g. the head at 423 x 423)"
        )
        return 0
    schemes = ["task-queue:8", "static-contiguous:8", "static-interleaved:8", "static-interleaved:4", "central-queue:8"]
    for path in args.adaptive:
        t = time.perf_counter()
        aw = dashsim.AdaptiveWork.load(path, args.threshold, args.compare, args.c_reference)
        print(
            f"{Path(path).stem}: image {aw.image_shape}, wmax {aw.wmax}, record tile {aw.record_tile}, "
            f"{aw.rays_traced} rays traced, {len(aw.region_size)} regions, rule {aw.rule}; "
            f"loaded and verified in {time.perf_counter() - t:.2f} s"
        )
        sch = [s for s in schemes if int(s.split(":")[1]) % aw.wmax == 0]
        best = None
        for _ in range(args.repeat):
            r = dashsim.simulate(aw, 48, "task-queue", tile=8, record=False)
            best = r if best is None or r.wall_s < best.wall_s else best
        print(
            f"   one 48-processor task-queue frame: {best.events} events, {1e3 * best.wall_s:.1f} ms, "
            f"{best.events / best.wall_s:.0f} events/s (best of {args.repeat})"
        )
        s = timed_sweep({aw.name: aw}, sch, prefix="   sweep: ")
        print(s.table())
        print()
        print(s.load_table(48))
        print()
        print(s.adaptive_table(48))
        bad = [r for r in s.results if not r.adaptive.matches_serial]
        print(f"   every frame reproduces the serial decisions and traced set: {not bad}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
