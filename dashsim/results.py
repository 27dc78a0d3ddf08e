"""What one simulated frame produced: per-processor time, tile ownership, speedups, plots.

Contract
--------
:class:`FrameResult` holds plain NumPy arrays (no references to the live simulation):

* per processor, shape (P,) int64 cycles, the time categories (:data:`CATEGORY_NAMES`):
  ``busy`` (compute, the cost model), ``stall`` (the memory model), ``sync`` (lock access and waiting, mid-frame
  barriers, busy waits) and ``idle`` (waiting at the frame-end barrier: the load
  imbalance).  For every processor ``busy + stall + sync + idle == frame_cycles``.  The
  paper's Table 3 "idle synchronization" is ``sync + idle``.  ``lock_wait`` is the part
  of ``sync`` spent waiting for a lock another processor held, ``barrier_wait`` the part
  spent in mid-frame barriers (after shading; after tracing in adaptive frames).
* per tile, shape (tiles_y, tiles_x): ``owner`` (processor that traced it: the paper's
  Figure 1), ``initial_owner`` (the scheme's assignment; -1 for the central queue),
  ``visits`` (times traced: 1 everywhere), ``tile_start``/``tile_end`` cycles.
* adaptive frames replayed with the corner-pixel protocol (``adaptive_protocol`` True):
  ``adaptive`` is an :class:`AdaptiveResult` (made by :mod:`dashsim.protocol`) -- per
  processor the wait-queue entries, busy waits and busy-wait cycles (part of ``sync``),
  early splits, rays; per pixel the processor that traced it and the traced pixels' colours; and
  ``shared_corners``, the corner pixels one processor traced and another used.
* ``baseline_cycles``: the sequential SGI 4D/320 frame (same CPU, no locks, no
  barriers, all memory local); ``speedup`` is baseline / frame.  ``speedup_over(r1)``
  compares with another result, e.g. P = 1 on DASH.
* ``segments`` (if recorded): per processor a list of ``(t0, t1, category, tile)``,
  contiguous from 0 to the processor's arrival at the frame barrier; ``log`` (if asked):
  ``(time, processor, what, arg)`` tuples in the order they happened.

Matplotlib is imported only by the plotting methods.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .errors import OptionsError

if TYPE_CHECKING:  # the types of the fields only (dashsim.protocol imports this module)
    from .adaptive_work import AdaptiveRule
    from .costs import Costs
    from .machine import Machine
    from .memory_stats import MemoryStats

# Time categories: indices into per-processor accounting and timeline segments, and their
# names (FrameResult's per-processor arrays).  Every cycle of a processor's frame is in
# exactly one: busy (compute, the cost model), stall (the memory model), sync (locks,
# mid-frame barriers, busy waits), idle (waiting at the frame-end barrier).
BUSY, STALL, SYNC, IDLE = 0, 1, 2, 3
CATEGORY_NAMES = ("busy", "stall", "sync", "idle")
CATEGORY_COLORS = {BUSY: "tab:green", STALL: "tab:red", SYNC: "tab:orange", IDLE: "lightgrey"}


@dataclass(eq=False)
class FrameResult:
    work_name: str
    scheme: str
    P: int
    machine: Machine
    costs: Costs
    tile: int
    image_shape: tuple
    frame_cycles: int
    busy: np.ndarray
    stall: np.ndarray
    sync: np.ndarray
    idle: np.ndarray
    lock_wait: np.ndarray
    barrier_wait: np.ndarray
    tiles: np.ndarray  # tiles traced per processor
    steals: np.ndarray  # tiles taken from another processor's queue
    accesses: np.ndarray  # queue accesses (takes and empty probes)
    owner: np.ndarray
    initial_owner: np.ndarray
    visits: np.ndarray
    tile_start: np.ndarray
    tile_end: np.ndarray
    baseline_cycles: int
    events: int
    wall_s: float
    adaptive_protocol: bool = False  # True when the corner-pixel protocol ran (dashsim.protocol)
    adaptive: AdaptiveResult | None = None  # the corner-pixel protocol's, of an adaptive frame
    segments: list | None = None
    log: list | None = None
    memory: MemoryStats | None = None  # dashsim.memory.MemoryStats of the frame (None without a memory model)
    extra: dict = field(default_factory=dict)

    # -- headline numbers --------------------------------------------------------------
    @property
    def frame_ms(self) -> float:
        return self.machine.ms(self.frame_cycles)

    @property
    def speedup(self) -> float:
        """Against the paper's baseline: one SGI 4D/320 processor running sequentially."""
        return self.baseline_cycles / self.frame_cycles

    def speedup_over(self, other: FrameResult) -> float:
        return other.frame_cycles / self.frame_cycles

    @property
    def work_cycles(self) -> int:
        return int(self.busy.sum())

    @property
    def processor_time(self) -> np.ndarray:
        """Per processor, its rendering time (Table 2): the frame less all barrier waiting.

        That is busy + stall + queue/lock synchronization (+ busy waits, once simulated).
        In a nonadaptive frame it is the time until the processor reached the frame
        barrier, less the (short) shading-barrier wait; in an adaptive frame it also
        excludes the wait before interpolation, where the tracing imbalance shows.
        """
        return self.frame_cycles - self.idle - self.barrier_wait

    def load(self) -> dict:
        """Table 2: min, max, max - min of per-processor times (ms), and (max - min) / max."""
        t = self.processor_time
        ms = self.machine.ms
        return {
            "min_ms": ms(int(t.min())),
            "max_ms": ms(int(t.max())),
            "variation_ms": ms(int(t.max() - t.min())),
            "variation": float((t.max() - t.min()) / t.max()) if t.max() else 0.0,
        }

    def breakdown(self) -> dict:
        """Fractions of all processors' time (P x frame) in each category; they sum to 1."""
        total = self.P * self.frame_cycles
        out = {name: float(getattr(self, name).sum()) / total for name in CATEGORY_NAMES}
        out["sync_idle"] = out["sync"] + out["idle"]  # the paper's Table 3 row
        return out

    def check(self) -> None:
        """Raise AssertionError unless the accounting identities hold."""
        s = self.busy + self.stall + self.sync + self.idle
        assert np.all(s == self.frame_cycles), f"categories do not sum to the frame: {s}"
        assert np.all(self.visits == 1), "a tile was traced zero or several times"
        a = self.adaptive
        if a is not None:
            assert a.matches_serial, f"the protocol differs from the serial run: {a.problems}"
            assert a.trace_count.max(initial=0) <= 1, "a pixel was traced twice"
            assert np.all(a.busy_wait_cycles <= self.sync), "busy waiting exceeds synchronization"
            assert int(a.rays.sum()) == int(a.traced.sum())

    # -- adaptive sampling across processors -----------------------------------------
    def shared_corners(self, wmax: int = 4) -> int:
        """Corner pixels shared between processors.

        Adaptive frames (``adaptive`` set): the protocol's measured count, pixels traced by
        one processor and used in a region decision of another (``wmax`` is the frame's).
        Otherwise an estimate from the tile owners: regions are ``wmax`` pixels on a side,
        aligned to the tile grid, with corners on the lattice of multiples of ``wmax`` inside
        the image; a corner on a tile edge belongs to the regions of up to 4 tiles; counts
        corners whose tiles were traced by more than one processor: the pixels the adaptive
        protocol must communicate (few under task-queue blocks, many under interleaved or
        central schemes).
        """
        if self.adaptive is not None:
            return self.adaptive.shared_corners
        return shared_corners(self.owner, self.tile, self.image_shape, wmax)

    # -- export ------------------------------------------------------------------------
    def summary(self) -> dict:
        b = self.breakdown()
        return {
            "work": self.work_name,
            "scheme": self.scheme,
            "P": self.P,
            "tile": self.tile,
            "frame_cycles": int(self.frame_cycles),
            "frame_ms": self.frame_ms,
            "baseline_cycles": int(self.baseline_cycles),
            "speedup": self.speedup,
            **{k: b[k] for k in ("busy", "stall", "sync", "idle", "sync_idle")},
            "lock_wait_cycles": int(self.lock_wait.sum()),
            "steals": int(self.steals.sum()),
            "queue_accesses": int(self.accesses.sum()),
            **self.load(),
            "shared_corners": self.shared_corners() if self.tile % 4 == 0 else None,
            "adaptive_protocol": self.adaptive_protocol,
            **(self.adaptive.summary() if self.adaptive is not None else {}),
            "events": int(self.events),
            "wall_s": self.wall_s,
            "shares": self.shares(),
            **({"memory": self.memory.levels()} if self.memory is not None else {}),
        }

    def shares(self) -> dict:
        """The four time categories as fractions of the summed processor time (sum 1):
        ``compute`` (busy), ``memory_stall``, ``sync``, ``idle``."""
        b = self.breakdown()
        return {"compute": b["busy"], "memory_stall": b["stall"], "sync": b["sync"], "idle": b["idle"]}

    def to_dict(self) -> dict:
        """JSON-ready: the summary plus per-processor arrays and the owner map."""
        d = self.summary()
        for k in ("busy", "stall", "sync", "idle", "lock_wait", "barrier_wait", "tiles", "steals", "accesses"):
            d[k + "_per_processor"] = getattr(self, k).tolist()
        d["owner"] = self.owner.tolist()
        if self.adaptive is not None:
            for k in ("wait_entries", "busy_waits", "busy_wait_cycles", "early_splits", "rays"):
                d[k + "_per_processor"] = getattr(self.adaptive, k).tolist()
        if self.memory is not None:
            m = self.memory
            d["memory_per_processor"] = {k: m.per_processor[:, i].tolist() for i, k in enumerate(m.counts)}
            d["memory_per_cluster"] = {k: m.per_cluster(k).tolist() for k in m.counts}
            d["memory_mode"], d["line_bytes"], d["page_bytes"] = m.mode, m.line_bytes, m.page_bytes
        d.update({k: v for k, v in self.extra.items() if k == "queueing"})
        return d

    # -- pictures ----------------------------------------------------------------------
    def plot_owners(self, ax=None, show_blocks: bool = True):
        """The paper's Figure 1: which processor traced each tile; stolen tiles dotted."""
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots(figsize=(5, 5))
        P = self.P
        cmap = plt.get_cmap("tab20", 20)
        colors = cmap(np.arange(P) % 20)
        h, w = self.image_shape
        T = self.tile
        ax.imshow(
            colors[self.owner], extent=(0, self.owner.shape[1] * T, self.owner.shape[0] * T, 0), interpolation="nearest"
        )
        stolen = (self.initial_owner >= 0) & (self.owner != self.initial_owner)
        ys, xs = np.nonzero(stolen)
        ax.plot(xs * T + T / 2, ys * T + T / 2, "k.", ms=2)
        if show_blocks:
            own = self.initial_owner
            for a, b, horiz in ((own[1:, :], own[:-1, :], True), (own[:, 1:], own[:, :-1], False)):
                yy, xx = np.nonzero(a != b)
                for y, x in zip(yy, xx):
                    if horiz:
                        ax.plot([x * T, (x + 1) * T], [(y + 1) * T] * 2, "w-", lw=1)
                    else:
                        ax.plot([(x + 1) * T] * 2, [y * T, (y + 1) * T], "w-", lw=1)
        ax.set_xlim(0, w)
        ax.set_ylim(h, 0)
        ax.set_title(f"{self.scheme}, P={P}: tile owners (dots: stolen)")
        return ax

    def plot_timeline(self, ax=None):
        """Per-processor timeline of busy / stall / sync / idle (needs ``record=True``)."""
        import matplotlib.pyplot as plt
        from matplotlib.patches import Patch

        if self.segments is None:
            raise OptionsError("no segments: simulate with record=True")
        if ax is None:
            _, ax = plt.subplots(figsize=(9, max(2.5, 0.12 * self.P + 1)))
        ms = self.machine.ms
        for p, segs in enumerate(self.segments):
            runs_by_cat = _merge(segs)
            if self.idle[p]:
                runs_by_cat.setdefault(IDLE, []).append((self.frame_cycles - int(self.idle[p]), self.frame_cycles))
            for cat, runs in runs_by_cat.items():
                ax.broken_barh(
                    [(ms(a), ms(b - a)) for a, b in runs], (p - 0.4, 0.8), facecolors=CATEGORY_COLORS[cat], linewidth=0
                )
        ax.set_xlabel("time (ms)")
        ax.set_ylabel("processor")
        ax.set_ylim(self.P - 0.5, -0.5)
        ax.set_xlim(0, self.frame_ms)
        ax.legend(
            handles=[Patch(color=CATEGORY_COLORS[c], label=CATEGORY_NAMES[c]) for c in CATEGORY_COLORS],
            loc="upper left",
            bbox_to_anchor=(1.01, 1),
            fontsize="small",
        )
        ax.set_title(f"{self.scheme}, P={self.P}: {self.frame_ms:.1f} ms")
        return ax


