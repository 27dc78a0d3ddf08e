"""The C program's loads from its own stack: what a run without any data caching would add.

The access trace lists the reads of the program's arrays.  ``Trace_Ray`` also keeps values
on the stack -- the ray's set-up, the pyramid walk's voxel position and box boundaries, the
sample position and its clamp, the accumulated colour and opacity -- because the R3000 has
too few registers for all of them.  With caches on, those few stack lines stay in the
first-level cache (what misses they make is among what the calibrated hidden misses stand
for).  If data caching were turned off for *all* data, every one of these loads would go to
memory; if it is turned off for the shared data only (the arrays the program allocates in
shared memory; the stack is each process's own), none would.  The paper says "with data
caching turned off" and no more.  :mod:`dashsim.memory`'s ``no-cache`` mode takes the
second reading by default (``stack=False``: the trace's reads, as before); ``stack=True``
is the first, the other end of the bracket the report prints.

The rates (:data:`TRACE_RAY`, stack loads per unit of counted work) were measured by
running SPLASH-3 volrend compiled for the R3000 (Debian's ``mipsel-linux-gnu-gcc`` 12.2,
``-O2 -march=r3000 -mfp32``, statically linked, its measurement counters taken out) under
``qemu-mipsel -d in_asm,exec,nochain`` on head-scaleddown2 (one thread, three frames of
its default view) and counting every executed load whose base register is ``sp``, by the
source line of ``raytrace.c`` it belongs to.  Per frame: 34,596 rays, whose set-up and end
load the stack 1.55 M times (44.9 a ray); the pyramid walk's ``while (1)`` loop 4.92 M
times over the frame's 220,961 descents and box steps (22.3 each, counted from volren's
record of the same frame, :mod:`dashsim.walk`); the sample loop 1.40 M times over 110,562
positions and 51,461 samples (3 a position, from the compiled loop's head and advance, and
the rest, 20.7, a sample).  A composited sample runs 268 instructions (the paper counts
about 320 on its compiler), 26 of them loads of the arrays (the trace's reads).  The 1992
program's compiler is not this one: the rates are declared, not measured on DASH.  Stores
(set-up 32.6 a ray, the walk 2.5 an iteration, the sample loop 15.9 a sample) go through
the write buffer and are not charged.

How ``no-cache`` with ``stack=True`` charges them (:mod:`dashsim.sample_charges`): each
tile's (adaptive: each ray's) stack loads, the rates times its rays, walk iterations,
positions and interpolated samples, rounded, go to the processor's own memory (the stack is
private: its pages are in the processor's cluster; on the SGI in its one memory) at the
``local`` latency, cross the cluster bus (counted in ``bus_lines``, so the queueing sees
them) and pay its wait.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import OptionsError

__all__ = ["TRACE_RAY", "StackTraffic"]


@dataclass(frozen=True)
class StackTraffic:
    """Stack loads per ray, per walk iteration (a descent or a box step), per sample
    position and per interpolated sample (:data:`TRACE_RAY`)."""

    ray: float = 44.9
    walk: float = 22.3
    position: float = 3.0
    sample: float = 20.7

    def __post_init__(self):
        for k in ("ray", "walk", "position", "sample"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise OptionsError(f"stack loads per {k} {v!r}: a finite number, >= 0")

    def loads(self, rays, walk: dict, samples):
        """Stack loads of work with these counts, unrounded: ``rays`` and ``samples`` and the
        walk's ``descents``, ``box_steps``, ``positions`` (:data:`dashsim.walk.WALK_UNITS`),
        scalars or arrays alike."""
        iterations = walk["descents"] + walk["box_steps"]
        return self.ray * rays + self.walk * iterations + self.position * walk["positions"] + self.sample * samples


TRACE_RAY = StackTraffic()
