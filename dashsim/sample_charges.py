"""The per-sample part of :class:`dashsim.memory.DashMemory`: stall charged by the
interpolated samples of each tile and ray.

Two charges: the calibrated hidden misses (``hidden_misses`` a sample, each at the latency
of a line of the shared arrays, :func:`dashsim.calibration.calibrate_hidden_misses`) and,
without caches, the sample loop's stack loads (:mod:`dashsim.stack_traffic`: local memory,
over the cluster bus, paying its queueing wait).  A tile's samples are its record's
counter; a ray's, its depth-cueing reads in the access trace (one a sample).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .accesses import AccessTrace
from .caches import LOCAL, Caches


class SampleCharges:
    """The per-sample charges (a base of :class:`dashsim.memory.DashMemory`, whose
    ``start_frame`` sets the state below)."""

    work: Any  # the frame's TileWork or AdaptiveWork (its "samples" counter)
    trace: AccessTrace
    caches: Caches | None
    hidden_misses: float
    _hidden_lat: list  # per processor: a hidden miss's latency (cycles)
    _stack_loads: int  # stack loads a sample (0: not charged; only without caches)
    _tile_samples: list | None  # looked up on the first charge
    _ray_samples: list | None
    proc_hidden: np.ndarray  # int64 (P,) cycles of hidden misses
    proc_stack: np.ndarray  # int64 (P,) cycles of stack loads
    proc_stall: np.ndarray  # int64 (P,) stall cycles charged per processor
    tile_stall_: np.ndarray  # int64 (tiles,) and per tile

    def _tile_sample_counts(self) -> list:
        """A tile's interpolated samples (its record's counter), in tile order."""
        if self._tile_samples is None:
            self._tile_samples = np.asarray(self.work.count("samples"), np.int64).ravel().tolist()
        return self._tile_samples

    def _ray_sample_counts(self) -> list:
        """A ray's interpolated samples: its depth-cueing reads, one per sample."""
        if self._ray_samples is None:
            trace = self.trace
            dlo, dhi = trace.layout.span("depth_cue")
            got = trace._cache.get(("samples", dlo, dhi))
            if got is None:
                a = trace.addresses
                c = np.concatenate([[0], np.cumsum((a >= dlo) & (a < dhi), dtype=np.int64)])
                got = trace._cache[("samples", dlo, dhi)] = (c[trace.offsets[1:]] - c[trace.offsets[:-1]]).tolist()
            self._ray_samples = got
        return self._ray_samples

    def _sample_stall(self, p: int, tile: int, samples: int) -> int:
        """The calibrated hidden misses of ``samples`` samples and, without caches, their
        stack loads (:mod:`dashsim.stack_traffic`): their stall cycles."""
        stall = round(self.hidden_misses * samples * self._hidden_lat[p])
        self.proc_hidden[p] += stall
        if self._stack_loads:
            cs = self.caches
            assert cs is not None, "start_frame first"
            c = int(cs.cluster_of[p])
            n = self._stack_loads * samples
            st = n * (int(cs.stall_of[LOCAL]) + int(cs.bus_wait[c]))
            cs.bus_lines[c] += n
            self.proc_stack[p] += st
            stall += st
        self.proc_stall[p] += stall
        self.tile_stall_[tile] += stall
        return stall