def _merge(segs) -> dict:
    """Category -> list of (t0, t1) runs, adjacent segments of one category merged."""
    out: dict = {}
    last_cat, a, b = None, 0, 0
    for t0, t1, cat, _tile in segs:
        if cat == last_cat and t0 == b:
            b = t1
            continue
        if last_cat is not None and b > a:
            out.setdefault(last_cat, []).append((a, b))
        last_cat, a, b = cat, t0, t1
    if last_cat is not None and b > a:
        out.setdefault(last_cat, []).append((a, b))
    return out


def shared_corners(owner: np.ndarray, tile: int, image_shape, wmax: int = 4) -> int:
    """See :meth:`FrameResult.shared_corners`."""
    if tile % wmax:
        raise OptionsError(f"tile {tile} is not a multiple of wmax {wmax}")
    h, w = image_shape
    gy, gx = owner.shape
    Y, X = np.meshgrid(np.arange(0, h, wmax), np.arange(0, w, wmax), indexing="ij")
    ty_hi = np.minimum(Y // tile, gy - 1)
    tx_hi = np.minimum(X // tile, gx - 1)
    ty_lo = np.where((Y % tile == 0) & (Y > 0), Y // tile - 1, ty_hi)
    tx_lo = np.where((X % tile == 0) & (X > 0), X // tile - 1, tx_hi)
    o = owner[ty_hi, tx_hi]
    same = (o == owner[ty_hi, tx_lo]) & (o == owner[ty_lo, tx_hi]) & (o == owner[ty_lo, tx_lo])
    return int((~same).sum())


def check_picture_path(path, what: str = "picture") -> None:
    """Raise OptionsError unless matplotlib can write a picture to ``path`` (its extension
    names a format it has): to be called before the simulation, as the outputs are checked."""
    from pathlib import Path

    from matplotlib.backend_bases import FigureCanvasBase  # the formats savefig writes, any backend

    ext = Path(path).suffix.lower().lstrip(".")
    formats = FigureCanvasBase.get_supported_filetypes()
    if ext and ext not in formats:  # no extension: savefig writes its default format
        raise OptionsError(
            f"{what} {str(path)!r}: the extension {'.' + ext!r} names no "
            f"picture format; use one of {', '.join(sorted(formats))}"
        )


@dataclass(eq=False)
class AdaptiveResult:
    """What the corner-pixel protocol did in one frame (:mod:`dashsim.protocol`, which makes it)."""

    rule: AdaptiveRule
    wmax: int
    wait_entries: np.ndarray  # (P,) regions put into the wait queue
    busy_waits: np.ndarray  # (P,) pixels busy-waited for
    busy_wait_cycles: np.ndarray  # (P,) cycles spent busy waiting (part of sync)
    early_splits: np.ndarray  # (P,) splits decided with some corner still in progress
    rays: np.ndarray  # (P,) rays traced
    regions: np.ndarray  # (P,) regions decided
    pixel_owner: np.ndarray  # (h, w) processor that traced the pixel; -1 untraced
    trace_count: np.ndarray  # (h, w) times traced (0 or 1)
    colour: np.ndarray  # (h, w, 4) float32 traced pixels' colours, 0 elsewhere
    region_split: np.ndarray  # (R,) recomputed decisions, in the record's region order
    region_decider: np.ndarray  # (R,) processor that decided the region (-1: never examined)
    region_deferred: np.ndarray  # (R,) decided from the wait queue
    shared_corners: int  # pixels traced by one processor, used in a decision of another
    shared_uses: int  # (region, corner) uses of such pixels
    problems: list = field(default_factory=list)  # differences from the serial run (empty: equal)

    @property
    def traced(self) -> np.ndarray:
        """(h, w) bool: pixels the simulated processors traced."""
        return self.pixel_owner >= 0

    @property
    def matches_serial(self) -> bool:
        return not self.problems

    def summary(self) -> dict:
        return {
            "rays_traced": int(self.rays.sum()),
            "wait_queue_entries": int(self.wait_entries.sum()),
            "busy_waits": int(self.busy_waits.sum()),
            "busy_wait_cycles": int(self.busy_wait_cycles.sum()),
            "early_splits": int(self.early_splits.sum()),
            "shared_corners": self.shared_corners,
            "shared_corner_uses": self.shared_uses,
            "regions_deferred": int(self.region_deferred.sum()),
            "matches_serial": self.matches_serial,
            "rule": str(self.rule),
        }

    def plot_pixel_owners(self, ax=None):
        """Which processor traced each pixel (untraced pixels white)."""
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots(figsize=(5, 5))
        cmap = plt.get_cmap("tab20", 20)
        rgb = np.ones(self.pixel_owner.shape + (4,))
        t = self.traced
        rgb[t] = cmap(self.pixel_owner[t] % 20)
        ax.imshow(rgb, interpolation="nearest")
        ax.set_title("traced pixels by processor")
        return ax
