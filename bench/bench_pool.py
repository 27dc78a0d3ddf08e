"""Where the kernel's time goes: the ray pool's cost per iteration, the adaptive levels, the devices.

    .venv/bin/python bench/bench_pool.py [--case head] [--slots 256,512,1024,2048,4096] [--repeats 7]

On the C reference's geometry of one case (``prepare(volume, c_reference=True)``, the
orthographic first frame ``orthographic(shape, 90, -36)``), kernel calls only
(``render_frame`` / ``render_adaptive_frame`` + ``block_until_ready``, no host work):

1. **Pool size.**  For each number of slots per device: the frame, the same frame with no pixel
   to trace (its set-up and outputs alone), the loop iterations, and the loop's cost per
   iteration ``(frame - empty) / iterations``.  A cost per iteration that grows in proportion to
   the slots says the loop is bound by its per-slot work, not by a fixed cost per XLA operation.
2. **The adaptive queue** (wmax 4, the C reference's rule, render_adaptive's pool): the frame at
   threshold 16; with no region split (the first level alone); with every region split (every
   pixel traced); the same frame's rays traced in one pass with no dependencies (the floor of
   this pool); ``render_adaptive`` as a whole (its host part apart); each against the
   nonadaptive frame in the same run, with rays traced, samples, iterations and rounds.
3. **Devices** (2 or more): each device's tiles alone (the others masked out) against all tiles.

Variants are timed round-robin (one call each per round, the minimum over rounds), so load from
other processes falls on all of them alike; compilation (first calls) is reported apart.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import sys
import time
from pathlib import Path

if __name__ == "__main__" and not __package__:  # run as a file (python bench/NAME.py), not -m:
    sys.path[0] = str(Path(__file__).resolve().parents[1])  # import bench and volren from the checkout

import jax
import numpy as np

import volren
from bench.hostinfo import cpu_model
from volren import camera, kernels
from volren.kernels.types import SAMPLES
from volren.rendering import RenderOptions, kernel_inputs
from volren.volume import dataset

volren.use_cpu_devices()


def round_robin(fns: dict, repeats: int) -> dict:
    """{name: (first-call seconds, min steady seconds, last output)} of zero-argument calls."""
    first, out = {}, {}
    for n, f in fns.items():
        t = time.perf_counter()
        out[n] = jax.block_until_ready(f())
        first[n] = time.perf_counter() - t
    best = {n: [] for n in fns}
    for _ in range(repeats):
        for n, f in fns.items():
            t = time.perf_counter()
            out[n] = jax.block_until_ready(f())
            best[n].append(time.perf_counter() - t)
    return {n: (first[n], min(best[n]), out[n]) for n in fns}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--case", default="head")
    ap.add_argument("--slots", default="256,512,1024,2048,4096")
    ap.add_argument("--repeats", type=int, default=7)
    a = ap.parse_args(argv)
    print(
        f"machine: {platform.platform()}; {cpu_model()}; {os.cpu_count()} cores; jax {jax.__version__}; "
        f"{len(jax.devices())} devices; load {os.getloadavg()}"
    )
    scene = volren.prepare(dataset(a.case), c_reference=True)
    cam = camera.orthographic(scene.shape, 90, -36)
    k = kernel_inputs(scene, cam, RenderOptions())
    all_px, no_px = np.ones(k.cfg.npix, bool), np.zeros(k.cfg.npix, bool)

    def frame(cfg, mask):
        return lambda: kernels.render_frame(k.scene, k.view, mask, cfg)

    iters = lambda out: int(np.max(np.asarray(out.iterations)))  # noqa: E731
    print(f"\n1. pool size ({a.case} {cam.width}^2, {k.cfg.n_dev} devices; slots per device)")
    fns = {}
    for s in (int(x) for x in a.slots.split(",")):
        cfg = dataclasses.replace(k.cfg, slots=s)
        fns[(s, "full")], fns[(s, "empty")] = frame(cfg, all_px), frame(cfg, no_px)
    res = round_robin(fns, a.repeats)
    for s in sorted({s for s, _ in fns}):
        (c0, full, out), (_, empty, _) = res[(s, "full")], res[(s, "empty")]
        it = iters(out)
        print(
            f"  {s:5d} slots: frame {1e3 * full:6.1f} ms, empty {1e3 * empty:5.1f} ms, {it:5d} iterations, "
            f"{1e6 * (full - empty) / it:6.1f} us an iteration ({1e9 * (full - empty) / it / s:5.1f} ns a slot); "
            f"first call {c0:.1f} s"
        )

    from volren import adaptive as ad

    acfg = ad.adaptive_config(k.cfg, 4)
    print(
        f"\n2. the adaptive queue (wmax 4, {acfg.slots} slots a device at packets of {acfg.packet}) against the "
        f"nonadaptive frame"
    )
    rules = {"threshold 16": 16.0, "no split": 1e9, "all split": 0.0}
    fns = {"nonadaptive": frame(k.cfg, all_px)}
    for n, thr in rules.items():
        rule = kernels.SplitRule(np.float32(thr), np.bool_(True), np.bool_(True))
        fns[n] = lambda rule=rule: kernels.render_adaptive_frame(k.scene, k.view, rule, acfg)
    # the floor of any design on this pool: the adaptive frame's own rays in one pass, no
    # dependencies (render_frame with the traced pixels as its mask: every pixel set up)
    traced = ad.render_adaptive(scene, cam, adaptive=ad.AdaptiveOptions(compare=">=")).trace.traced.reshape(-1)
    fns["its rays, one pass"] = frame(k.cfg, traced)
    opts = ad.AdaptiveOptions(compare=">=")
    fns["render_adaptive"] = lambda: ad.render_adaptive(scene, cam, adaptive=opts)
    res = round_robin(fns, a.repeats)
    base = res["nonadaptive"][1]
    for n, (_, t, out) in res.items():
        if n == "render_adaptive":
            host = t - res["threshold 16"][1]
            print(
                f"  {n:18s} {1e3 * t:6.1f} ms ({t / base:4.2f}): the kernel and {1e3 * host:4.1f} ms on the host "
                f"(merge, fill, record)"
            )
            continue
        ns = int(np.asarray(out.counters)[:, SAMPLES].sum())
        # (render_frame's "traced" is the rays that can meet an occupied block; the frame
        # traces every pixel, as the C reference does)
        rays = k.cfg.npix if n == "nonadaptive" else int(np.asarray(out.traced).sum())
        its = np.asarray(out.iterations).reshape(-1).tolist()
        rounds = np.asarray(out.rounds).reshape(-1).tolist() if hasattr(out, "rounds") else "-"
        print(
            f"  {n:18s} {1e3 * t:6.1f} ms ({t / base:4.2f} of nonadaptive), {rays:7d} pixels traced, "
            f"{ns:7d} samples (halo rays twice), iterations {its}, rounds {rounds}"
        )

    if k.cfg.n_dev > 1:
        print("\n3. devices: each one's tiles alone against all tiles")
        yy, xx = np.divmod(np.arange(k.cfg.npix), cam.width)
        tile = (yy // k.cfg.tile) * -(-cam.width // k.cfg.tile) + xx // k.cfg.tile
        fns = {"all tiles": frame(k.cfg, all_px)}
        for d in range(k.cfg.n_dev):
            fns[f"device {d}'s tiles"] = frame(k.cfg, tile % k.cfg.n_dev == d)
        res = round_robin(fns, a.repeats)
        for n, (_, t, out) in res.items():
            ns = int(np.asarray(out.counters)[:, SAMPLES].sum())
            print(f"  {n:16s} {1e3 * t:6.1f} ms, {iters(out):4d} iterations, {ns:7d} samples")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
