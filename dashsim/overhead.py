"""Memory and synchronization overhead: the paper's Table 3 and Fig. 7 from simulated frames.

:func:`table3` runs a frame on the SGI 4D/320 baseline (one processor, the memory model's
sequential run) and on P DASH processors (task queues) and returns, per platform, the
shares of the paper's Table 3: CPU utilization (compute), memory overhead (stall), the
increase of the summed stall over the uniprocessor's, and synchronization idle (sync +
idle: locks, barriers, busy waits and the end-of-frame imbalance).  Each column sums to 1.

:func:`fig7` runs a rotation sequence (frames of consecutive views) on P processors twice,
with the caches kept from frame to frame and flushed before each, and returns per frame
the second-level read misses per cluster, those served within the cluster (another cache
of the cluster, or its memory) and those served remotely (a remote home, or a dirty copy
elsewhere), and the frame times.  The paper's Fig. 7 plots the remote ones (averaged over
clusters) with and without interframe effects.  Each frame runs with both before the
next is taken, so a sequence can be fed one frame at a time (one Dask job a sequence in
``bench/report.py --workers``, loading each frame when it is reached).

``PAPER_TABLE3`` holds the paper's figures to print beside them.
"""

from __future__ import annotations

import numpy as np

from .frame import sequential_parts, simulate
from .layout import DEFAULT_LAYOUT
from .machine import Machine
from .memory import DashMemory

PAPER_TABLE3 = {
    "nonadaptive": {
        "1 proc SGI": dict(cpu=0.80, memory=0.20, increase=0.0, sync_idle=0.0),
        "48 proc DASH": dict(cpu=0.67, memory=0.30, increase=0.84, sync_idle=0.03),
    },
    "adaptive": {
        "1 proc SGI": dict(cpu=0.76, memory=0.24, increase=0.0, sync_idle=0.0),
        "48 proc DASH": dict(cpu=0.54, memory=0.38, increase=1.42, sync_idle=0.08),
    },
}


def table3(
    work,
    costs=None,
    P: int = 48,
    mode: str = "dash",
    scheme: str = "task-queue",
    layout: str = DEFAULT_LAYOUT,
    tlb=True,
    hidden_misses: float = 0.0,
    **memory,
) -> dict:
    """Table 3 for one frame: ``{"1 proc SGI": {...}, "<P> proc DASH": {...}, "result": FrameResult}``.

    Each platform: ``cpu``, ``memory``, ``sync_idle`` (fractions of its summed processor
    time) and ``increase`` (summed stall cycles over the uniprocessor's, minus 1), plus
    ``frame_ms``; the DASH entry also ``speedup`` (over that SGI frame).  ``memory``: more
    :class:`dashsim.memory.DashMemory` options (``write_buffer``, ``index``).
    """
    model = DashMemory(mode, layout=layout, tlb=tlb, hidden_misses=hidden_misses, **memory)
    busy1, stall1 = sequential_parts(work, costs, model.baseline())
    t1 = busy1 + stall1
    sgi = Machine.sgi_4d320()
    r = simulate(work, P, scheme, costs=costs, memory=model)
    b = r.breakdown()
    out = {
        "1 proc SGI": dict(cpu=busy1 / t1, memory=stall1 / t1, increase=0.0, sync_idle=0.0, frame_ms=sgi.ms(t1)),
        f"{P} proc DASH": dict(
            cpu=b["busy"],
            memory=b["stall"],
            increase=float(r.stall.sum()) / stall1 - 1 if stall1 else float("nan"),
            sync_idle=b["sync_idle"],
            frame_ms=r.frame_ms,
            speedup=r.speedup,
        ),
        "result": r,
    }
    return out


def format_table3(rows: dict, paper: dict | None = None) -> str:
    """Text table of :func:`table3`'s platforms (and the paper's, if given)."""
    plats = [k for k in rows if k != "result"]
    lines = [
        f"{'':34s}"
        + "".join(f"{p:>16s}" for p in plats)
        + ("".join(f"{'paper ' + p.split()[0]:>16s}" for p in plats) if paper else "")
    ]
    for key, label in (
        ("cpu", "CPU utilization"),
        ("memory", "memory overhead share"),
        ("increase", "increase in memory over 1 proc"),
        ("sync_idle", "synchronization idle"),
    ):
        row = f"{label:34s}" + "".join(f"{100 * rows[p][key]:15.1f}%" for p in plats)
        if paper:
            row += "".join(f"{100 * v[key]:15.1f}%" for v in paper.values())
        lines.append(row)
    return "\n".join(lines)


def fig7(
    frames,
    costs=None,
    P: int = 48,
    mode: str = "dash",
    scheme: str = "task-queue",
    layout: str = DEFAULT_LAYOUT,
    tlb: bool = True,
    hidden_misses: float = 0.0,
) -> dict:
    """Fig. 7 for a rotation sequence ``frames`` (records with access traces: a list, or
    any iterable, taken once in order).

    Returns ``{"kept": {...}, "flushed": {...}}``, each with per frame (F,) arrays:
    ``remote`` and ``within`` (L2 read misses per cluster, mean over the clusters in use),
    ``remote_per_cluster`` (F, clusters), ``frame_ms``, ``variation`` (Table 2's load
    variation, :meth:`dashsim.results.FrameResult.load`); and ``frame_ms_difference``
    (flushed - kept) per frame.  The two runs have a memory model each; every frame goes
    through both before the next is taken, so a caller may load one frame at a time.
    """
    runs: dict[str, tuple[DashMemory, dict[str, list[object]]]] = {
        label: (
            DashMemory(mode, keep=keep, layout=layout, tlb=tlb, hidden_misses=hidden_misses),
            {k: [] for k in ("remote", "within", "remote_per_cluster", "frame_ms", "variation")},
        )
        for label, keep in (("kept", True), ("flushed", False))
    }
    for w in frames:
        for model, got in runs.values():
            r = simulate(w, P, scheme, costs=costs, memory=model, record=False)
            st = r.memory
            assert st is not None  # a DashMemory's frame has its statistics
            far = st.per_cluster("home") + st.per_cluster("remote")
            near = st.per_cluster("cluster") + st.per_cluster("local")
            got["remote"].append(far.mean())
            got["within"].append(near.mean())
            got["remote_per_cluster"].append(far)
            got["frame_ms"].append(r.frame_ms)
            got["variation"].append(r.load()["variation"])
    out = {label: {k: np.array(v) for k, v in got.items()} for label, (_, got) in runs.items()}
    out["frame_ms_difference"] = out["flushed"]["frame_ms"] - out["kept"]["frame_ms"]
    return out
