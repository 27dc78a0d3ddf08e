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
clusters) with and without interframe effects.  Its two runs are chains of their own
(:func:`fig7_chain`, joined by :func:`fig7_series`), so they can run apart (one Dask job
each in ``bench/report.py --workers``).

``PAPER_TABLE3`` holds the paper's figures to print beside them.
"""

from __future__ import annotations

import numpy as np

from .frame import sequential_parts, simulate
from .layout import DEFAULT_LAYOUT
from .machine import Machine
from .memory import DashMemory

PAPER_TABLE3 = {
    "nonadaptive": {"1 proc SGI": dict(cpu=0.80, memory=0.20, increase=0.0, sync_idle=0.0),
                    "48 proc DASH": dict(cpu=0.67, memory=0.30, increase=0.84, sync_idle=0.03)},
    "adaptive": {"1 proc SGI": dict(cpu=0.76, memory=0.24, increase=0.0, sync_idle=0.0),
                 "48 proc DASH": dict(cpu=0.54, memory=0.38, increase=1.42, sync_idle=0.08)},
}


def table3(work, costs=None, P: int = 48, mode: str = "dash", scheme: str = "task-queue",
           layout: str = DEFAULT_LAYOUT, tlb: bool = True, hidden_misses: float = 0.0) -> dict:
    """Table 3 for one frame: ``{"1 proc SGI": {...}, "<P> proc DASH": {...}, "result": FrameResult}``.

    Each platform: ``cpu``, ``memory``, ``sync_idle`` (fractions of its summed processor
    time) and ``increase`` (summed stall cycles over the uniprocessor's, minus 1), plus
    ``frame_ms``; the DASH entry also ``speedup`` (over that SGI frame).
    """
    model = DashMemory(mode, layout=layout, tlb=tlb, hidden_misses=hidden_misses)
    busy1, stall1 = sequential_parts(work, costs, model.baseline())
    t1 = busy1 + stall1
    sgi = Machine.sgi_4d320()
    r = simulate(work, P, scheme, costs=costs, memory=model)
    b = r.breakdown()
    out = {"1 proc SGI": dict(cpu=busy1 / t1, memory=stall1 / t1, increase=0.0, sync_idle=0.0,
                              frame_ms=sgi.ms(t1)),
           f"{P} proc DASH": dict(cpu=b["busy"], memory=b["stall"],
                                  increase=float(r.stall.sum()) / stall1 - 1 if stall1 else float("nan"),
                                  sync_idle=b["sync_idle"], frame_ms=r.frame_ms, speedup=r.speedup),
           "result": r}
    return out


def format_table3(rows: dict, paper: dict | None = None) -> str:
    """Text table of :func:`table3`'s platforms (and the paper's, if given)."""
    plats = [k for k in rows if k != "result"]
    lines = [f"{'':34s}" + "".join(f"{p:>16s}" for p in plats) + ("".join(f"{'paper ' + p.split()[0]:>16s}"
                                                                          for p in plats) if paper else "")]
    for key, label in (("cpu", "CPU utilization"), ("memory", "memory overhead share"),
                       ("increase", "increase in memory over 1 proc"), ("sync_idle", "synchronization idle")):
        row = f"{label:34s}" + "".join(f"{100 * rows[p][key]:15.1f}%" for p in plats)
        if paper:
            row += "".join(f"{100 * v[key]:15.1f}%" for v in paper.values())
        lines.append(row)
    return "\n".join(lines)


def fig7(frames, costs=None, P: int = 48, mode: str = "dash", scheme: str = "task-queue",
         layout: str = DEFAULT_LAYOUT, tlb: bool = True, hidden_misses: float = 0.0) -> dict:
    """Fig. 7 for a rotation sequence ``frames`` (a list of records with access traces).

    Returns ``{"kept": {...}, "flushed": {...}}``, each with per frame (F,) arrays:
    ``remote`` and ``within`` (L2 read misses per cluster, mean over the clusters in use),
    ``remote_per_cluster`` (F, clusters), ``frame_ms``, ``variation`` (Table 2's load
    variation, :meth:`dashsim.results.FrameResult.load`); and ``frame_ms_difference``
    (flushed - kept) per frame.
    """
    return fig7_series(*(fig7_chain(frames, keep, costs, P, mode, scheme, layout, tlb, hidden_misses)
                         for keep in (True, False)))


def fig7_chain(frames, keep: bool, costs=None, P: int = 48, mode: str = "dash", scheme: str = "task-queue",
               layout: str = DEFAULT_LAYOUT, tlb: bool = True, hidden_misses: float = 0.0) -> dict:
    """One of :func:`fig7`'s chains: the frames (any iterable, taken in order) on one memory
    model, caches kept between frames (``keep``) or flushed before each; its per-frame arrays."""
    model = DashMemory(mode, keep=keep, layout=layout, tlb=tlb, hidden_misses=hidden_misses)
    rem, within, per, ms, var = [], [], [], [], []
    for w in frames:
        r = simulate(w, P, scheme, costs=costs, memory=model, record=False)
        st = r.memory
        far = st.per_cluster("home") + st.per_cluster("remote")
        near = st.per_cluster("cluster") + st.per_cluster("local")
        rem.append(far.mean())
        within.append(near.mean())
        per.append(far)
        ms.append(r.frame_ms)
        var.append(r.load()["variation"])
    return dict(remote=np.array(rem), within=np.array(within), remote_per_cluster=np.array(per),
                frame_ms=np.array(ms), variation=np.array(var))


def fig7_series(kept: dict, flushed: dict) -> dict:
    """:func:`fig7`'s result from its two chains (:func:`fig7_chain`)."""
    return {"kept": kept, "flushed": flushed, "frame_ms_difference": flushed["frame_ms"] - kept["frame_ms"]}
