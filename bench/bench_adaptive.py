"""Adaptive image sampling: time against error over thresholds and region sizes.

For each case (the head 256 x 256 x 226 at 423 x 423 in the C reference's geometry, and
the 1UBI density map), renders the nonadaptive frame and, in the same run, adaptive frames
for thresholds {0, 4, 8, 16, 32, 64} and wmax {2, 4, 8}; reports per-frame time (first
call, with compilation, apart from the steady-state median), rays traced, samples, and the
error against the nonadaptive image (mean and 99th-percentile CIEDE2000).  The C reference
renders the adaptive head frame in about 30 ms on 1 thread and 18 ms on 2 (docs/c-reference.md, Times).

    .venv/bin/python bench/bench_adaptive.py [--cases head,1ubi] [--repeats 5] [--json OUT]
                                             [--plot OUT.png]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import jax
from tqdm import tqdm

import volren
from volren import RenderOptions, camera, prepare, render
from volren import adaptive as ad
from volren.images import error_stats
from volren.volume import dataset

if __name__ == "__main__" and not __package__:  # run as a file (python bench/NAME.py), not -m:
    sys.path[0] = str(Path(__file__).resolve().parents[1])  # import bench and volren from the checkout
from bench.cases import FIRST_VIEW
from bench.hostinfo import cpu_model

volren.use_cpu_devices()

THRESHOLDS = (0, 4, 8, 16, 32, 64)
WMAX = (2, 4, 8)
C_ADAPTIVE_MS = {"head": (30.0, 18.0)}  # the C reference, 1 / 2 threads, this machine class


def machine() -> str:
    cpu = cpu_model()
    return (
        f"{platform.platform()}; {cpu}; {os.cpu_count()} cores; jax {jax.__version__} "
        f"{[str(d) for d in jax.devices()]}; XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}"
    )


def timed(fn, repeats):
    t = time.perf_counter()
    out = fn()
    first = time.perf_counter() - t
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return out, first, statistics.median(times), min(times)


def run_case(name, repeats, progress):
    c_ref = name != "1ubi"  # the C reference's rules for the CT head, the paper's for the map
    scene = prepare(dataset(name), c_reference=c_ref)
    cam = camera.orthographic(scene.shape, *FIRST_VIEW)
    opts = RenderOptions()
    full, first, med, best = timed(lambda: render(scene, cam, opts), repeats)
    rows = [
        dict(
            case=name,
            mode="nonadaptive",
            wmax=None,
            threshold=None,
            first_s=first,
            median_s=med,
            min_s=best,
            rays_traced=full.work.totals()["rays_traced"],
            samples=full.work.totals()["samples"],
            de_mean=0.0,
            de_p99=0.0,
        )
    ]
    for wmax in WMAX:
        for thr in THRESHOLDS:
            a = ad.AdaptiveOptions(wmax=wmax, threshold=thr, compare=">=" if c_ref else ">")
            f, first, med, best = timed(lambda a=a: ad.render_adaptive(scene, cam, opts, a), repeats)
            e = error_stats(f.rgba[..., :3], full.rgba[..., :3])
            t = f.work.totals()
            rows.append(
                dict(
                    case=name,
                    mode="adaptive",
                    wmax=wmax,
                    threshold=thr,
                    first_s=first,
                    median_s=med,
                    min_s=best,
                    rays_traced=t["rays_traced"],
                    samples=t["samples"],
                    de_mean=e["ciede2000_mean"],
                    de_p99=e["ciede2000_p99"],
                    level_s=[round(x, 4) for x in f.trace.level_seconds],
                )
            )
            progress.update()
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", default="head,1ubi")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json")
    ap.add_argument("--plot")
    args = ap.parse_args(argv)
    print(machine())
    cases = args.cases.split(",")
    rows = []
    with tqdm(total=len(cases) * len(WMAX) * len(THRESHOLDS), desc="adaptive", unit="config") as bar:
        for name in cases:
            rows += run_case(name, args.repeats, bar)
    hdr = (
        f"{'case':8s} {'mode':11s} {'wmax':>4s} {'thr':>4s} {'ms':>8s} {'first ms':>9s} {'rays':>7s} "
        f"{'samples':>8s} {'dE mean':>8s} {'dE p99':>7s} {'vs full':>8s}"
    )
    print(hdr)
    full_ms = {}
    for r in rows:
        if r["mode"] == "nonadaptive":
            full_ms[r["case"]] = r["median_s"]
        ratio = r["median_s"] / full_ms[r["case"]]
        print(
            f"{r['case']:8s} {r['mode']:11s} {r['wmax'] or '':>4} "
            f"{'' if r['threshold'] is None else r['threshold']:>4} "
            f"{1e3 * r['median_s']:8.1f} {1e3 * r['first_s']:9.1f} {r['rays_traced']:7d} {r['samples']:8d} "
            f"{r['de_mean']:8.3f} {r['de_p99']:7.2f} {ratio:8.2f}"
        )
    for name, (c1, c2) in C_ADAPTIVE_MS.items():
        pick = [r for r in rows if r["case"] == name and r["wmax"] == 4 and r["threshold"] == 16]
        if pick:
            ms = 1e3 * pick[0]["median_s"]
            print(
                f"{name} adaptive (wmax 4, >= 16): {ms:.1f} ms; C reference {c1:.0f} ms (1 thread) / "
                f"{c2:.0f} ms (2 threads): ratio {ms / c1:.2f} / {ms / c2:.2f}"
            )
    if args.json:
        tmp = args.json + ".tmp"
        with open(tmp, "w") as fh:
            json.dump(dict(machine=machine(), rows=rows), fh, indent=1)
        os.replace(tmp, args.json)
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, len(cases), figsize=(6 * len(cases), 4.5), squeeze=False)
        for ax, name in zip(axes[0], cases):
            for wmax, mk in zip(WMAX, "os^"):
                pts = [r for r in rows if r["case"] == name and r["wmax"] == wmax]
                ax.plot(
                    [1e3 * r["median_s"] for r in pts],
                    [max(r["de_mean"], 1e-4) for r in pts],
                    mk + "-",
                    label=f"wmax {wmax}",
                )
                for r in pts:
                    ax.annotate(str(r["threshold"]), (1e3 * r["median_s"], max(r["de_mean"], 1e-4)), fontsize=7)
            ax.axvline(1e3 * full_ms[name], color="k", ls=":", label="nonadaptive")
            ax.set_yscale("log")
            ax.set_xlabel("ms per frame (steady state)")
            ax.set_ylabel("mean CIEDE2000 vs nonadaptive")
            ax.set_title(name)
            ax.legend(fontsize=8)
        fig.tight_layout()
        tmp = args.plot + ".tmp.png"
        fig.savefig(tmp, dpi=120)
        os.replace(tmp, args.plot)


if __name__ == "__main__":
    main()
