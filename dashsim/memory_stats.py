"""What the memory model counted in one frame (:class:`MemoryStats`, made by
:class:`dashsim.memory.DashMemory`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import caches as C


@dataclass(eq=False)
class MemoryStats:
    """What the memory model counted in one frame.

    ``counts`` name the columns of every count array: reads, where they were served
    (``l1``, ``l2``, ``cluster`` another cache of the cluster, ``local`` the cluster's
    memory, ``home`` a remote home cluster, ``remote`` a dirty copy three hops away) and
    writes (:data:`dashsim.caches.COUNT_NAMES`).  ``per_tile`` int64 (tiles, 8) and
    ``tile_stall`` (tiles,) the tracing work of each tile (adaptive: its rays and region
    decisions); ``per_processor`` (P, 8) and ``processor_stall`` (P,) everything, phases
    included.  ``bus_lines`` / ``mesh_lines`` (clusters,) line transfers over each
    cluster's bus and mesh port; ``bus_wait`` / ``mesh_wait`` the queueing waits applied.
    """

    mode: str
    line_bytes: int
    page_bytes: int
    counts: tuple
    per_tile: np.ndarray
    tile_stall: np.ndarray
    per_processor: np.ndarray
    processor_stall: np.ndarray
    cluster_of: np.ndarray
    bus_lines: np.ndarray
    mesh_lines: np.ndarray
    bus_wait: np.ndarray
    mesh_wait: np.ndarray
    tlb_per_tile: np.ndarray | None = None  # TLB refills (tiles,) and (P,); None: no TLB modelled
    tlb_per_processor: np.ndarray | None = None
    hidden_stall: np.ndarray | None = None  # (P,) cycles of the calibrated hidden misses; None: not modelled
    write_buffer_stall: np.ndarray | None = None  # (P,) cycles of writes finding the buffer full; None: no buffer
    stack_stall: np.ndarray | None = None  # (P,) cycles of stack loads without caches; None: not charged

    def total(self, name: str) -> int:
        return int(self.per_processor[:, self.counts.index(name)].sum())

    def levels(self) -> dict:
        """Reads and misses at each level, summed over processors (JSON-ready)."""
        t = {k: self.total(k) for k in self.counts}
        l1_miss = t["reads"] - t["l1"]
        l2_miss = l1_miss - t["l2"]
        out = {
            "reads": t["reads"],
            "writes": t["writes"],
            "l1_misses": l1_miss,
            "l2_misses": l2_miss,
            "served": {k: t[k] for k in C.SERVED},
            "l2_misses_in_cluster": t["cluster"] + t["local"],
            "l2_misses_remote": t["home"] + t["remote"],
        }
        if self.tlb_per_processor is not None:
            out["tlb_misses"] = int(self.tlb_per_processor.sum())
        if self.hidden_stall is not None:
            out["hidden_stall_cycles"] = int(self.hidden_stall.sum())
        if self.write_buffer_stall is not None:
            out["write_buffer_stall_cycles"] = int(self.write_buffer_stall.sum())
        if self.stack_stall is not None:
            out["stack_stall_cycles"] = int(self.stack_stall.sum())
        return out

    def per_cluster(self, name: str) -> np.ndarray:
        """Count ``name`` summed per cluster (clusters in use,)."""
        col = self.per_processor[:, self.counts.index(name)]
        return np.bincount(self.cluster_of, weights=col).astype(np.int64)
