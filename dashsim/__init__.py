"""dashsim: P simulated Stanford DASH processors rendering one volume-rendering frame.

A pure-Python, logical-time simulator (cycles of a 33 MHz R3000) of Nieh & Levoy (1992)'s
parallel ray tracer: the paper's task-queue image partitioning with tile stealing, the
static and central-queue schemes it is compared with, the frame's phases and barriers,
and a compute cost model fitted to the paper's times.  It reads the renderer's per-tile
work (``TileWork`` or its ``.npz``) as plain NumPy and never imports jax or volren.

    >>> import dashsim
    >>> work = dashsim.synthetic_head()               # or dashsim.FrameWork.load("frame.npz")
    >>> r = dashsim.simulate(work, P=48, scheme="task-queue")
    >>> r.frame_ms, r.speedup, r.load()
"""

from .costs import Costs, default_costs, fit, fit_tilework, paper_cases, paper_target_cycles
from .engine import Barrier, Environment, Event, Lock
from .experiment import PAPER_P, Sweep, sweep
from .frame import sequential_cycles, simulate
from .machine import Machine, check_processors
from .memory import NoStall
from .partition import SCHEMES, block_grid, blocks, get_scheme, interleaved, split
from .results import FrameResult, shared_corners
from .work import FrameWork, synthetic_head

__all__ = [
    "Barrier", "Costs", "Environment", "Event", "FrameResult", "FrameWork", "Lock", "Machine",
    "NoStall", "PAPER_P", "SCHEMES", "Sweep", "block_grid", "blocks", "check_processors",
    "default_costs", "fit", "fit_tilework", "get_scheme", "interleaved", "paper_cases",
    "paper_target_cycles", "sequential_cycles", "shared_corners", "simulate", "split", "sweep",
    "synthetic_head",
]
