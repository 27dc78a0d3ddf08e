"""Sweeps over processor counts, schemes and frames, and the paper's tables from them.

Contract
--------
``sweep(works, P=PAPER_P, schemes=SCHEME_ORDER, ...) -> Sweep`` simulates every
combination (with a tqdm progress bar) and always includes P = 1 for each (frame,
scheme), so every result has its speedup over one DASH processor as well as over the
SGI baseline.  ``works`` is one frame or a ``{name: frame}`` dict (anything
``FrameWork.load`` takes, or an :class:`dashsim.adaptive_work.AdaptiveWork`: adaptive frames
replay the corner-pixel protocol).  A scheme may carry a tile size as ``"name:tile"`` (e.g.
``"static-interleaved:4"``, Table 2's 4 x 4), which must be a multiple of the record's.

``Sweep.table()`` is a Table 1 / Table 3-like text table (frame time, both speedups,
category shares); ``Sweep.load_table(P)`` the Table 2 load distribution;
``Sweep.adaptive_table(P)`` the corner-pixel protocol's figures per scheme (wait-queue
entries, busy waits, shared corners); ``Sweep.plot_speedups()`` the Figure 6 speedup curves.
"""

from __future__ import annotations

from dataclasses import dataclass

from .adaptive_work import AdaptiveWork, load_work
from .errors import OptionsError
from .frame import simulate
from .partition import ALIASES, SCHEMES
from .schema import MAX_IMAGE_SIDE
from .work import FrameWork

PAPER_P = (1, 2, 4, 8, 16, 32, 48, 64)
SCHEME_ORDER = ("task-queue", "static-contiguous", "static-interleaved", "central-queue")


def parse_scheme(spec: str) -> tuple[str, int | None]:
    """``"name"`` or ``"name:tile"`` -> (canonical name, tile or None)."""
    name, _, tile = str(spec).partition(":")
    name = ALIASES.get(name, name)
    if name not in SCHEMES:
        raise OptionsError(f"unknown scheme {spec!r}; choose from {sorted(SCHEMES)}")
    if not tile:
        return name, None
    # a tile side, as --tile: an integer, bounded as a record's (the coarsened grid is allocated)
    if not (tile.isascii() and tile.isdigit()) or not 1 <= int(tile) <= MAX_IMAGE_SIDE:
        raise OptionsError(
            f"scheme {spec!r}: the tile after ':' must be an integer from 1 to {MAX_IMAGE_SIDE}, got {tile!r}"
        )
    return name, int(tile)


@dataclass
class Sweep:
    results: list  # FrameResult, in run order
    reference: dict  # (work, scheme label) -> the P = 1 FrameResult

    @staticmethod
    def label(r) -> str:
        return f"{r.scheme}:{r.tile}"

    def get(self, work: str, scheme: str, P: int):
        for r in self.results:
            if r.work_name == work and (self.label(r) == scheme or r.scheme == scheme) and r.P == P:
                return r
        raise KeyError((work, scheme, P))

    def speedup_p1(self, r) -> float:
        return r.speedup_over(self.reference[(r.work_name, self.label(r))])

    def rows(self) -> list[dict]:
        out = []
        for r in self.results:
            d = r.summary()
            d["scheme"] = self.label(r)
            d["speedup_p1"] = self.speedup_p1(r)
            out.append(d)
        return out

    def table(self) -> str:
        head = (
            f"{'work':22s} {'scheme':22s} {'P':>3s} {'frame ms':>9s} {'spd SGI':>7s} {'spd P1':>7s} "
            f"{'busy%':>6s} {'stall%':>6s} {'sync%':>6s} {'idle%':>6s} {'lockwait':>9s} "
            f"{'steals':>6s} {'var%':>5s}"
        )
        lines = [head, "-" * len(head)]
        for d in self.rows():
            lines.append(
                f"{d['work'][:22]:22s} {d['scheme'][:22]:22s} {d['P']:3d} {d['frame_ms']:9.2f} "
                f"{d['speedup']:7.2f} {d['speedup_p1']:7.2f} {100 * d['busy']:6.1f} "
                f"{100 * d['stall']:6.1f} {100 * d['sync']:6.2f} {100 * d['idle']:6.2f} "
                f"{d['lock_wait_cycles']:9d} {d['steals']:6d} {100 * d['variation']:5.1f}"
            )
        return "\n".join(lines)

    def load_table(self, P: int = 48) -> str:
        """Table 2: per-processor time range and variation at P processors."""
        lines = [
            f"load distribution, {P} processors (per-processor rendering time: all but barrier waits)",
            f"{'work':22s} {'scheme':22s} {'min-max ms':>17s} {'variation ms':>12s} {'(rel)':>6s}",
        ]
        for r in self.results:
            if r.P != P:
                continue
            ld = r.load()
            lines.append(
                f"{r.work_name[:22]:22s} {self.label(r)[:22]:22s} "
                f"{ld['min_ms']:7.1f} - {ld['max_ms']:7.1f} {ld['variation_ms']:12.2f} "
                f"{100 * ld['variation']:5.1f}%"
            )
        return "\n".join(lines)

    def adaptive_table(self, P: int = 48) -> str:
        """Per adaptive frame and scheme at P: what the corner-pixel protocol did."""
        lines = [
            f"adaptive sampling across {P} processors (corner-pixel protocol)",
            f"{'work':22s} {'scheme':22s} {'rays':>7s} {'waitq':>6s} {'early':>6s} {'spins':>6s} "
            f"{'spin cyc':>9s} {'shared':>7s} {'uses':>7s} {'serial?':>7s}",
        ]
        for r in self.results:
            a = r.adaptive
            if r.P != P or a is None:
                continue
            d = a.summary()
            lines.append(
                f"{r.work_name[:22]:22s} {self.label(r)[:22]:22s} {d['rays_traced']:7d} "
                f"{d['wait_queue_entries']:6d} {d['early_splits']:6d} {d['busy_waits']:6d} "
                f"{d['busy_wait_cycles']:9d} {d['shared_corners']:7d} {d['shared_corner_uses']:7d} "
                f"{'yes' if d['matches_serial'] else 'NO':>7s}"
            )
        return "\n".join(lines)

    def plot_speedups(self, ax=None, work: str | None = None):
        """Figure 6: speedup over the SGI baseline against P, one curve per scheme."""
        import matplotlib.pyplot as plt

        if ax is None:
            _, ax = plt.subplots(figsize=(5, 4))
        curves: dict = {}
        for r in self.results:
            if work is None or r.work_name == work:
                curves.setdefault((r.work_name, self.label(r)), []).append((r.P, r.speedup))
        top = 1
        for (w, s), pts in curves.items():
            pts.sort()
            ax.plot([p for p, _ in pts], [v for _, v in pts], "o-", ms=3, label=f"{w} {s}")
            top = max(top, pts[-1][0])
        ax.plot([0, top], [0, top], "k:", lw=0.8, label="linear")
        ax.set_xlabel("processors")
        ax.set_ylabel("speedup over SGI 4D/320")
        ax.legend(fontsize="x-small")
        return ax


