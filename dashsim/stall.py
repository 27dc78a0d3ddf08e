"""Memory stall cycles: the hook the frame simulation calls, and the model that charges none.

Contract
--------
A memory model is any object with these methods; the frame simulation calls them in
logical-time order, so a model keeps per-processor cache state between calls, and the
stall of a piece of work is computed when the processor starts it, from the caches as
they are at that logical time (a tile's or ray's accesses take effect at its start):

``start_frame(machine, work) -> None``
    once per simulated frame, before any other call.
``tile_stall(p, tile) -> int``
    stall cycles of processor ``p`` tracing tile ``tile`` (flat scan-line index), charged
    as the memory-stall category right after the tile's compute cycles.  The corner-pixel
    protocol does not call it: it charges its rays one by one (``ray_stall``).
``ray_stall(p, pixel) -> int``
    adaptive frames: the stall of the ray of ``pixel`` (y * width + x), its reads, pixel
    write and pixel-state write; charged right after the ray's compute cycles, before the
    pixel counts as traced.
``pixel_stall(p, pixels) -> int``
    adaptive frames: reading the states and values of the corner ``pixels`` (a list) of a
    region decision.
``phase_stall(p, phase, units) -> int``
    stall cycles of processor ``p`` in the shading (``"shade"``, units = table entries)
    or interpolation (``"interp"``, units = pixels) phase.
``baseline() -> model``
    a model for the SGI 4D/320 baseline of the same frame, independent of this one's state.

:class:`NoStall` charges nothing (every access hits); :class:`dashsim.memory.DashMemory` is
DASH's hierarchy.
"""

from __future__ import annotations


class NoStall:
    """Zero stall cycles everywhere (see module docstring)."""

    __slots__ = ()

    def start_frame(self, machine, work) -> None:
        pass

    def tile_stall(self, p: int, tile: int) -> int:
        return 0

    def ray_stall(self, p: int, pixel: int) -> int:
        return 0

    def pixel_stall(self, p: int, pixels) -> int:
        return 0

    def phase_stall(self, p: int, phase: str, units: int) -> int:
        return 0

    def baseline(self) -> NoStall:
        return self

    def stats(self):
        return None

    def __repr__(self):
        return "NoStall()"
