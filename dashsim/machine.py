"""The simulated machine: Stanford DASH (docs/dash.md) and the paper's SGI 4D/320 baseline.

Contract: a :class:`Machine` is immutable configuration, no state.  Times are in cycles of
the 33 MHz R3000.  Processors are numbered ``0 .. P-1`` and grouped in clusters of 4:
processor ``p`` sits in cluster ``p // 4``.  P must be an int in 1 .. 64 (48 were built, 64
planned); anything else raises (TypeError for a non-integer, ValueError out of range).

Latencies used by the scheduler (the memory model, :mod:`dashsim.memory`, uses all of them
and the cache, line and page sizes):

* a queue lock or queue head whose home is the processor's own cluster: ``local`` = 30
  cycles (served within the cluster); in another cluster: ``home`` = 100 cycles.  The
  three-hop ``remote_dirty`` (135) is not used for locks: the memory model does not replay
  queue and lock words through the caches (it charges data accesses only).
* barriers: the counter lives in cluster 0; arriving costs the latency from the
  processor's cluster to cluster 0, and the release is seen by every processor
  ``local`` cycles after the last arrival when all processors share cluster 0, else
  ``home`` cycles (an invalidation crossing the mesh).

The SGI 4D/320 (``Machine.sgi_4d320()``) is the paper's uniprocessor baseline: the same CPU
and cache sizes, 64-byte lines, all memory local; it runs the frame sequentially with no
locks and no barriers (see :func:`dashsim.frame.sequential_cycles`).  Its memory latency is
DASH's local one plus the transfer of its longer line over the same 64 MB/s bus
(:attr:`Machine.fill_cycles`: 30 + 25 cycles).
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass

from .errors import OptionsError, OptionsTypeError

CLOCK_HZ = 33_000_000
MAX_PROCESSORS = 64
CLUSTER_SIZE = 4


def check_processors(P) -> int:
    """Return P as an int, or raise a clear error (DASH has 1 to 64 processors)."""
    if isinstance(P, bool) or not isinstance(P, numbers.Integral):
        raise OptionsTypeError(f"P must be an integer number of processors, got {P!r}")
    P = int(P)
    if not 1 <= P <= MAX_PROCESSORS:
        raise OptionsError(
            f"P = {P}: DASH has 1 to {MAX_PROCESSORS} processors "
            f"({MAX_PROCESSORS // CLUSTER_SIZE} clusters of {CLUSTER_SIZE})"
        )
    return P


@dataclass(frozen=True)
class Machine:
    """P processors in clusters of ``cluster_size``; latencies in processor clocks."""

    P: int = 48
    cluster_size: int = CLUSTER_SIZE
    clock_hz: int = CLOCK_HZ
    # read latencies (docs/dash.md, "Read latencies")
    l1_hit: int = 1
    l2_hit: int = 14
    local: int = 30
    home: int = 100
    remote_dirty: int = 135
    # caches and memory, for the memory model
    l1_bytes: int = 64 * 1024
    l2_bytes: int = 256 * 1024
    line_bytes: int = 16
    cluster_memory_bytes: int = 16 * 2**20
    usable_memory_bytes: int = 14 * 2**20
    page_bytes: int = 4096
    # the bus a line crosses when memory or another cluster supplies it (DASH's cluster bus,
    # the SGI 4D/300's: 64 MB/s), and the line size the latencies above were measured with
    bus_bytes_per_s: float = 64e6
    latency_line_bytes: int = 16
    # instructions to read and advance a queue's head while its lock is held
    queue_op: int = 10
    # False on the SGI baseline: a sequential program takes no locks and no barriers
    parallel: bool = True
    name: str = "DASH"

    def __post_init__(self):
        object.__setattr__(self, "P", check_processors(self.P))
        if self.cluster_size < 1:
            raise OptionsError("cluster_size must be positive")

    @classmethod
    def sgi_4d320(cls) -> Machine:
        """The uniprocessor baseline: one processor, 64-byte lines, all memory local.

        Its memory is sized to hold any frame here (256 MB: a 256^3 volume's arrays are
        69 MB): with one memory, placement does not change a latency."""
        return cls(
            P=1,
            line_bytes=64,
            cluster_memory_bytes=256 * 2**20,
            usable_memory_bytes=256 * 2**20,
            parallel=False,
            name="SGI 4D/320",
        )

    @property
    def fill_cycles(self) -> int:
        """Cycles a line longer than ``latency_line_bytes`` adds to a miss served beyond the
        second-level cache: its further bytes crossing the bus (the processor waits for the
        whole line).  The SGI's 64-byte lines: 48 bytes at 64 MB/s = 0.75 us = 25 cycles, so
        its memory latency is 55 cycles against DASH's 30 for 16 bytes."""
        extra = max(0, int(self.line_bytes) - int(self.latency_line_bytes))
        return int(round(extra * self.clock_hz / self.bus_bytes_per_s))

    @property
    def clusters(self) -> int:
        return -(-self.P // self.cluster_size)

    def cluster_of(self, p: int) -> int:
        return p // self.cluster_size

    def latency(self, p: int, home_cluster: int) -> int:
        """Cycles for processor p to reach a line whose home is ``home_cluster``."""
        return self.local if p // self.cluster_size == home_cluster else self.home

    def barrier_arrive(self, p: int) -> int:
        return self.latency(p, 0)

    def barrier_release(self) -> int:
        return self.local if self.clusters == 1 else self.home

    def ms(self, cycles) -> float:
        return 1e3 * cycles / self.clock_hz
