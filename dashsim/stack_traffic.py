"""The C program's accesses to its own stack, which only a run without data caches pays.

The access trace lists the reads of the program's arrays.  Its sample loop also keeps
values on the stack -- the sample position and its clamp, the Jacobian's step, the
accumulated colour and opacity -- because the R3000 has too few registers for all of them.
With caches on, those few stack lines stay in the first-level cache (what misses they
make is among what the calibrated hidden misses stand for).  With data caching turned off
(the paper's caches-off run, :mod:`dashsim.memory`'s ``no-cache`` mode) every one of them
goes to memory.

The count (:data:`SAMPLE_LOOP`), from the sample loop of SPLASH-3 volrend's ``Trace_Ray``
(``raytrace.c``: ``for (outz=span_zmin; ...)`` to ``end_of_sample``) compiled by gcc 12.2
for the R3000 (``mipsel-linux-gnu-gcc -O2 -march=r3000 -mfp32 -mno-abicalls -fno-pic -S``,
counted in the assembler's listing): a sample that is interpolated and composited runs 268
instructions (30 of them its three float-to-integer conversions, ten instructions each on
MIPS I; the paper counts about 320 on its compiler), with 26 loads of the arrays (the
pyramid bit, 8 opacities, 8 normals, 8 shades, the depth-cueing factor: the trace's reads)
and 22 loads and 4 stores of the stack.  The
1992 program's compiler is not that one: the count is declared, not measured on DASH.
Stack traffic outside the sample loop (a ray's set-up, the pyramid walk) is not counted.

How ``no-cache`` charges it (:class:`dashsim.memory.DashMemory`, ``stack``): each
interpolated sample's stack loads go to the processor's own memory (the stack is private:
its pages are in the processor's cluster; on the SGI in its one memory) at the ``local``
latency, cross the cluster bus (counted in ``bus_lines``, so the queueing model sees them)
and wait for it; the stores go through the write buffer and are not charged.
"""

from __future__ import annotations

from dataclasses import dataclass

from .errors import OptionsError

__all__ = ["SAMPLE_LOOP", "StackTraffic"]


@dataclass(frozen=True)
class StackTraffic:
    """Stack ``loads`` and ``stores`` per interpolated sample (22 and 4, :data:`SAMPLE_LOOP`)."""

    loads: int = 22
    stores: int = 4

    def __post_init__(self):
        for k in ("loads", "stores"):
            v = getattr(self, k)
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise OptionsError(f"stack {k} {v!r}: a whole number of accesses per sample, >= 0")


SAMPLE_LOOP = StackTraffic()
