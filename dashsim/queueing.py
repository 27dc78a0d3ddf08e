"""Bus and mesh queueing: the waits of DASH's shared transfer paths, iterated to a fixed point.

Every L2 miss moves a line over its cluster's bus (64 MB/s), and one served outside the
cluster also over the home cluster's bus and its mesh port (120 MB/s).  A transfer waits
as in an M/D/1 queue, ``rho / (2 (1 - rho))`` service times, ``rho`` the resource's
utilisation over the frame (capped at 0.95).  :func:`with_queueing` iterates frame
simulations, setting a :class:`dashsim.memory.DashMemory`'s per-cluster waits from the last
frame's line counts, until the frame time settles (``one-cluster`` mode, or
``dashsim run --contention on``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["BUS_BYTES_PER_S", "MESH_BYTES_PER_S", "RHO_CAP", "queue_waits", "with_queueing"]

BUS_BYTES_PER_S = 64e6
MESH_BYTES_PER_S = 120e6
RHO_CAP = 0.95


def queue_waits(lines: np.ndarray, frame_cycles: int, line_bytes: int, bytes_per_s: float, clock_hz: int) -> np.ndarray:
    """M/D/1 waits (cycles per transfer) of resources that moved ``lines`` in ``frame_cycles``."""
    service = line_bytes / (bytes_per_s / clock_hz)
    rho = np.minimum(np.asarray(lines, np.float64) * service / max(1, frame_cycles), RHO_CAP)
    return np.rint(rho / (2 * (1 - rho)) * service).astype(np.int64)


def with_queueing(run, model, iterations: int = 8, tol: float = 0.01):
    """Frame simulations ``run(model) -> FrameResult`` until the frame time settles
    (``model``: a :class:`dashsim.memory.DashMemory`).

    Starts with no waits; after each frame sets the model's per-cluster bus and mesh waits
    from that frame's utilisations (damped: the mean of the old and new waits) and runs
    again, until the frame time changes by less than ``tol`` or ``iterations`` runs.
    Returns the last result; ``result.extra["queueing"]`` lists the frame times.
    """
    model.contention = True
    model.bus_wait = model.mesh_wait = None
    times, r = [], None
    for _ in range(iterations):
        r = run(model)
        times.append(r.frame_cycles)
        st = r.memory
        m = r.machine
        bw = queue_waits(st.bus_lines, r.frame_cycles, st.line_bytes, BUS_BYTES_PER_S, m.clock_hz)
        mw = queue_waits(st.mesh_lines, r.frame_cycles, st.line_bytes, MESH_BYTES_PER_S, m.clock_hz)
        if model.bus_wait is not None:
            bw = (bw + model.bus_wait[: len(bw)]) // 2
            mw = (mw + model.mesh_wait[: len(mw)]) // 2
        model.bus_wait, model.mesh_wait = bw, mw
        if len(times) > 1 and abs(times[-1] - times[-2]) <= tol * times[-2]:
            break
    assert r is not None, "with_queueing runs at least one frame (iterations >= 1)"
    r.extra["queueing"] = {
        "frame_cycles": times,
        "bus_wait": model.bus_wait.tolist(),
        "mesh_wait": model.mesh_wait.tolist(),
    }
    return r
