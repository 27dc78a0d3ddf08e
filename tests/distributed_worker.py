"""One process of a run over several (tests/test_distributed.py starts two): joins the run,
renders head-scaleddown4 nonadaptive, adaptive and as 3-frame sequences (tiles and frames
split), and writes each frame's image and work record to OUT (or, with OUT "-", nothing).

    python tests/distributed_worker.py PORT NUM_PROCESSES PROCESS_ID OUT
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np


def frames(scene):
    """(name, frame) of every render the test compares, in one fixed order."""
    from volren import AdaptiveOptions, orthographic, reference_sequence, render, render_adaptive, render_sequence

    cam = orthographic(scene.shape, 90, -36)
    yield "full", render(scene, cam)
    yield "adaptive", render_adaptive(scene, cam, adaptive=AdaptiveOptions())
    cams = reference_sequence(scene.shape, 1)
    for i, f in enumerate(render_sequence(scene, cams)):
        yield f"seq{i}", f
    for i, f in enumerate(render_sequence(scene, cams, adaptive=AdaptiveOptions(), split="frames")):
        yield f"split{i}", f


def save(out: Path, name: str, frame) -> None:
    np.save(out / f"{name}-rgba.npy", frame.rgba)
    np.save(out / f"{name}-counters.npy", np.asarray(frame.counters))
    (frame.trace if frame.trace is not None else frame.work).save(out / f"{name}-work.npz")


def main(port: str, n: str, pid: str, out: str) -> int:
    from volren import distributed

    distributed.initialize(f"localhost:{port}", int(n), int(pid), local_devices=1, timeout=120)
    from volren import prepare
    from volren.volume import dataset

    scene = prepare(dataset("head-scaleddown4"))
    for name, frame in frames(scene):
        if out != "-":
            save(Path(out), name, frame)
    distributed.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
