"""DASH's memory model: the memory stall cycles of each piece of work, from the frame's access trace.

A model of the contract in :mod:`dashsim.stall` (the hook the frame simulation calls):
:class:`DashMemory` is DASH's hierarchy (:mod:`dashsim.caches`: direct-mapped 64 KB L1 and
256 KB L2 per processor, 16-byte lines, snooping within a cluster, a directory per cluster
memory, the latencies of :class:`dashsim.machine.Machine`) over the frame's access trace
(:mod:`dashsim.accesses`) and page placement (:mod:`dashsim.placement`).  Its modes:

``dash``         caches on, pages interleaved over the clusters in use (the paper's set-up);
``no-cache``     every access goes to memory (the paper's 23x-speedup experiment; its
                 baseline is the SGI without caching too);
``one-cluster``  caches on, every page on cluster 0, with the queueing model below.

The trace's reads are first moved to where the modelled program keeps its arrays
(``layout``, :mod:`dashsim.layout`): SPLASH volrend's own allocation by default, in which
each processor reads its own copy of the depth-cueing table, homed in its cluster.

What each piece of work accesses: a tile, each of its
rays in the record's order, each ray's reads then its pixel write; an adaptive ray, the
same and its pixel-state write; a region decision, each corner's state and value; the
shading phase, processor p writes its run of table entries (the same contiguous runs the
frame gives it), which invalidates every other copy of those lines (so in the next frame
every reader misses on them); interpolation, processor p reads the traced pixels in the
span of its run of untraced pixels and writes those.  The task-queue words and locks are
in the layout, but their cost stays the scheduler's synchronization charge
(:mod:`dashsim.partition`); they are not replayed through the caches.

The mechanisms, each switchable and described in docs/simulator.md ("The memory model's
mechanisms"): the R3000's TLB (``tlb``, :mod:`dashsim.tlb`; per processor, each refill's
page-table entry read through the caches), the first-level cache's write buffer
(``write_buffer``, :mod:`dashsim.caches`), caches indexed by physical address through the
page placement (``index``, :func:`dashsim.placement.frame_ids`), without caches
optionally the program's stack loads (``stack``, :mod:`dashsim.stack_traffic`), and the one declared stall
parameter (``hidden_misses``, :func:`dashsim.calibration.calibrate_hidden_misses`).

``keep=True`` keeps the caches from one frame to the next (a rotation sequence, Fig. 7;
the model's own state carries over as long as the machine and the layout stay the same);
``keep=False`` starts every frame with empty caches (the paper's flushed caches).

Queueing (``one-cluster``, or ``contention=True``): the waits on the cluster buses and mesh
ports that :mod:`dashsim.queueing` sets from a frame's utilisations (``bus_wait``, ``mesh_wait``).
"""

from __future__ import annotations

import numpy as np

from . import caches as C
from .accesses import AccessTrace
from .errors import OptionsError, RecordError
from .layout import DEFAULT_LAYOUT, LAYOUTS, relocate
from .memory_stats import MemoryStats
from .partition import split
from .placement import frame_ids, page_homes
from .sample_charges import SampleCharges
from .stack_traffic import TRACE_RAY, StackTraffic
from .stall import NoStall
from .tlb import PTE_BYTES, R3000, TLB
from .tlb_charges import TLBCharges

MODES = ("dash", "no-cache", "one-cluster")
INDEXES = ("virtual", "physical")
DASH_CLUSTERS = 12  # clusters built (48 processors); a 64-processor machine has 16
SMALL_BATCH = 24  # batches this short go through the one-at-a-time model (faster in Python)


