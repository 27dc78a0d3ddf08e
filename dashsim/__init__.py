"""dashsim: P simulated Stanford DASH processors rendering one volume-rendering frame.

A pure-Python, logical-time simulator (cycles of a 33 MHz R3000) of Nieh & Levoy (1992)'s
parallel ray tracer: the paper's task-queue image partitioning with tile stealing, the
static and central-queue schemes it is compared with, the frame's phases and barriers,
the corner-pixel protocol of adaptive sampling across processors, a compute cost
model fitted to the paper's times, and DASH's memory hierarchy (caches, directory, page
placement) charging stall cycles from the frame's access traces.  It reads the renderer's per-tile
work (``TileWork`` or its ``.npz``) as plain NumPy and never imports jax or volren.

    >>> import dashsim
    >>> work = dashsim.synthetic_head()               # or dashsim.FrameWork.load("frame.npz")
    >>> r = dashsim.simulate(work, P=48, scheme="task-queue")
    >>> r.frame_ms, r.speedup, r.load()

With a record that has access traces (``volren render ... --work FRAME.npz --accesses``),
the memory model charges each tile's (adaptive: each ray's) stalls in the schedule:

    >>> r = dashsim.simulate(dashsim.FrameWork.load("frame.npz"), 48, memory=dashsim.DashMemory("dash"))
    >>> r.shares(), r.memory.levels(), dashsim.overhead.table3(work)

Adaptive frames replay the paper's corner-pixel protocol (wait queues, busy waiting) from
the renderer's ``AdaptiveTrace`` record and the rule it was rendered with:

    >>> aw = dashsim.AdaptiveWork.load("trace.npz", threshold=16, compare=">")
    >>> r = dashsim.simulate(aw, P=48, scheme="task-queue")
    >>> r.adaptive.wait_entries.sum(), r.adaptive.shared_corners, r.adaptive.pixel_owner
"""

from . import overhead
from .accesses import AccessTrace
from .adaptive_work import AdaptiveRule, AdaptiveWork, load_work
from .calibration import fit_with_memory
from .costs import Costs, default_costs, fit, fit_tilework, paper_cases, paper_target_cycles
from .engine import Barrier, Environment, Event, Lock
from .experiment import PAPER_P, Sweep, sweep
from .frame import sequential_cycles, sequential_parts, simulate
from .machine import Machine, check_processors
from .memory import DashMemory, MemoryStats, memory_model
from .partition import SCHEMES, block_grid, blocks, get_scheme, interleaved, split
from .queueing import with_queueing
from .results import AdaptiveResult, FrameResult, shared_corners
from .stall import NoStall
from .work import FrameWork, synthetic_head

__all__ = [
    "AdaptiveResult",
    "AdaptiveRule",
    "AdaptiveWork",
    "load_work",
    "Barrier",
    "Costs",
    "Environment",
    "Event",
    "FrameResult",
    "FrameWork",
    "Lock",
    "Machine",
    "AccessTrace",
    "DashMemory",
    "MemoryStats",
    "NoStall",
    "PAPER_P",
    "SCHEMES",
    "Sweep",
    "block_grid",
    "blocks",
    "check_processors",
    "default_costs",
    "fit",
    "fit_tilework",
    "get_scheme",
    "interleaved",
    "paper_cases",
    "paper_target_cycles",
    "sequential_cycles",
    "shared_corners",
    "simulate",
    "split",
    "sweep",
    "synthetic_head",
    "memory_model",
    "overhead",
    "with_queueing",
    "fit_with_memory",
    "sequential_parts",
]
