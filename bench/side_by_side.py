"""volren and the C reference (SPLASH-3 volrend) timed alternately in one run: ratios of medians.

    .venv/bin/python bench/side_by_side.py --volrend BIN [--cases head-scaleddown2,headsmall,head]
        [--rounds 5] [--frames 4] [--json OUT.json]

(``bench/bench_render.py --volrend BIN`` runs the same section after its own.)  ``BIN`` is the
C reference built by ``../shared/peers/build_volrend.sh`` (measurement-only changes: a
microsecond clock, per-frame times and counters on stdout).  Per case the volume is written
as a ``.den`` into a temporary folder; each round runs, one after the other, volren's
nonadaptive and adaptive frame (``--repeats`` calls each, C-reference mode, the first view)
and the binary on 1 and 2 threads, nonadaptive and adaptive (``FRAMES`` frames per sequence;
its first frame is dropped as the cold one).  A frame of the binary is its slowest thread's
ray-tracing time plus its interpolation time.  Printed: medians over all rounds and the
ratios volren / C from the same run, so that load from other processes falls on both.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import volren  # noqa: E402

volren.use_cpu_devices()

try:
    from volren.formats import write_den
except ImportError:  # the layout before volume.py was split
    from volren.volume import write_den

from bench.cases import C_REFERENCE_CASES as CASES  # noqa: E402  (bench/cases.py)


def run_volrend(binary: str, folder: str, threads: int, frames: int, adaptive: bool) -> list[float]:
    """Per-frame milliseconds of one run of the binary on ``folder/v.den`` (cold frame dropped)."""
    cmd = [binary, str(threads), "v", str(frames)] + (["-a"] if adaptive else [])
    out = subprocess.run(cmd, cwd=folder, capture_output=True, text=True, timeout=900, check=True).stdout
    rows = [
        [int(w) for w in line.split()]
        for line in out.splitlines()
        if len(line.split()) == 7 and all(w.isdigit() for w in line.split())
    ]
    per_frame = {}
    for _node, frame, trace_us, interp_us, *_ in rows:  # one row per thread per frame
        per_frame[frame] = max(per_frame.get(frame, 0), trace_us + interp_us)
    ms = [per_frame[f] / 1e3 for f in sorted(per_frame)]
    return ms[1:] or ms


def time_volren(scene, camera, repeats: int, adaptive: bool) -> list[float]:
    opts = volren.AdaptiveOptions(compare=">=")
    fn = (
        (lambda: volren.render_adaptive(scene, camera, adaptive=opts))
        if adaptive
        else (lambda: volren.render(scene, camera))
    )
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t) * 1e3)
    return ts


def side_by_side(binary: str, cases=CASES, rounds: int = 5, frames: int = 4, repeats: int = 5) -> list[dict]:
    binary = str(Path(binary).resolve())
    if not os.access(binary, os.X_OK):
        raise SystemExit(f"--volrend {binary}: not an executable (build it with ../shared/peers/build_volrend.sh)")
    rows = []
    for case in cases:
        vol = volren.dataset(case)
        scene = volren.prepare(vol, c_reference=True)
        cam = volren.orthographic(scene.shape, 90, -36)
        for adaptive in (False, True):  # compile outside the timings
            time_volren(scene, cam, 1, adaptive)
        t = {k: [] for k in ("volren", "volren_ad", "c1", "c2", "c1_ad", "c2_ad")}
        with tempfile.TemporaryDirectory() as tmp:
            write_den(Path(tmp) / "v.den", vol)
            for _ in range(rounds):
                t["volren"] += time_volren(scene, cam, repeats, False)
                t["volren_ad"] += time_volren(scene, cam, repeats, True)
                for th in (1, 2):
                    t[f"c{th}"] += run_volrend(binary, tmp, th, frames, False)
                    t[f"c{th}_ad"] += run_volrend(binary, tmp, th, frames, True)
        med = {k: statistics.median(v) for k, v in t.items()}
        row = dict(
            case=case,
            image=camera_side(cam),
            medians_ms=med,
            mins_ms={k: min(v) for k, v in t.items()},
            ratio_vs_c2=med["volren"] / med["c2"],
            ratio_vs_c1=med["volren"] / med["c1"],
            ratio_ad_vs_c2=med["volren_ad"] / med["c2_ad"],
            adaptive_over_full=med["volren_ad"] / med["volren"],
            c_adaptive_over_full=med["c2_ad"] / med["c2"],
        )
        rows.append(row)
        print_row(row)
    return rows


def camera_side(cam) -> int:
    return int(cam.width)


def print_row(r: dict) -> None:
    m = r["medians_ms"]
    print(
        f"{r['case']:17s} {r['image']:4d}^2  volren {m['volren']:7.1f} ms (adaptive {m['volren_ad']:7.1f})  "
        f"C 1t {m['c1']:6.1f} / 2t {m['c2']:6.1f} ms (adaptive {m['c1_ad']:5.1f} / {m['c2_ad']:5.1f})  "
        f"volren/C2t {r['ratio_vs_c2']:.2f}  adaptive/C2t {r['ratio_ad_vs_c2']:.2f}  "
        f"adaptive/full: volren {r['adaptive_over_full']:.2f}, C {r['c_adaptive_over_full']:.2f}",
        flush=True,
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--volrend", required=True, metavar="BIN", help="the C reference's binary")
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--rounds", type=int, default=5, help="alternating rounds (default 5)")
    ap.add_argument("--frames", type=int, default=4, help="frames per sequence of the binary (it runs 3 sequences)")
    ap.add_argument("--repeats", type=int, default=5, help="volren frames per round and mode")
    ap.add_argument("--json", help="write the figures to this JSON file")
    a = ap.parse_args(argv)
    print(
        f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} CPUs, load {os.getloadavg()}; "
        f"volren devices {len(__import__('jax').devices())}"
    )
    rows = side_by_side(a.volrend, [c for c in a.cases.split(",") if c], a.rounds, a.frames, a.repeats)
    if a.json:
        Path(a.json).write_text(json.dumps(dict(rows=rows, loadavg_end=os.getloadavg()), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
