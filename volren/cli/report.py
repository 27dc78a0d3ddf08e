"""What ``volren render`` reports once its frames are written: the ``--stats`` JSON and
the one-line summary on stdout."""

from __future__ import annotations

import statistics
from pathlib import Path
from typing import Any

from ..tilework import COUNTERS
from .inputs import _tf_settings
from .job import _RenderJob


def _render_report(
    args,
    job: _RenderJob,
    volume,
    scene,
    frames_stats: list[dict],
    paths: list[Path],
    angles: list[list[float]],
    sequence: bool,
) -> dict[str, Any]:
    """The ``--stats`` JSON of a render (one frame, or a sequence with per-frame stats)."""
    options, adaptive = job.options, job.adaptive
    seconds = [float(s["seconds"]) for s in frames_stats]
    height, width = frames_stats[0]["image"]
    ax, ay = args.angles
    report: dict[str, Any] = {
        "command": "render",
        "input": args.input,
        "volume": {
            "name": volume.name,
            "kind": volume.kind,
            "shape": list(volume.shape),
            "dtype": str(volume.data.dtype),
        },
        "working_shape": list(scene.shape),
        "transfer_function": {"type": type(scene.tf).__name__, **_tf_settings(scene.tf)},
        "spacing": list(volume.spacing),
        "voxel": list(scene.voxel),
        "image": {"width": int(width), "height": int(height)},
        "options": {
            "size": args.size,
            "angles": [ax, ay],
            "frames": args.frames,
            "c_reference": bool(args.c_reference),
            "adaptive": None
            if adaptive is None
            else {"wmax": adaptive.wmax, "threshold": adaptive.threshold, "compare": adaptive.compare},
            "tile": options.tile,
            "step": options.step,
            "cutoff": options.cutoff,
            "octree": options.octree,
            "early_stop": options.early_stop,
            "batch_tiles": options.batch_tiles,
        },
        "prep_seconds": float(scene.prep_seconds),
    }
    if sequence:
        rest = seconds[1:]
        median_rest = statistics.median(rest) if rest else None
        for s, a, p in zip(frames_stats, angles, paths):
            s["angles"] = a
            s["file"] = str(p)
        report.update(
            outputs=sorted({str(p) for p in paths}, key=[str(p) for p in paths].index),
            frames=frames_stats,
            frame_seconds=seconds,
            median_frame_seconds=median_rest,
            compile_seconds=(seconds[0] - median_rest) if median_rest is not None else None,
            totals={k: int(sum(s[k] for s in frames_stats)) for k in COUNTERS},
        )
    else:
        report.update(output=str(job.output), stats=frames_stats[0])
    return report


def _print_summary(report: dict[str, Any], paths: list[Path], sequence: bool) -> None:
    """One line on stdout: what was written, rays, samples and the frame time."""
    width, height = report["image"]["width"], report["image"]["height"]
    if sequence:
        seconds = report["frame_seconds"]
        ms = 1e3 * (report["median_frame_seconds"] or seconds[0])
        rays = report["totals"]["rays_traced"] / len(seconds)
        samples = report["totals"]["samples"] / len(seconds)
        where = f"{paths[0]} ... {paths[-1]}" if paths[0] != paths[-1] else f"to {paths[0]}"
        print(
            f"wrote {len(paths)} frames {where}: {width} x {height}, "
            f"{rays:.0f} rays, {samples:.0f} samples per frame, {ms:.1f} ms per frame "
            f"(median after the first; first {1e3 * seconds[0]:.1f} ms includes compilation)"
        )
    else:
        s = report["stats"]
        print(
            f"wrote {report['output']}: {width} x {height}, {s['rays_traced']} rays traced, "
            f"{s['samples']} samples, {1e3 * float(s['seconds']):.1f} ms per frame "
            f"(first frame: includes compilation)"
        )
