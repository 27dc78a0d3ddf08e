"""A frame's fixed costs: the empty frame stage by stage, the default mode's box clip, render_adaptive's host.

    .venv/bin/python bench/bench_fixed.py [--case head] [--repeats 21]

On one case (the orthographic first view ``orthographic(shape, 90, -36)``), every figure a
median of round-robin calls (``block_until_ready``), so load from other processes falls on
all variants alike:

1. **The empty frame** (C-reference mode, ``render_frame`` with no pixel to trace): the
   kernel cut after each stage (the block projection; the rays' set-up; the rays
   materialised with their candidate flags; the queue; the pool's loops), then whole.
2. **The default mode's box clip**: :func:`volren.rays.box_samples` (NumPy, float64) against
   :func:`volren.kernels.box.box_samples` (the device, float64) on the frame's devices and on one.
3. **render_adaptive's host part** (both modes): the kernel's outputs computed once and
   returned ready, so the time is the host's (kernel inputs, merge, fill, record).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path
from typing import NamedTuple

if __name__ == "__main__" and not __package__:  # run as a file (python bench/NAME.py), not -m:
    sys.path[0] = str(Path(__file__).resolve().parents[1])  # import bench and volren from the checkout

import jax
import jax.numpy as jnp
import numpy as np

import volren
from bench.hostinfo import cpu_model
from volren import adaptive, camera, kernels, rays
from volren.kernels import layout, march
from volren.kernels import nonadaptive as na
from volren.kernels.types import f32
from volren.rendering import RenderOptions, kernel_inputs
from volren.volume import dataset

volren.use_cpu_devices()


def medians(fns: dict, repeats: int) -> dict:
    """{name: median seconds} of zero-argument calls, timed round-robin after a first call each."""
    for f in fns.values():
        jax.block_until_ready(f())
    ts = {n: [] for n in fns}
    for _ in range(repeats):
        for n, f in fns.items():
            t = time.perf_counter()
            jax.block_until_ready(f())
            ts[n].append(time.perf_counter() - t)
    return {n: float(np.median(v)) for n, v in ts.items()}


STAGES = ("block projection", "ray set-up", "rays materialised", "queue", "pool loops", "whole kernel")


class Cut(NamedTuple):
    """A cut kernel's output: a tiny array that needs every stage before the cut."""

    x: jax.Array


def _cut(stage: str):
    """The nonadaptive kernel's body stopped after ``stage`` (a tiny output that needs it)."""

    def body(scene, view, pixel_mask, *, cfg, part):
        pixel = jnp.asarray(layout.local_layout(cfg.width, cfg.height, cfg.tile, cfg.n_dev))[layout._device(part)]
        fr = march.frustum(scene, view, cfg)
        if stage == "block projection":
            return Cut((fr.kmin[:1] + pixel[0]).astype(jnp.int32))
        start, _, k0, k1, _, _ = march.setup_rays(pixel, view, fr, cfg)
        if stage == "ray set-up":
            return Cut(k0[:1] + k1[-1:] + start[0][:1].astype(jnp.int32))
        rays = march.frame_rays(scene, view, cfg, part)
        if stage == "rays materialised":
            return Cut(rays.k0[:1] + rays.candidate[-1:] + rays.start[0][:1].astype(jnp.int32))
        mask = na._local_mask(jnp.asarray(pixel_mask, bool), rays, cfg)
        q = march.make_queue(rays, view, cfg, view.tile_mask, mask, part)
        if stage == "queue":
            return Cut(q.rays[:1] + q.n + rays.k0[:1])
        m = march.march_constants(scene, view)
        out, iters = march.run_pool(rays, q, m, cfg, jnp.zeros((cfg.n_local, 8), f32), cfg.slots)
        return Cut(out[:1, 0].astype(jnp.int32) + iters)

    return jax.jit(lambda s, v, m, cfg: layout._on_devices(body, (s, v, m), cfg, ("x",)), static_argnames="cfg")


def _ready_kernel(real):
    """``render_adaptive_frame`` that computes once and then returns its (ready) outputs."""
    memo = {}

    def call(*a, **k):
        if "out" not in memo:
            memo["out"] = jax.block_until_ready(real(*a, **k))
        return memo["out"]

    return call


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--case", default="head")
    ap.add_argument("--repeats", type=int, default=21)
    a = ap.parse_args(argv)
    print(
        f"machine: {platform.platform()}; {cpu_model()}; {os.cpu_count()} cores; jax {jax.__version__}; "
        f"{len(jax.devices())} devices; load {os.getloadavg()}"
    )
    vol = dataset(a.case)

    scene = volren.prepare(vol, c_reference=True)
    cam = camera.orthographic(scene.shape, 90, -36)
    k = kernel_inputs(scene, cam, RenderOptions())
    none = np.zeros(k.cfg.npix, bool)
    cuts = {s: _cut(s) for s in STAGES[:-1]}
    fns = {s: (lambda f=f: f(k.scene, k.view, none, k.cfg)) for s, f in cuts.items()}
    fns[STAGES[-1]] = lambda: kernels.render_frame(k.scene, k.view, none, k.cfg)
    res = medians(fns, a.repeats)
    print(f"\n1. the empty frame ({a.case} {cam.width}^2, C-reference mode, {k.cfg.n_dev} devices), cumulative")
    prev = 0.0
    for s in STAGES:
        print(f"  {s:18s} {1e3 * res[s]:6.2f} ms (+{1e3 * (res[s] - prev):5.2f})")
        prev = res[s]

    dscene = volren.prepare(vol)
    dcam = camera.orthographic(dscene.shape, 90, -36)
    devs = jax.devices()
    fns = {"host (NumPy)": lambda: rays.box_samples(dcam)}
    try:
        from volren.kernels import box

        fns.update(
            {
                f"device, {len(devs)} devices": lambda: box.box_samples(dcam, devs),
                "device, one device": lambda: box.box_samples(dcam, devs[:1]),
            }
        )
    except ImportError:  # (a tree before the clip moved to the device: its host figure alone)
        pass
    res = medians(fns, a.repeats)
    print(f"\n2. the default mode's box clip ({a.case} {dcam.width}^2)")
    for n, t in res.items():
        print(f"  {n:22s} {1e3 * t:6.2f} ms")

    print("\n3. render_adaptive's host part (wmax 4, threshold 16; the kernel's outputs ready)")
    kernels.render_adaptive_frame = _ready_kernel(kernels.render_adaptive_frame)
    for sc, c, cmp in ((scene, cam, ">="), (dscene, dcam, ">")):
        opts = adaptive.AdaptiveOptions(compare=cmp)
        t = medians(
            {"host": lambda sc=sc, c=c, opts=opts: adaptive.render_adaptive(sc, c, adaptive=opts).rgba}, a.repeats
        )["host"]
        print(f"  {sc.rules.name:12s} mode {1e3 * t:6.2f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
