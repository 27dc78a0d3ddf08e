"""Benchmark of the volren renderer against its dense baseline, its own ablations and the C reference.

    .venv/bin/python bench/bench_render.py [--cases head-scaleddown2,headsmall,head] [--repeats N]
        [--json OUT.json] [--plot OUT.png] [--profile [--profile-variant V] [--profile-calls K]]
        [--batch-sweep 8,16,32,64] [--cpus 0] [--wait-quiet S] [--no-ref-cache]

Every case uses the C reference's geometry (docs/c-reference.md): ``prepare(volume, c_reference=True)``,
the orthographic first frame ``orthographic(shape, 90, -36)``, 1-voxel steps, 8 x 8 tiles.  Per case:

1. Five variants, all in the same process and on the same prepared scene: ``optimized`` (octree
   leaps, early ray termination, tile skipping), the ablations ``no-octree``, ``no-early-stop`` and
   ``no-tile-skip`` (one optimization off each), and the ``dense`` baseline (all three off).  For each:
   the first call and the compiles it caused (counted with ``jax.monitoring``), the steady-state frame
   time (median and min of ``--repeats`` calls of ``volren.render``, which returns host arrays, so it
   has synchronised; the variants are timed round-robin, one call each per round, so that load from
   other processes falls on all of them alike), the kernel-only time (``volren.rendering.launch``: the frame's
   ``render_frame`` calls, one per device,
   ``jax.block_until_ready``), the host overhead (frame - kernel), rays/s and samples/s, the counters,
   and the error against the float64 reference (``volren.reference.render_reference``) at step 1 and
   at step 0.5 (the discretisation error of 1-voxel steps) as mean / p99 CIEDE2000.
2. The C reference's counts and times (docs/c-reference.md, Counts and Times) next to ours.
3. A 5-frame rotation: compiles per frame after ``jax.clear_caches()`` (frame 1 compiles, 2..5 must not).
4. ``--batch-sweep``: the optimized kernel's time for several ray-pool sizes.
5. ``--profile``: a perfetto trace of a few steady-state kernel calls of the head case (or of the last
   case), aggregated by XLA operation (sum of ``dur`` of complete events), top 20, each operation
   named with what it computes (from the compiled HLO's metadata).

The float64 references are cached as ``.npy`` under ``bench/out/`` (git-ignored), keyed by a hash of
the prepared scene, the camera and the source of the modules that define the reference.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import datetime
import gc
import glob
import gzip
import hashlib
import json
import os
import platform
import re
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if __name__ == "__main__" and not __package__:  # run as a file (python bench/NAME.py), not -m:
    sys.path[0] = str(Path(__file__).resolve().parents[1])  # import bench and volren from the checkout


def _pin_cpus(argv):
    """``--cpus 0`` / ``--cpus 0,1``: restrict the process to those CPUs before jax starts its
    thread pools (XLA sizes them from the affinity mask), e.g. to compare with the C
    reference on 1 thread."""
    for n, a in enumerate(argv):
        if a.startswith("--cpus="):
            spec = a.split("=", 1)[1]
        else:
            spec = argv[n + 1] if a == "--cpus" and n + 1 < len(argv) else None
        if spec:
            os.sched_setaffinity(0, {int(c) for c in spec.split(",")})


_pin_cpus(sys.argv[1:])

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from jax import monitoring  # noqa: E402
from tqdm import tqdm  # noqa: E402

import volren  # noqa: E402

volren.use_cpu_devices()
from bench.cases import C_REFERENCE, FIRST_VIEW  # noqa: E402
from bench.cases import C_REFERENCE_CASES as CASES  # noqa: E402
from bench.hostinfo import cpu_model  # noqa: E402
from volren import (  # noqa: E402
    RenderOptions,
    kernels,
    prepare,
    render,
)
from volren.camera import orthographic, rotation_sequence  # noqa: E402
from volren.images import error_stats  # noqa: E402
from volren.reference import render_reference  # noqa: E402
from volren.rendering import kernel_inputs, launch  # noqa: E402

OUT_DIR = Path(__file__).resolve().parent / "out"

VARIANTS = {  # name -> RenderOptions overrides (tile 8, step 1, cutoff 0.95 everywhere)
    "optimized": dict(),
    "no-octree": dict(octree=False),
    "no-early-stop": dict(early_stop=False),
    "no-tile-skip": dict(skip_tiles=False),
    "dense": dict(octree=False, early_stop=False, skip_tiles=False),
}
COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
)
BACKEND_COMPILE = COMPILE_EVENTS[2]


# ------------------------------------------------------------------------------------- compiles


class CompileLog:
    """Counts XLA compilations (and their trace / lower / compile seconds) via jax.monitoring."""

    def __init__(self):
        self.events = []  # (event, seconds, fun_name)
        monitoring.register_event_duration_secs_listener(self._listen)

    def _listen(self, event, duration, **kw):
        if event in COMPILE_EVENTS:
            self.events.append((event, float(duration), str(kw.get("fun_name", "?"))))

    def mark(self) -> int:
        return len(self.events)

    def since(self, mark: int) -> dict:
        ev = self.events[mark:]
        comp = [e for e in ev if e[0] == BACKEND_COMPILE]
        return dict(
            compiles=len(comp),
            functions=sorted({e[2] for e in comp}),
            compile_pipeline_s=sum(e[1] for e in ev),
            backend_compile_s=sum(e[1] for e in comp),
        )


# ------------------------------------------------------------------------------------- machine


def machine_info() -> dict:
    cpu = cpu_model("?")
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    quota = None
    with contextlib.suppress(OSError):
        quota = Path("/sys/fs/cgroup/cpu.max").read_text().strip()
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    return dict(
        date=datetime.datetime.now().isoformat(timespec="seconds"),
        platform=platform.platform(),
        python=platform.python_version(),
        cpu=cpu,
        cores=os.cpu_count(),
        cores_usable=usable,
        cgroup_cpu_max=quota,
        loadavg=list(load) if load else None,
        jax=jax.__version__,
        jaxlib=getattr(jax.lib, "__version__", None) or _jaxlib_version(),
        backend=jax.default_backend(),
        devices=[str(d) for d in jax.devices()],
        XLA_FLAGS=os.environ.get("XLA_FLAGS", ""),
        x64=bool(jax.config.jax_enable_x64),
        numpy=np.__version__,
        volren_sources=_sources_hash(),
    )


def _sources_hash() -> str:
    """Hash of volren/*.py: which version of the renderer these figures belong to."""
    h = hashlib.blake2b(digest_size=8)
    for f in sorted((ROOT / "volren").glob("*.py")):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def _jaxlib_version():
    try:
        import jaxlib

        return jaxlib.__version__
    except Exception:
        return None


def print_machine(m: dict):
    print("machine")
    print(f"  date        {m['date']}")
    print(f"  platform    {m['platform']}  (Python {m['python']}, numpy {m['numpy']})")
    print(
        f"  cpu         {m['cpu']}  cores {m['cores']} (usable {m['cores_usable']}, "
        f"cgroup cpu.max {m['cgroup_cpu_max']})"
    )
    print(f"  load        {m['loadavg']}  (other processes share these cores: timings move with it)")
    print(
        f"  jax         {m['jax']} (jaxlib {m['jaxlib']}), backend {m['backend']}, devices {m['devices']}, "
        f"x64 {m['x64']}"
    )
    print(f"  XLA_FLAGS   {m['XLA_FLAGS'] or '(unset)'}")
    print(f"  volren      sources {m['volren_sources']} (hash of volren/*.py)")


# ------------------------------------------------------------------------------------- references


def _ref_key(scene, camera, step: float) -> str:
    h = hashlib.blake2b(digest_size=10)
    cl = scene.classified
    for a in (cl.opacity, cl.normal_code, cl.colour_index, cl.colour_lut):
        a = np.ascontiguousarray(np.asarray(a))
        h.update(str((a.shape, a.dtype.str)).encode())
        h.update(a.tobytes())
    h.update(np.asarray(camera.matrix, np.float64).tobytes())
    h.update(repr((camera.width, camera.height, camera.depth, float(step), scene.rules.c_reference)).encode())
    for mod in ("reference", "shading", "camera", "frame", "scene", "classify"):
        h.update((ROOT / "volren" / f"{mod}.py").read_bytes())
    return h.hexdigest()


def reference_image(case: str, scene, camera, step: float, use_cache: bool) -> tuple[np.ndarray, float, bool]:
    """float64 (h, w, 4) reference at ``step``; returns (image, seconds, from_cache)."""
    path = OUT_DIR / f"ref_{case}_step{step:g}_{_ref_key(scene, camera, step)}.npy"
    if use_cache and path.is_file():
        return np.load(path), 0.0, True
    t = time.perf_counter()
    img = render_reference(scene, camera, step=step)
    sec = time.perf_counter() - t
    if use_cache:
        OUT_DIR.mkdir(parents=True, exist_ok=True)
        for old in OUT_DIR.glob(f"ref_{case}_step{step:g}_*.npy"):
            old.unlink()
        np.save(path, img)
    return img, sec, False


# ------------------------------------------------------------------------------------- timing


def _system_busy_s() -> float | None:
    """CPU seconds spent busy by the whole machine since boot (all cores, /proc/stat)."""
    try:
        f = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    except (OSError, ValueError):
        return None
    idle = f[3] + (f[4] if len(f) > 4 else 0)
    return (sum(f[:8]) - idle) / os.sysconf("SC_CLK_TCK")


class Meter:
    """Accumulates, over the calls it times, wall seconds, this process's CPU seconds and the CPU
    seconds the rest of the machine spent meanwhile (contention)."""

    def __init__(self):
        self.wall = self.own = self.others = 0.0

    def time(self, fn) -> float:
        b0, c0, w0 = _system_busy_s(), time.process_time(), time.perf_counter()
        fn()
        w = time.perf_counter() - w0
        own = time.process_time() - c0
        b1 = _system_busy_s()
        self.wall += w
        self.own += own
        if b0 is not None:
            self.others += max((b1 - b0) - own, 0.0)
        return w

    @property
    def cpu_per_wall(self) -> float:
        return self.own / self.wall if self.wall else float("nan")

    @property
    def others_cores(self) -> float:
        """Cores' worth of CPU other processes used while we timed (near 0: undisturbed)."""
        return self.others / self.wall if self.wall else float("nan")


def _times(fns, n: int) -> tuple[list[list[float]], float, float]:
    """Call each of ``fns`` in turn, ``n`` rounds; wall times per function, CPU/wall, others' cores."""
    gc.collect()
    m = Meter()
    ts = [[m.time(f) for f in fns] for _ in range(n)]
    return [list(x) for x in zip(*ts)], m.cpu_per_wall, m.others_cores


QUIET = dict(max_wait_s=0.0, threshold=0.25)


def wait_quiet() -> float:
    """With --wait-quiet S: wait (at most S seconds in all, over the whole run) until other
    processes use under 0.25 cores (sampled over 0.5 s while this process is idle)."""
    t0 = time.perf_counter()
    while QUIET["max_wait_s"] > 0:
        b0 = _system_busy_s()
        time.sleep(0.2)
        b1 = _system_busy_s()
        QUIET["max_wait_s"] -= 0.2
        if b0 is None or (b1 - b0) / 0.2 < QUIET["threshold"]:
            break
    return time.perf_counter() - t0


def first_call(scene, camera, name: str, overrides: dict, log: CompileLog) -> dict:
    """The variant's first render: compiles unless its shapes ran before."""
    opts = RenderOptions(tile=8, step=1.0, **overrides)
    mark = log.mark()
    t = time.perf_counter()
    frame = render(scene, camera, opts)
    first = time.perf_counter() - t
    comp = log.since(mark)
    return dict(
        variant=name,
        options=dict(overrides),
        opts=opts,
        frame=frame,
        first_call_s=first,
        compiles=comp["compiles"],
        compiled=comp["functions"],
        xla_compile_s=comp["backend_compile_s"],
        compile_pipeline_s=comp["compile_pipeline_s"],
        frame_ts=[],
        kernel_ts=[],
        inputs_ts=[],
        meter=Meter(),
    )


def time_variants(scene, camera, runs: list[dict], repeats: int, log: CompileLog):
    """Steady state: ``repeats`` rounds; each round times every variant once (frame, kernel, inputs),
    so that load from other processes falls on all variants alike."""
    mark = log.mark()
    gc.collect()
    for _ in range(repeats):
        wait_quiet()
        for r in runs:
            m, opts = r["meter"], r["opts"]
            r["frame_ts"].append(m.time(lambda opts=opts: render(scene, camera, opts)))
            # the frame's kernel calls, one per device, as volren.render dispatches them
            r["kernel_ts"].append(m.time(lambda opts=opts: jax.block_until_ready(launch(scene, camera, opts)[0])))
            r["inputs_ts"].append(m.time(lambda opts=opts: kernel_inputs(scene, camera, opts)))
    steady_compiles = log.since(mark)["compiles"]
    out = []
    for r in runs:
        frame, fts, kts = r["frame"], r["frame_ts"], r["kernel_ts"]
        med, kmed = statistics.median(fts), statistics.median(kts)
        st = frame.stats
        slots = st.get("slots", r["opts"].slots)
        slot_its = max(st["kernel_iterations"] * slots, 1)
        out.append(
            dict(
                variant=r["variant"],
                options=r["options"],
                frame=frame,
                first_call_s=r["first_call_s"],
                compile_s=max(r["first_call_s"] - med, 0.0),
                compiles=r["compiles"],
                compiled=r["compiled"],
                xla_compile_s=r["xla_compile_s"],
                compile_pipeline_s=r["compile_pipeline_s"],
                steady_compiles=steady_compiles,
                frame_ms_median=med * 1e3,
                frame_ms_min=min(fts) * 1e3,
                frame_ms_all=[x * 1e3 for x in fts],
                kernel_ms_median=kmed * 1e3,
                kernel_ms_min=min(kts) * 1e3,
                kernel_ms_all=[x * 1e3 for x in kts],
                # host overhead: median over rounds of (frame - kernel), both timed in the same round
                host_ms=statistics.median(f - k for f, k in zip(fts, kts)) * 1e3,
                inputs_ms=statistics.median(r["inputs_ts"]) * 1e3,
                cpu_per_wall=r["meter"].cpu_per_wall,
                others_cores=r["meter"].others_cores,
                us_per_iteration=kmed * 1e6 / max(st["kernel_iterations"], 1),
                ns_per_slot_iteration=kmed * 1e9 / slot_its,
                sample_slot_use=st["samples"] / slot_its,
                slots=slots,
                rays_per_s=st["rays_cast"] / med,
                samples_per_s=st["samples"] / med,
                stats={k: v for k, v in st.items() if k != "seconds"},
            )
        )
    return out


def bench_case(case: str, repeats: int, log: CompileLog, use_cache: bool, pbar, batch_sweep=()) -> dict:
    t = time.perf_counter()
    vol = volren.dataset(case)
    load_s = time.perf_counter() - t
    scene = prepare(vol, c_reference=True)
    camera = orthographic(scene.shape, *FIRST_VIEW)
    res = dict(
        case=case,
        volume=list(vol.shape),
        working=list(scene.shape),
        image=[camera.height, camera.width],
        load_s=load_s,
        prep_s=scene.prep_seconds,
        variants=[],
    )

    runs = []
    for name, over in VARIANTS.items():
        pbar.set_postfix_str(f"{case}: first call, {name}")
        wait_quiet()
        runs.append(first_call(scene, camera, name, over, log))
    pbar.set_postfix_str(f"{case}: {repeats} rounds of all variants")
    res["variants"] = time_variants(scene, camera, runs, repeats, log)

    pbar.set_postfix_str(f"{case}: float64 reference")
    ref1, s1, c1 = reference_image(case, scene, camera, 1.0, use_cache)
    ref05, s05, c05 = reference_image(case, scene, camera, 0.5, use_cache)
    res["reference"] = dict(
        step1_s=s1,
        step1_cached=c1,
        step05_s=s05,
        step05_cached=c05,
        step1_vs_step05=error_stats(ref1, ref05),
        # an ideal 8-bit output (the C reference writes 8-bit pixels)
        ideal8_vs_step1=error_stats(np.floor(ref1 * 255 + 0.5) / 255, ref1),
    )
    dense = next(v for v in res["variants"] if v["variant"] == "dense")
    for v in res["variants"]:
        rgba = v.pop("frame").rgba
        v["error_step1"] = error_stats(rgba, ref1)
        v["error_step05"] = error_stats(rgba, ref05)
        v["speedup_vs_dense"] = dense["frame_ms_median"] / v["frame_ms_median"]
        v["kernel_speedup_vs_dense"] = dense["kernel_ms_median"] / v["kernel_ms_median"]

    c = C_REFERENCE.get(case)
    if c:
        opt = res["variants"][0]
        res["c_reference"] = dict(
            c,
            ratio_1t=opt["frame_ms_median"] / c["ms_1t"],
            ratio_2t=opt["frame_ms_median"] / c["ms_2t"],
            kernel_ratio_2t=opt["kernel_ms_median"] / c["ms_2t"],
            rays_ours=opt["stats"]["rays_cast"],
            samples_ours=opt["stats"]["samples"],
            samples_rel=opt["stats"]["samples"] / c["samples"] - 1,
            samples_within_1pct=abs(opt["stats"]["samples"] / c["samples"] - 1) <= 0.01,
            rays_equal=opt["stats"]["rays_cast"] == c["rays"],
            image_equal=camera.width == c["image"],
        )

    if batch_sweep:
        pbar.set_postfix_str(f"{case}: batch sweep")
        res["batch_sweep"] = sweep_batch(scene, camera, batch_sweep, repeats, log)

    pbar.set_postfix_str(f"{case}: 5-frame rotation")
    res["sequence"] = sequence_check(scene, log)
    return res


def sweep_batch(scene, camera, batch_tiles: list[int], repeats: int, log: CompileLog) -> list[dict]:
    """Kernel time of the optimized render for several ray-pool sizes (each size compiles once)."""
    rows = []
    for bt in batch_tiles:
        opts = RenderOptions(batch_tiles=bt)
        k = kernel_inputs(scene, camera, opts)
        call = lambda k=k: kernels.render_frame(k.scene, k.view, k.pixel_mask, k.cfg)  # noqa: E731
        mark = log.mark()
        out = jax.device_get(call())
        comp = log.since(mark)
        (ts,), _, others = _times([lambda call=call: jax.block_until_ready(call())], repeats)
        iters, slots = int(out.iterations), int(k.cfg.slots * k.cfg.n_dev)
        med = statistics.median(ts)
        rows.append(
            dict(
                batch_tiles=bt,
                slots=slots,
                iterations=iters,
                compiles=comp["compiles"],
                kernel_ms_median=med * 1e3,
                kernel_ms_min=min(ts) * 1e3,
                ns_per_slot_iteration=med * 1e9 / max(iters * slots, 1),
                others_cores=others,
            )
        )
    return rows


def sequence_check(scene, log: CompileLog, frames: int = 5) -> dict:
    """Render a 3-deg/frame rotation after clearing JAX's caches: compiles per frame."""
    jax.clear_caches()
    cams = rotation_sequence(scene.shape, frames, axis="y")
    per, times, sums = [], [], []
    for cam in cams:
        m = log.mark()
        t = time.perf_counter()
        f = render(scene, cam, RenderOptions())
        times.append((time.perf_counter() - t) * 1e3)
        per.append(log.since(m)["compiles"])
        sums.append(float(f.rgba[..., 0].sum()))
    return dict(
        frames=frames,
        compiles_per_frame=per,
        frame_ms=times,
        recompiled_after_first=any(x > 0 for x in per[1:]),
        distinct_images=len(set(np.round(sums, 3))) == frames,
    )


# ------------------------------------------------------------------------------------- profile


def _hlo_index(hlo: str) -> dict:
    """Instruction name -> (opcode, shape, op_name metadata, opcode counts of its fused computation)."""
    comps, cur, body = {}, None, []
    for line in hlo.splitlines():
        m = re.match(r"^(?:ENTRY )?%(\S+) \(.*\{\s*$", line)
        if m:
            cur, body = m.group(1), []
            continue
        if cur is not None:
            if line.startswith("}"):
                comps[cur] = body
                cur = None
            else:
                body.append(line)
    inst = {}
    for lines in comps.values():
        for line in lines:
            m = re.match(r"^\s*(?:ROOT )?%(\S+) = (.+?) ([a-z][a-z0-9\-]*)\(", line)
            if not m:
                continue
            name, shape, opcode = m.groups()
            meta = re.search(r'op_name="([^"]*)"', line)
            calls = re.search(r"calls=%([^,\s}]+)", line)
            ops = collections.Counter()
            if calls and calls.group(1) in comps:
                for sub in comps[calls.group(1)]:
                    mm = re.match(r"^\s*(?:ROOT )?%\S+ = .+? ([a-z][a-z0-9\-]*)\(", sub)
                    if mm and mm.group(1) not in ("parameter", "constant", "bitcast", "broadcast", "reshape"):
                        ops[mm.group(1)] += 1
            inst[name] = dict(
                opcode=opcode,
                shape=shape if len(shape) < 40 else shape[:37] + "...",
                op_name=meta.group(1) if meta else "",
                ops=ops,
            )
    return inst


KEY_OPS = ("gather", "scatter", "power", "exponential", "log", "divide", "dynamic-update-slice", "sort")


def _describe(info: dict | None) -> str:
    if not info:
        return ""
    where = info["op_name"].replace("jit(render_frame)/", "")
    ops = info["ops"]
    key = [(k, ops[k]) for k in KEY_OPS if ops.get(k)]
    rest = [(k, v) for k, v in ops.most_common() if k not in KEY_OPS][: max(0, 4 - len(key))]
    top = ", ".join(f"{k} {v}" for k, v in key + rest)
    return f"{info['shape']} {where}" + (f" [{top}]" if top else "")


def profile_case(case: str, variant: str, calls: int, log: CompileLog) -> dict:
    scene = prepare(volren.dataset(case), c_reference=True)
    camera = orthographic(scene.shape, *FIRST_VIEW)
    opts = RenderOptions(**VARIANTS[variant])
    k = kernel_inputs(scene, camera, opts)
    call = lambda: kernels.render_frame(k.scene, k.view, k.pixel_mask, k.cfg)  # noqa: E731
    for _ in range(2):
        jax.block_until_ready(call())
    pdir = OUT_DIR / "profile"
    pdir.mkdir(parents=True, exist_ok=True)
    wait_quiet()
    t0 = time.time()
    walls = []
    with jax.profiler.trace(str(pdir), create_perfetto_trace=True):
        for _ in range(calls):
            t = time.perf_counter()
            jax.block_until_ready(call())
            walls.append(time.perf_counter() - t)
    traces = [
        p
        for p in glob.glob(str(pdir / "**" / "perfetto_trace.json.gz"), recursive=True)
        if os.path.getmtime(p) >= t0 - 1
    ]
    if not traces:
        return dict(error=f"no perfetto trace under {pdir}")
    path = max(traces, key=os.path.getmtime)
    with gzip.open(path, "rt") as fh:
        data = json.load(fh)
    events = data["traceEvents"] if isinstance(data, dict) else data
    threads = {
        (e.get("pid"), e.get("tid")): e["args"]["name"]
        for e in events
        if e.get("ph") == "M" and e.get("name") == "thread_name"
    }
    short = {}
    for key, tname in sorted(threads.items(), key=lambda kv: kv[1]):
        base = tname.split("/")[0]
        short[key] = f"{base}#{sum(1 for v in short.values() if v.startswith(base + '#')) + 1}"
    dur, count, by_thread = collections.Counter(), collections.Counter(), collections.Counter()
    end_us = 0.0
    for e in events:
        if e.get("ph") != "X":
            continue
        tname = threads.get((e.get("pid"), e.get("tid")), "")
        name = e.get("name", "")
        if tname == "python" or name.startswith("$"):
            continue  # the Python side (block_until_ready, the trace itself)
        if name.startswith("end: "):
            end_us += e.get("dur", 0.0)  # the thunk executor's completion bookkeeping
            continue
        if re.search(r"ThunkExecutor|PjitFunction|PjRt|Execute|Threadpool|ThreadPool|::", name):
            continue  # wrappers around the XLA operations, thread-pool markers
        dur[name] += e.get("dur", 0.0)
        count[name] += 1
        by_thread[short.get((e.get("pid"), e.get("tid")), tname)] += e.get("dur", 0.0)
    mark = log.mark()
    hlo = kernels.render_frame.lower(k.scene, k.view, k.pixel_mask, k.cfg).compile().as_text()
    index = _hlo_index(hlo)
    total = sum(dur.values())
    groups = collections.Counter()
    for n, d in dur.items():
        groups[re.sub(r"\.\d+$", "", n)] += d
    in_loop = sum(d for n, d in dur.items() if "while/" in (index.get(n) or {}).get("op_name", ""))
    top = [
        dict(
            name=n,
            ms_per_call=d / 1e3 / calls,
            share=d / total if total else 0.0,
            count_per_call=count[n] / calls,
            what=_describe(index.get(n)),
        )
        for n, d in dur.most_common(20)
    ]
    iters = int(jax.device_get(call()).iterations)
    n_ops = sum(count.values()) / calls
    return dict(
        case=case,
        variant=variant,
        calls=calls,
        trace=os.path.relpath(path, ROOT),
        kernel_wall_ms_per_call=statistics.median(walls) * 1e3,
        iterations=iters,
        op_runs_per_call=n_ops,
        op_runs_per_iteration=n_ops / max(iters, 1),
        mean_op_us=total / max(sum(count.values()), 1),
        end_bookkeeping_ms_per_call=end_us / 1e3 / calls,
        op_ms_per_call=total / 1e3 / calls,
        in_while_loop_share=in_loop / total if total else 0.0,
        threads={k: v / 1e3 / calls for k, v in by_thread.items()},
        top=top,
        groups=[dict(name=n, ms_per_call=d / 1e3 / calls, share=d / total) for n, d in groups.most_common(10)],
        hlo_compiles=log.since(mark)["compiles"],
    )


# ------------------------------------------------------------------------------------- output


def _si(x: float) -> str:
    for div, suf in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(x) >= div:
            return f"{x / div:.2f}{suf}"
    return f"{x:.0f}"


def print_case(r: dict):
    print(
        f"\n== {r['case']}: volume {tuple(r['volume'])} -> working {tuple(r['working'])}, "
        f"image {r['image'][1]} x {r['image'][0]}, load {r['load_s']:.2f} s, prepare {r['prep_s']:.2f} s"
    )
    print("  timing (ms unless marked; frame = volren.render, kernel = render_frame + block_until_ready)")
    print(
        f"  {'variant':14s} {'first s':>7s} {'compile':>7s} {'xla s':>6s} {'#comp':>5s} {'frame med':>9s}"
        f" {'min':>7s} {'kernel med':>10s} {'min':>7s} {'host':>5s} {'inputs':>6s} {'ns/slotit':>9s}"
        f" {'rays/s':>8s} {'samples/s':>9s} {'x dense':>7s} {'k x dense':>9s} {'cpu/wall':>8s} {'others':>6s}"
    )
    for v in r["variants"]:
        print(
            f"  {v['variant']:14s} {v['first_call_s']:7.3f} {v['compile_s']:7.3f} {v['xla_compile_s']:6.3f}"
            f" {v['compiles']:5d} {v['frame_ms_median']:9.1f} {v['frame_ms_min']:7.1f} {v['kernel_ms_median']:10.1f}"
            f" {v['kernel_ms_min']:7.1f} {v['host_ms']:5.1f} {v['inputs_ms']:6.2f} {v['ns_per_slot_iteration']:9.0f}"
            f" {_si(v['rays_per_s']):>8s} {_si(v['samples_per_s']):>9s} {v['speedup_vs_dense']:7.2f}"
            f" {v['kernel_speedup_vs_dense']:9.2f} {v['cpu_per_wall']:8.2f} {v['others_cores']:6.2f}"
        )
    print("  counters and error against the float64 reference (CIEDE2000 mean / p99; max |d| in 8-bit levels)")
    print(
        f"  {'variant':14s} {'samples':>10s} {'cells vis':>10s} {'cells skip':>10s} {'early':>7s} {'hit':>7s}"
        f" {'traced':>7s} {'tiles':>9s} {'iters':>6s} {'slot use':>8s} {'dE@1 mean':>9s} {'p99':>6s} {'max lvl':>7s}"
        f" {'dE@0.5 mean':>11s} {'p99':>6s}"
    )
    for v in r["variants"]:
        s, e1, e5 = v["stats"], v["error_step1"], v["error_step05"]
        print(
            f"  {v['variant']:14s} {s['samples']:10,d} {s['cells_visited']:10,d} {s['cells_skipped']:10,d}"
            f" {s['rays_early']:7,d} {s['rays_hit']:7,d} {s['rays_traced_in_kernel']:7,d}"
            f" {s['tiles_seen']:4d}/{s['tiles']:<4d} {s['kernel_iterations']:6d} {v['sample_slot_use'] * 100:7.1f}%"
            f" {e1['ciede2000_mean']:9.4f} {e1['ciede2000_p99']:6.3f} {e1['max_abs'] * 255:7.2f}"
            f" {e5['ciede2000_mean']:11.4f} {e5['ciede2000_p99']:6.3f}"
        )
    for v in r["variants"]:
        if v["steady_compiles"]:
            print(f"  WARNING: {v['variant']} compiled {v['steady_compiles']} times during its steady-state calls")
    ref = r["reference"]
    e, i8 = ref["step1_vs_step05"], ref["ideal8_vs_step1"]
    src = lambda s, c: "cached" if c else f"{s:.1f} s"  # noqa: E731
    print(
        f"  float64 reference: step 1 {src(ref['step1_s'], ref['step1_cached'])}, step 0.5 "
        f"{src(ref['step05_s'], ref['step05_cached'])}; reference@1 vs @0.5: dE mean {e['ciede2000_mean']:.4f} "
        f"p99 {e['ciede2000_p99']:.3f}; reference@1 rounded to 8 bits vs itself: dE mean "
        f"{i8['ciede2000_mean']:.4f} p99 {i8['ciede2000_p99']:.3f}"
    )
    if r.get("batch_sweep"):
        print(
            "  ray-pool sweep (optimized kernel): "
            + "; ".join(
                f"{b['batch_tiles']} tiles = {b['slots']} slots: {b['iterations']} iters, "
                f"{b['kernel_ms_median']:.1f} ms (min {b['kernel_ms_min']:.1f}), "
                f"{b['ns_per_slot_iteration']:.0f} ns/slot-it"
                for b in r["batch_sweep"]
            )
        )
    sq = r["sequence"]
    print(
        f"  5-frame rotation (3 deg/frame about y, after jax.clear_caches()): compiles per frame "
        f"{sq['compiles_per_frame']}, ms per frame {[round(x, 1) for x in sq['frame_ms']]}"
        f" -> {'RECOMPILES' if sq['recompiled_after_first'] else 'no recompilation after frame 1'}"
        f"{'' if sq['distinct_images'] else ' (WARNING: frames not distinct)'}"
    )


def print_c_table(results: list[dict]):
    print("\n== against the C reference (nonadaptive, first frame; its times: docs/c-reference.md)")
    print(
        f"  {'case':17s} {'image':>5s} {'rays ours/C':>17s} {'samples ours':>12s} {'C':>9s} {'diff':>7s} {'<=1%':>4s}"
        f" {'ours ms':>8s} {'kernel':>7s} {'C 1t':>6s} {'C 2t':>6s} {'/C 1t':>6s} {'/C 2t':>6s} {'kern/C 2t':>9s}"
    )
    for r in results:
        c = r.get("c_reference")
        if not c:
            continue
        opt = r["variants"][0]
        print(
            f"  {r['case']:17s} {r['image'][1]:5d} {c['rays_ours']:8,d}/{c['rays']:<8,d} {c['samples_ours']:12,d}"
            f" {c['samples']:9,d} {c['samples_rel'] * 100:+6.2f}% {'yes' if c['samples_within_1pct'] else 'NO':>4s}"
            f" {opt['frame_ms_median']:8.1f} {opt['kernel_ms_median']:7.1f} {c['ms_1t']:6.1f} {c['ms_2t']:6.1f}"
            f" {c['ratio_1t']:6.2f} {c['ratio_2t']:6.2f} {c['kernel_ratio_2t']:9.2f}"
        )


def print_profile(p: dict):
    print(f"\n== profile: {p['case']} {p['variant']}, {p['calls']} steady-state kernel calls ({p['trace']})")
    if "error" in p:
        print("  " + p["error"])
        return
    print(
        f"  kernel wall {p['kernel_wall_ms_per_call']:.1f} ms per call; XLA operation time "
        f"{p['op_ms_per_call']:.1f} ms per call (summed over threads: "
        + ", ".join(f"{k} {v:.1f}" for k, v in p["threads"].items())
        + f"); {p['in_while_loop_share'] * 100:.0f}% of it inside the while loop"
    )
    print(
        f"  {p['iterations']} loop iterations; {p['op_runs_per_call']:.0f} operation runs per call "
        f"({p['op_runs_per_iteration']:.1f} per iteration), {p['mean_op_us']:.1f} us each on average; "
        f"thunk completion bookkeeping ('end: ...' events) {p['end_bookkeeping_ms_per_call']:.1f} ms per call"
    )
    print(
        f"  {'#':>2s} {'operation':30s} {'ms/call':>8s} {'share':>6s} {'runs/call':>9s}"
        "  what (shape, source op, fused ops)"
    )
    for n, t in enumerate(p["top"], 1):
        print(
            f"  {n:2d} {t['name'][:30]:30s} {t['ms_per_call']:8.2f} {t['share'] * 100:5.1f}%"
            f" {t['count_per_call']:9.0f}  {t['what'][:110]}"
        )
    print(
        "  by kind (names without their .N suffix): "
        + "; ".join(f"{g['name']} {g['ms_per_call']:.1f} ms ({g['share'] * 100:.0f}%)" for g in p["groups"])
    )


def plot(results: list[dict], path: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    markers = dict(zip(VARIANTS, "o^sDx"))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    fig, ax = plt.subplots(figsize=(11, 5.5))
    for i, r in enumerate(results):
        col = colours[i % len(colours)]
        for v in r["variants"]:
            ax.scatter(
                v["frame_ms_median"],
                max(v["error_step1"]["ciede2000_mean"], 1e-4),
                color=col,
                marker=markers[v["variant"]],
                s=60,
                label=f"{r['case']} {v['variant']}",
            )
        c = r.get("c_reference")
        if c:
            ax.axvline(c["ms_2t"], color=col, ls="--", lw=1, label=f"{r['case']} C reference, 2 threads")
            ax.axvline(c["ms_1t"], color=col, ls=":", lw=1, label=f"{r['case']} C reference, 1 thread")
        ax.axhline(
            r["reference"]["ideal8_vs_step1"]["ciede2000_mean"],
            color=col,
            ls="-.",
            lw=0.8,
            label=f"{r['case']} 8-bit rounding of the reference",
        )
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("steady-state time per frame (ms, median)")
    ax.set_ylabel("mean CIEDE2000 vs float64 reference (step 1)")
    ax.set_title("volren variants (C reference geometry, orthographic, step 1, tile 8)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=6.5, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


# ------------------------------------------------------------------------------------- main


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated datasets (default: %(default)s)")
    ap.add_argument("--repeats", type=int, default=7, help="steady-state repeats per variant (default 7)")
    ap.add_argument("--json", help="write all figures to this JSON file")
    ap.add_argument("--plot", help="write time vs error (log-log) to this image")
    ap.add_argument("--profile", action="store_true", help="profile steady-state kernel calls of the head case")
    ap.add_argument("--profile-variant", default="optimized", choices=list(VARIANTS))
    ap.add_argument("--profile-calls", type=int, default=3)
    ap.add_argument("--no-ref-cache", action="store_true", help="recompute the float64 references")
    ap.add_argument(
        "--batch-sweep",
        help="also time the optimized kernel at these batch_tiles, e.g. 8,16,32,64 "
        "(ray-pool size = batch_tiles x tile^2 slots; the render default is printed in the header)",
    )
    ap.add_argument(
        "--wait-quiet",
        type=float,
        default=0.0,
        metavar="S",
        help="before each round of timings wait until other processes go quiet, at most S "
        "seconds over the whole run (a shared machine); the 'others' column still says "
        "what they did meanwhile",
    )
    ap.add_argument(
        "--volrend",
        metavar="BIN",
        help="also time the C reference's binary alternately with volren "
        "(bench/side_by_side.py) and print the ratios of medians from the same run",
    )
    ap.add_argument(
        "--cpus",
        help="pin the process to these CPUs, e.g. 0 (one core: XLA then runs one "
        "thread; compare with the C reference's 1-thread time)",
    )
    args = ap.parse_args(argv)
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    QUIET["max_wait_s"] = args.wait_quiet
    sweep = [int(x) for x in args.batch_sweep.split(",")] if args.batch_sweep else []
    if args.repeats < 1:
        ap.error("--repeats must be >= 1")

    log = CompileLog()
    jax.block_until_ready(jnp.zeros(1) + 1)  # start the backend before anything is timed
    mach = machine_info()
    print_machine(mach)
    d = RenderOptions()
    print(
        f"render defaults: tile {d.tile}, batch_tiles {d.batch_tiles} ({d.slots} ray slots), step {d.step}, "
        f"cutoff {d.cutoff}"
    )
    mach["render_defaults"] = dict(tile=d.tile, batch_tiles=d.batch_tiles, slots=d.slots, step=d.step, cutoff=d.cutoff)
    print(
        f"cases {cases}, {args.repeats} repeats; variants: "
        + ", ".join(f"{k} ({', '.join(f'{a}={b}' for a, b in v.items()) or 'all on'})" for k, v in VARIANTS.items())
    )

    results = []
    t_all = time.perf_counter()
    pbar = tqdm(cases, desc="cases", unit="case", file=sys.stderr)
    for case in pbar:
        r = bench_case(case, args.repeats, log, not args.no_ref_cache, pbar, sweep)
        results.append(r)
        with tqdm.external_write_mode(file=sys.stdout):
            print_case(r)
            sys.stdout.flush()
    pbar.close()
    print_c_table(results)

    side = None
    if args.volrend:
        from bench.side_by_side import side_by_side

        print("\nside by side with the C reference (medians of alternating rounds):")
        side = side_by_side(args.volrend, cases)

    prof = None
    if args.profile:
        pcase = "head" if "head" in cases else cases[-1]
        prof = profile_case(pcase, args.profile_variant, args.profile_calls, log)
        print_profile(prof)
    try:
        load_end = list(os.getloadavg())
    except OSError:
        load_end = None
    print(f"\ntotal {time.perf_counter() - t_all:.0f} s; load average at the end {load_end}")

    if args.json:
        out = dict(
            machine=mach,
            loadavg_end=load_end,
            repeats=args.repeats,
            cases=results,
            profile=prof,
            side_by_side=side,
            c_reference=C_REFERENCE,
        )
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=1, default=float))
        print(f"wrote {args.json}")
    if args.plot:
        plot(results, args.plot)
        print(f"wrote {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