def _load(w):
    """A FrameWork or AdaptiveWork as given, else a TileWork or AdaptiveTrace record (its
    rule then defaults to the paper's: difference > 16; load one with another rule first)."""
    return load_work(w)


def named(w, name: str):
    """The frame ``w`` (anything :func:`_load` takes) under the name ``name``."""
    fw = _load(w)
    if fw.name == name:
        return fw
    if isinstance(fw, AdaptiveWork):
        return fw.renamed(name)
    return FrameWork(fw.tile, fw.image_shape, fw.counts, fw.shading_entries, fw.cycles, name, fw.accesses)


def sweep(
    works,
    P=PAPER_P,
    schemes=SCHEME_ORDER,
    *,
    costs=None,
    memory=None,
    progress: bool = True,
    record: bool = False,
    pool=None,
) -> Sweep:
    """Simulate every (frame, scheme, P); see the module docstring.

    ``pool`` (a :class:`dashsim.cluster.Pool`) runs the simulations on Dask workers, in the
    same order and with the same results: ``works`` is then ``{name: dashsim.cluster.Load}``
    (each worker loads the frame itself, under that name) and ``memory`` a ``Load`` of the
    model too (one per worker process, as the serial sweep shares one)."""
    from tqdm import tqdm

    if not isinstance(works, dict):
        fw = _load(works)
        works = {fw.name or "frame": fw}
    frames = works if pool is not None else {name: named(w, name) for name, w in works.items()}
    specs = [parse_scheme(s) for s in schemes]
    asked = {int(p) for p in P}
    Ps = sorted(asked | {1})  # P = 1 always runs: it is every speedup_p1's reference
    jobs = [(n, s, t, p) for n in frames for s, t in specs for p in Ps]
    results, reference = [], {}
    if pool is None:
        done = (
            simulate(frames[name], p, scheme, costs=costs, memory=memory, tile=tile, record=record)
            for name, scheme, tile, p in tqdm(jobs, desc="dashsim sweep", unit="frame", disable=not progress)
        )
    else:
        done = pool.map(
            [(_simulate, frames[name], p, scheme, costs, memory, tile, record) for name, scheme, tile, p in jobs],
            desc="dashsim sweep",
            unit="frame",
            progress=progress,
        )
    for (name, _, _, p), r in zip(jobs, done):
        if p == 1:
            reference[(name, Sweep.label(r))] = r
        if p in asked:
            results.append(r)
    return Sweep(results, reference)


def _simulate(work, P, scheme, costs, memory, tile, record):
    """One job of a sweep on a Dask worker (:func:`dashsim.cluster.run`: positional arguments)."""
    return simulate(work, P, scheme, costs=costs, memory=memory, tile=tile, record=record)
