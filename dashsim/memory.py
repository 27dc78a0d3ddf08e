"""Memory stall cycles: the hook the memory-model issue fills in.

Contract
--------
A memory model is any object with these methods; the frame simulation calls them in
logical-time order, so a model may keep per-processor cache state between calls:

``start_frame(machine, work) -> None``
    once per simulated frame, before any other call.
``tile_stall(p, tile) -> int``
    stall cycles of processor ``p`` tracing tile ``tile`` (flat scan-line index), charged
    as the memory-stall category right after the tile's compute cycles.
``phase_stall(p, phase, units) -> int``
    stall cycles of processor ``p`` in the shading (``"shade"``, units = table entries)
    or interpolation (``"interp"``, units = pixels) phase.

:class:`NoStall` is the only model so far: **every access hits, stall = 0**.  It exists so
that the frame accounting (busy + stall + synchronization + idle = frame time per
processor) is already in place; the real model (caches, directory, page placement over
the clusters, 64-byte lines on the SGI baseline) replaces it without touching the
scheduler.  Until then the paper's 20-38% memory overhead is simply absent from frame
times, and the compute fit (:mod:`dashsim.costs`) covers only the CPU share.
"""

from __future__ import annotations


class NoStall:
    """Placeholder memory model: zero stall cycles everywhere (see module docstring)."""

    __slots__ = ()

    def start_frame(self, machine, work) -> None:
        pass

    def tile_stall(self, p: int, tile: int) -> int:
        return 0

    def phase_stall(self, p: int, phase: str, units: int) -> int:
        return 0

    def __repr__(self):
        return "NoStall()"
