"""The per-unit part of :class:`dashsim.memory.DashMemory`: stall charged by the counted
work of each tile and ray rather than by its reads.

Two charges: the calibrated hidden misses (``hidden_misses`` an interpolated sample, each
at the latency of a line of the shared arrays,
:func:`dashsim.calibration.calibrate_hidden_misses`) and, without caches and with
``stack=True``, the program's stack loads (:mod:`dashsim.stack_traffic`: its rates times
the rays, walk iterations, positions and samples, to local memory over the cluster bus,
paying its queueing wait).  A tile's samples and rays are its record's counters; a ray's
samples, its depth-cueing reads in the access trace (one a sample); the walk's units,
:mod:`dashsim.walk`'s counts from the trace.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .accesses import AccessTrace
from .caches import LOCAL, Caches
from .stack_traffic import StackTraffic
from .walk import ray_walk, tile_walk


class SampleCharges:
    """The per-sample charges (a base of :class:`dashsim.memory.DashMemory`, whose
    ``start_frame`` sets the state below)."""

    work: Any  # the frame's TileWork or AdaptiveWork (its "samples" counter)
    trace: AccessTrace
    caches: Caches | None
    hidden_misses: float
    _hidden_lat: list  # per processor: a hidden miss's latency (cycles)
    _stack: StackTraffic | None  # the stack's rates, where charged (only without caches)
    _tile_samples: list | None  # looked up on the first charge
    _ray_samples: list | None
    _tile_stack: list | None  # stack loads per tile and per ray, looked up on the first charge
    _ray_stack: list | None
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

    def _tile_stack_loads(self) -> list:
        """A tile's stack loads (:mod:`dashsim.stack_traffic`), rounded, in tile order."""
        if self._tile_stack is None:
            assert self._stack is not None, "the stack is not charged"
            n = self._stack.loads(
                np.asarray(self.work.rays), tile_walk(self.work), np.asarray(self.work.count("samples"))
            )
            self._tile_stack = np.rint(n).astype(np.int64).ravel().tolist()
        return self._tile_stack

    def _ray_stack_loads(self) -> list:
        """A ray's stack loads (one ray, its walk, its samples), rounded, in the trace's order."""
        if self._ray_stack is None:
            assert self._stack is not None, "the stack is not charged"
            n = self._stack.loads(1, ray_walk(self.trace), np.asarray(self._ray_sample_counts()))
            self._ray_stack = np.rint(n).astype(np.int64).tolist()
        return self._ray_stack

    def _tile_unit_stall(self, p: int, tile: int) -> int:
        """Tile ``tile``'s per-unit stall on processor ``p`` (0 when nothing is charged)."""
        if not self.hidden_misses and self._stack is None:
            return 0
        stack = self._tile_stack_loads()[tile] if self._stack is not None else 0
        return self._unit_stall(p, tile, self._tile_sample_counts()[tile], stack)

    def _ray_unit_stall(self, p: int, tile: int, r: int) -> int:
        """Ray ``r``'s per-unit stall on processor ``p``, charged to ``tile``."""
        if not self.hidden_misses and self._stack is None:
            return 0
        stack = self._ray_stack_loads()[r] if self._stack is not None else 0
        return self._unit_stall(p, tile, self._ray_sample_counts()[r], stack)

    def _unit_stall(self, p: int, tile: int, samples: int, stack: int) -> int:
        """The calibrated hidden misses of ``samples`` samples and ``stack`` stack loads
        without caches (:mod:`dashsim.stack_traffic`): their stall cycles."""
        stall = round(self.hidden_misses * samples * self._hidden_lat[p])
        self.proc_hidden[p] += stall
        if stack:
            cs = self.caches
            assert cs is not None, "start_frame first"
            c = int(cs.cluster_of[p])
            st = stack * (int(cs.stall_of[LOCAL]) + int(cs.bus_wait[c]))
            cs.bus_lines[c] += stack
            self.proc_stack[p] += st
            stall += st
        self.proc_stall[p] += stall
        self.tile_stall_[tile] += stall
        return stall