class DashMemory(TLBCharges, SampleCharges):
    """DASH's memory hierarchy over the frame's access trace; see the module docstring."""

    results: dict[tuple, tuple]  # a baseline model's sequential frames (set by baseline(); dashsim.frame._baseline)

    def __init__(
        self,
        mode: str = "dash",
        keep: bool = False,
        page_bytes: int | None = None,
        contention: bool | None = None,
        layout: str = DEFAULT_LAYOUT,
        tlb: TLB | bool | None = True,
        hidden_misses: float = 0.0,
        write_buffer: C.WriteBuffer | bool | None = True,
        index: str = "physical",
        stack: StackTraffic | bool | None = False,
    ):
        if mode not in MODES:
            raise OptionsError(f"memory mode {mode!r}: choose from {MODES}")
        if index not in INDEXES:
            raise OptionsError(f"cache index {index!r}: choose from {INDEXES}")
        self.index = index
        if layout not in LAYOUTS:
            raise OptionsError(f"layout {layout!r}: choose from {LAYOUTS}")
        self.mode = mode
        self.layout = layout
        self.tlb = R3000 if tlb is True else (tlb or None)
        if self.tlb is not None and not isinstance(self.tlb, TLB):
            raise OptionsError(f"tlb: True, False or a dashsim.tlb.TLB, not {tlb!r}")
        self.keep = bool(keep)
        self.write_buffer = C.DASH_WRITE_BUFFER if write_buffer is True else (write_buffer or None)
        if self.write_buffer is not None and not isinstance(self.write_buffer, C.WriteBuffer):
            raise OptionsError(f"write_buffer: True, False or a dashsim.caches.WriteBuffer, not {write_buffer!r}")
        self.stack = TRACE_RAY if stack is True else (stack or None)
        if self.stack is not None and not isinstance(self.stack, StackTraffic):
            raise OptionsError(f"stack: True, False or a dashsim.stack_traffic.StackTraffic, not {stack!r}")
        hm = float(hidden_misses)
        if not np.isfinite(hm) or hm < 0:
            raise OptionsError(f"hidden_misses {hidden_misses!r}: a finite number of misses per sample, >= 0")
        self.hidden_misses = hm
        self.page_bytes = page_bytes
        self.contention = (mode == "one-cluster") if contention is None else bool(contention)
        self.caches: C.Caches | None = None
        self._phys: tuple[np.ndarray, int] | None = None  # physical index: (page id per virtual page, lines per page)
        self._key: tuple | None = None
        self._priv: tuple[int, int, int] | None = None  # (first line, end line, stride in lines) of the private arrays
        self.bus_wait: np.ndarray | None = None  # per-transfer waits (cycles) set by with_queueing
        self.mesh_wait: np.ndarray | None = None
        self._baseline_model: DashMemory | None = None

    def __repr__(self):
        tlb = "" if self.tlb == R3000 else f", tlb={self.tlb!r}"
        hm = f", hidden_misses={self.hidden_misses:g}" if self.hidden_misses else ""
        wb = "" if self.write_buffer == C.DASH_WRITE_BUFFER else f", write_buffer={self.write_buffer!r}"
        ix = "" if self.index == "physical" else f", index={self.index!r}"
        st = "" if self.stack is None else f", stack={self.stack!r}"
        return f"DashMemory({self.mode!r}, keep={self.keep}, layout={self.layout!r}{tlb}{hm}{wb}{ix}{st})"

    def baseline(self) -> DashMemory:
        """The SGI 4D/320 of the same mode, a separate model (caches, state, counts)."""
        if self._baseline_model is None:
            self._baseline_model = DashMemory(
                self.mode,
                keep=False,
                page_bytes=self.page_bytes,
                contention=False,
                layout=self.layout,
                tlb=self.tlb or False,
                hidden_misses=self.hidden_misses,
                write_buffer=self.write_buffer or False,
                index=self.index,
                stack=self.stack or False,
            )
            self._baseline_model.results = {}  # sequential frames already run (dashsim.frame._baseline)
        return self._baseline_model

    # -- frame set-up ----------------------------------------------------------------------
    def start_frame(self, machine, work) -> None:
        trace = AccessTrace.load(getattr(work, "accesses", None))
        if trace is None:
            raise RecordError(
                f"the frame {getattr(work, 'name', '') or ''!s} has no access trace, which the "
                "memory model needs: write its record with 'volren render ... --work FRAME.npz "
                "--accesses'".replace("frame  has", "frame has")
            )
        trace = relocate(trace, self.layout)
        line = int(machine.line_bytes)
        page = int(self.page_bytes or machine.page_bytes)
        lay = trace.layout
        priv = lay.private_span
        # the same arrays at the same places: a new frame of the same scene keeps its caches
        key = (
            machine,
            lay.names,
            tuple(lay.base.tolist()),
            tuple(lay.nbytes.tolist()),
            line,
            page,
            self.mode,
            self.layout,
            self.write_buffer,
            self.tlb,
            self.index,
        )
        if self.caches is None or key != self._key or not self.keep:
            total = lay.total_bytes
            clusters = machine.clusters
            # a DASH run of any P may spill pages to the machine's idle clusters (the head's
            # 58 MB does not fit in one); the SGI baseline has its one memory only
            built = max(DASH_CLUSTERS, clusters) if machine.parallel else clusters
            homes = page_homes(
                total, page, clusters, built, machine.usable_memory_bytes, one_cluster=self.mode == "one-cluster"
            )
            nlines = -(-total // line)
            line_home = homes[(np.arange(nlines, dtype=np.int64) * line) // page]
            self._priv = None
            if priv is not None:  # every processor's copy of the private arrays, in its own cluster
                if priv[0] % line or lay.private_stride % line or priv[0] < total:
                    raise RecordError("layout: private arrays must start on a line, after the shared ones")
                lo, stride = priv[0] // line, lay.private_stride // line
                hi = -(-priv[1] // line)
                if hi - lo > stride:
                    raise RecordError("layout: the private arrays exceed their stride")
                full = np.zeros(lo + machine.P * stride, np.int16)
                full[:nlines] = line_home
                for q in range(machine.P):
                    full[lo + q * stride : lo + (q + 1) * stride] = machine.cluster_of(q)
                line_home = full
                self._priv = (lo, hi, stride)
            self._pt_line = None
            if self.tlb is not None and self.tlb.pte == "cached":
                # the page table after everything, from a page boundary, homed on cluster 0
                pt_base = -(-len(line_home) * line // page) * page
                vpages = -(-len(line_home) * line // self.tlb.page_bytes)
                pt_lines = -(-(pt_base + vpages * PTE_BYTES) // line)
                ext = np.zeros(pt_lines, np.int16)
                ext[: len(line_home)] = line_home
                line_home = ext
                self._pt_line = (pt_base, line)
            # a line longer than the latencies' 16 bytes crosses the bus longer; without caches a
            # read fetches its word, not a line
            fill = machine.fill_cycles if self.mode != "no-cache" else 0
            lat = dict(
                l1_hit=machine.l1_hit,
                l2_hit=machine.l2_hit,
                local=machine.local + fill,
                home=machine.home + fill,
                remote_dirty=machine.remote_dirty + fill,
            )
            self._phys = None
            cache_home = line_home
            if self.index == "physical":
                per = page // line
                pages_ = -(-len(line_home) // per)
                ph = np.zeros(pages_ * per, np.int16)
                ph[: len(line_home)] = line_home
                ids = frame_ids(ph[::per], machine.cluster_memory_bytes // page, max(1, machine.l2_bytes // page))
                cache_home = np.zeros((int(ids.max()) + 1) * per, np.int16)
                cache_home[(ids[:, None] * per + np.arange(per)).ravel()] = ph
                self._phys = (ids, per)
            self.caches = C.Caches(
                machine.P,
                machine.cluster_size,
                machine.l1_bytes // line,
                machine.l2_bytes // line,
                cache_home,
                lat,
                enabled=self.mode != "no-cache",
                write_buffer=self.write_buffer,
            )
            # a hidden miss's latency per processor: local for the share of the shared
            # arrays' lines homed in its cluster, the home cluster's beyond
            near = np.bincount(line_home[:nlines], minlength=max(clusters, DASH_CLUSTERS)) / max(1, nlines)
            self._hidden_lat = [
                float(near[machine.cluster_of(q)] * lat["local"] + (1 - near[machine.cluster_of(q)]) * lat["home"])
                for q in range(machine.P)
            ]
            self._key = key
            # per processor its TLB's pages, most recent first
            self._tlb_state: list[list] = [[] for _ in range(machine.P)]
        cs = self.caches
        cs.bus_lines[:] = 0
        cs.mesh_lines[:] = 0
        cs.wb_stall[:] = 0
        if self.contention and self.bus_wait is not None and self.mesh_wait is not None:
            cs.bus_wait[:] = self.bus_wait[: len(cs.bus_wait)]
            cs.mesh_wait[:] = self.mesh_wait[: len(cs.mesh_wait)]
        else:
            cs.bus_wait[:] = 0
            cs.mesh_wait[:] = 0
        self.machine, self.work, self.trace, self.line = machine, work, trace, line
        self.lines, self.is_write, self.ray_off = trace.streams(line)
        grid = work.grid
        self.ntiles = grid[0] * grid[1]
        self.grid = grid
        self.t_off: list | None = None  # the tiles' streams, made on the first tile_stall (not used by adaptive frames)
        self._tile = work.tile
        npix = trace.width * trace.height
        self.ray_of = np.full(npix, -1, np.int64)
        self.ray_of[trace.pixel] = np.arange(trace.rays)
        self.ray_of_list = self.ray_of.tolist()
        self.state_base = lay.span("pixel_state")[0]
        lo, hi = lay.span("image")
        self.image_base, self.bpp = lo, max(1, (hi - lo) // max(1, npix))
        self.shade_base = lay.span("shading")[0]
        P = machine.P
        self.per_tile = np.zeros((self.ntiles, C.NCOUNTS), np.int64)
        self.tile_stall_ = np.zeros(self.ntiles, np.int64)
        self.per_proc = np.zeros((P, C.NCOUNTS), np.int64)
        self.proc_stall = np.zeros(P, np.int64)
        self.tile_tlb = np.zeros(self.ntiles, np.int64)
        self.proc_tlb = np.zeros(P, np.int64)
        self.proc_hidden = np.zeros(P, np.int64)
        self.proc_stack = np.zeros(P, np.int64)
        # with stack=True and no caches, the program's stack loads go to local memory too
        self._stack = self.stack if self.mode == "no-cache" else None
        # per-unit charges (hidden misses; the stack without caches): each tile's and ray's
        # samples and stack loads, looked up on the first charge
        self._tile_samples = None
        self._ray_samples = None
        self._tile_stack = None
        self._ray_stack = None
        self._entries = int(work.shading_entries)
        self._traced = np.zeros(npix, bool)
        self._traced[trace.pixel] = True

    def _tile_streams(self, tile: int) -> None:
        """The rays' streams grouped by scheduling tile, in scan-line order within a tile as
        the program traces them (volren's records are already so for their own tile; a
        record of smaller tiles scheduled at a larger one is reordered to match)."""
        got = self.trace._cache.get(("tiles", self.line, tile))
        if got is None:
            tr = self.trace
            px, py = tr.pixel % tr.width, tr.pixel // tr.width
            tiles_x = -(-tr.width // tile)
            t_of = (py // tile) * tiles_x + px // tile
            order = np.lexsort((px, py, t_of))
            seg = np.diff(self.ray_off)[order]
            starts = self.ray_off[:-1][order]
            total = int(seg.sum())
            idx = np.repeat(starts - np.concatenate([[0], np.cumsum(seg)[:-1]]), seg) + np.arange(total)
            per_tile = np.bincount(t_of, weights=seg, minlength=self.ntiles).astype(np.int64)
            off = np.concatenate([[0], np.cumsum(per_tile)]).astype(np.int64)
            got = self.trace._cache[("tiles", self.line, tile)] = (self.lines[idx], self.is_write[idx], off.tolist())
        self.t_lines, self.t_write, self.t_off = got

    # -- serving accesses --------------------------------------------------------------------
    def _serve(self, p, x, w, tile=-1) -> int:
        cs = self.caches
        assert cs is not None, "start_frame first"
        if self._priv is not None and p:  # processor p reads its own copy of the private arrays
            lo, hi, stride = self._priv
            m = (x >= lo) & (x < hi)
            if m.any():
                x = x + m * (p * stride)
        if self._phys is not None:  # the lines of the pages' frames
            ids, per = self._phys
            x = ids[x // per] * per + x % per
        if len(x) < SMALL_BATCH:
            counts, stall = cs.access_slow(p, x, w)
        else:
            counts, stall = cs.access(p, x, w)
        self.per_proc[p] += counts
        self.proc_stall[p] += stall
        if tile >= 0:
            self.per_tile[tile] += counts
            self.tile_stall_[tile] += stall
        return int(stall)

    def _with_pte(self, p, tile, kind, seg, lines, off, x, w) -> int:
        """Serve a batch ``x, w`` and its TLB refills: the page-table entries' reads (lines
        beyond the private arrays, so never moved to a processor's copy) after its own."""
        stall = 0
        if self.tlb is not None:
            stall, pte = self._tlb(self.tlb, p, tile, kind, seg, lines, off)
            if pte is not None:
                x = np.concatenate([x, pte])
                w = np.concatenate([w, np.zeros(len(pte), bool)])
        return stall + self._serve(p, x, w, tile)

    def tile_stall(self, p: int, tile: int) -> int:
        if self.t_off is None:
            self._tile_streams(self._tile)
        assert self.t_off is not None
        a, b = self.t_off[tile], self.t_off[tile + 1]
        stall = self._with_pte(p, tile, "tiles", tile, self.t_lines, self.t_off, self.t_lines[a:b], self.t_write[a:b])
        return stall + self._tile_unit_stall(p, tile)

    def _tile_of_pixel(self, pixel: int) -> int:
        w = self.trace.width
        T = self.work.tile
        return (pixel // w // T) * self.grid[1] + (pixel % w) // T

    def _ray_streams(self):
        """Per ray its stream and then its pixel-state write (the adaptive protocol's rays)."""
        got = self.trace._cache.get(("rays", self.line))
        if got is None:
            R = self.trace.rays
            off = self.ray_off + np.arange(R + 1)
            n = int(off[-1])
            spos = off[1:] - 1
            keep = np.ones(n, bool)
            keep[spos] = False
            lines = np.empty(n, np.int64)
            lines[keep] = self.lines
            lines[spos] = (self.state_base + self.trace.pixel) // self.line
            w = np.ones(n, bool)
            w[keep] = self.is_write
            got = self.trace._cache[("rays", self.line)] = (lines, w, off.tolist())
        return got

    def ray_stall(self, p: int, pixel: int) -> int:
        r = self.ray_of_list[pixel]
        if r < 0:
            raise RecordError(f"pixel {pixel} is traced but the access trace has no ray for it")
        lines, w, off = self._ray_streams()
        a, b = off[r], off[r + 1]
        tile = self._tile_of_pixel(pixel)
        stall = self._with_pte(p, tile, "rays", r, lines, off, lines[a:b], w[a:b])
        return stall + self._ray_unit_stall(p, tile, r)

    def pixel_stall(self, p: int, pixels) -> int:
        pix = np.asarray(pixels, np.int64)
        x = np.empty(2 * len(pix), np.int64)
        x[0::2] = (self.state_base + pix) // self.line
        x[1::2] = (self.image_base + self.bpp * pix) // self.line
        return self._serve(p, x, np.zeros(len(x), bool), self._tile_of_pixel(int(pix[0])) if len(pix) else -1)

    def phase_stall(self, p: int, phase: str, units: int) -> int:
        P = self.machine.P
        if phase == "shade":
            b = split(self._entries, P)
            e = np.arange(b[p], b[p + 1], dtype=np.int64)
            x = (self.shade_base + e) // self.line
            return self._serve(p, x, np.ones(len(x), bool))
        if phase == "interp":
            todo = np.flatnonzero(~self._traced)
            b = split(len(todo), P)
            mine = todo[b[p] : b[p + 1]]
            if not len(mine):
                return 0
            span = np.arange(mine[0], mine[-1] + 1)
            known = span[self._traced[span]]
            x = np.concatenate(
                [(self.image_base + self.bpp * known) // self.line, (self.image_base + self.bpp * mine) // self.line]
            )
            w = np.concatenate([np.zeros(len(known), bool), np.ones(len(mine), bool)])
            return self._serve(p, x, w)
        raise ValueError(f"unknown phase {phase!r}")

    def stats(self) -> MemoryStats:
        cs = self.caches
        assert cs is not None, "start_frame first"
        return MemoryStats(
            self.mode,
            self.line,
            int(self.page_bytes or self.machine.page_bytes),
            C.COUNT_NAMES,
            self.per_tile.copy(),
            self.tile_stall_.copy(),
            self.per_proc.copy(),
            self.proc_stall.copy(),
            cs.cluster_of.copy(),
            cs.bus_lines.copy(),
            cs.mesh_lines.copy(),
            cs.bus_wait.copy(),
            cs.mesh_wait.copy(),
            None if self.tlb is None else self.tile_tlb.copy(),
            None if self.tlb is None else self.proc_tlb.copy(),
            self.proc_hidden.copy() if self.hidden_misses else None,
            cs.wb_stall.copy() if self.write_buffer is not None else None,
            self.proc_stack.copy() if self._stack is not None else None,
        )


def memory_model(
    mode: str | None,
    keep: bool = False,
    page_bytes: int | None = None,
    layout: str = DEFAULT_LAYOUT,
    tlb: TLB | bool | None = True,
    hidden_misses: float = 0.0,
    write_buffer: C.WriteBuffer | bool | None = True,
    index: str = "physical",
    stack: StackTraffic | bool | None = False,
):
    """``"none"`` (or None) -> :class:`NoStall`; ``dash``, ``no-cache``, ``one-cluster`` -> :class:`DashMemory`
    over the arrays placed as ``layout`` says (:mod:`dashsim.layout`)."""
    if mode in (None, "none"):
        return NoStall()
    return DashMemory(
        mode,
        keep=keep,
        page_bytes=page_bytes,
        layout=layout,
        tlb=tlb,
        hidden_misses=hidden_misses,
        write_buffer=write_buffer,
        index=index,
        stack=stack,
    )
