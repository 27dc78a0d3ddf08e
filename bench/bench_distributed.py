"""Rendering throughput of a head sequence in one process against two (volren.distributed).

Each configuration is a fresh run of worker processes (``--worker`` below), all on this
machine, with ``--devices`` XLA CPU devices in all (split evenly over the processes):

* ``1 process``: every frame's tiles over the devices of one process (the baseline);
* ``2 processes, tiles``: each frame's tiles over the devices of both processes;
* ``2 processes, frames``: each process renders every other frame on its own devices.

Every process first renders one frame per process (the kernels compile or load), then
the timed sequence of ``--frames`` rotating views (``volren.rotation_sequence``); frames per
second are timed on process 0 from the first timed frame's start to the last frame
received (every frame is on the host: ``render_sequence`` yields host arrays, so nothing
is left running).  Ratios are against the one-process run of the same round;
``--rounds`` rounds in turn, medians.

    .venv/bin/python bench/bench_distributed.py [--case head] [--frames 10] [--rounds 3] [--devices 2]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

if __name__ == "__main__" and not __package__:  # run as a file (python bench/NAME.py), not -m:
    sys.path[0] = str(Path(__file__).resolve().parents[1])  # import bench and volren from the checkout
from bench.cases import FIRST_VIEW
from bench.hostinfo import cpu_model


def worker(args) -> None:
    from volren import distributed

    if args.processes > 1:
        distributed.initialize(
            f"localhost:{args.port}",
            args.processes,
            args.process_id,
            local_devices=args.devices // args.processes,
            timeout=300,
        )
    else:
        import volren

        volren.use_cpu_devices(args.devices)
    from volren import AdaptiveOptions, prepare, rotation_sequence
    from volren.sequence import render_sequence
    from volren.volume import dataset

    scene = prepare(dataset(args.case))
    adaptive = AdaptiveOptions() if args.adaptive else None
    n = max(1, args.processes)
    warm = rotation_sequence(scene.shape, n, 90, -60, 3.0)
    list(render_sequence(scene, warm, adaptive=adaptive, split=args.split))
    cams = rotation_sequence(scene.shape, args.frames, *FIRST_VIEW, 3.0)
    t0 = time.perf_counter()
    samples = sum(int(f.work.samples.sum()) for f in render_sequence(scene, cams, adaptive=adaptive, split=args.split))
    seconds = time.perf_counter() - t0
    if distributed.is_main():
        print(json.dumps(dict(seconds=seconds, fps=args.frames / seconds, samples=samples)), flush=True)
    distributed.shutdown()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def run(args, processes: int, split: str) -> dict:
    port = free_port()
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    cmd = [
        sys.executable,
        __file__,
        "--worker",
        "--case",
        args.case,
        "--frames",
        str(args.frames),
        "--devices",
        str(args.devices),
        "--processes",
        str(processes),
        "--split",
        split,
        "--port",
        str(port),
    ]
    if args.adaptive:
        cmd.append("--adaptive")
    procs = [
        subprocess.Popen(cmd + ["--process-id", str(i)], env=env, stdout=subprocess.PIPE, text=True)
        for i in range(processes)
    ]
    outs = [p.communicate(timeout=1800)[0] for p in procs]
    if any(p.returncode for p in procs):
        raise SystemExit(f"a worker failed: {[p.returncode for p in procs]}")
    return json.loads(outs[0].strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--case", default="head")
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--devices", type=int, default=2, help="XLA CPU devices in all (split over the processes)")
    ap.add_argument("--adaptive", action="store_true")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--processes", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--process-id", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--split", default="tiles", help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        return worker(args)
    print(
        f"machine: {platform.node()}, {cpu_model()}, {os.cpu_count()} cores; {args.case}, {args.frames} frames"
        f"{' adaptive' if args.adaptive else ''}, {args.devices} CPU devices in all, {args.rounds} rounds"
    )
    kinds = [("1 process", 1, "tiles"), ("2 processes, tiles", 2, "tiles"), ("2 processes, frames", 2, "frames")]
    fps = {k: [] for k, _, _ in kinds}
    ratio = {k: [] for k, _, _ in kinds}
    samples = {}
    for r in range(args.rounds):
        got = {k: run(args, n, split) for k, n, split in kinds}
        for k, g in got.items():
            fps[k].append(g["fps"])
            ratio[k].append(g["fps"] / got["1 process"]["fps"])
            samples.setdefault(k, set()).add(g["samples"])
        print(f"round {r + 1}: " + ", ".join(f"{k} {g['fps']:.2f} fps" for k, g in got.items()), flush=True)
    assert len(set().union(*samples.values())) == 1, f"the runs traced different samples: {samples}"
    print(f"{'configuration':22s} {'frames/s':>9s} {'x 1 process':>12s}")
    for k, _, _ in kinds:
        print(f"{k:22s} {statistics.median(fps[k]):9.2f} {statistics.median(ratio[k]):12.2f}")


if __name__ == "__main__":
    main()
