"""The SGI's 64-byte fetch (the paper's footnote 2) against the access trace: misses and stall.

    .venv/bin/python bench/bench_lines.py [--cases headsmall,head] [--modes nonadaptive,adaptive]

Footnote 2: the SGI 4D/320 renders a little faster than one DASH processor even where DASH
has no remote accesses (the 128 x 128 x 113 head), "because the SGI machine fetches 64
byte cache lines instead of 16 byte lines as on DASH".  SGI's POWER Series technical report
(2.2) describes its second-level data cache as 16-byte lines with block transfers on the
MPlink bus, the first-level cache always a subset of it.  This replays the report's
records (``repro.records``, ``$VOLREN_RECORDS``; rendered when absent) on one processor in
the SGI's order (tiles in scan-line order, rays in scan order, the C program's layout):
reads only, direct-mapped 64 KB / 256 KB caches, under each organization:

* ``16 / 16``: DASH's, 16-byte lines at both levels;
* ``64 / 64``: 64-byte lines at both levels (the simulator's SGI, ``Machine.sgi_4d320``);
* ``16 / 64 block``: 16-byte first-level lines, a second-level miss fetching its aligned
  64-byte block, the first level kept a subset of the second (a block leaving the second
  level takes its lines out of the first);
* the same without that inclusion (what a per-set vectorised model gives).

and the stall: an L1 miss served by L2 13 cycles, a memory read 29, a 64-byte fetch either
waiting for the whole block (+25 cycles: its 48 further bytes at 64 MB/s) or for its own
16 bytes first, the rest holding the second level for 25 cycles (the next L1 miss within
that time waits, reads 13 cycles apart).  Counts only: no timing of the machine here.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

if __name__ == "__main__" and not __package__:  # run as a file (python bench/NAME.py), not -m:
    sys.path[0] = str(Path(__file__).resolve().parents[1])  # import bench and volren from the checkout

import numpy as np

L1_BYTES, L2_BYTES = 64 * 1024, 256 * 1024
L2_HIT, MEMORY, FILL, SPACING = 13, 29, 25, 13  # stall cycles (beyond the first-level hit)


def sgi_order_reads(work) -> np.ndarray:
    """Byte addresses of the frame's reads in the SGI's sequential order, C program layout."""
    from dashsim.accesses import AccessTrace
    from dashsim.layout import relocate

    fw = work.framework() if hasattr(work, "framework") else work
    trace = AccessTrace.load(fw.accesses)
    if trace is None:
        raise SystemExit(f"{fw.name}: the record has no access trace")
    tr = relocate(trace, "c-program")
    px, py = tr.pixel % tr.width, tr.pixel // tr.width
    tile = fw.tile
    t_of = (py // tile) * (-(-tr.width // tile)) + px // tile
    order = np.lexsort((px, py, t_of))
    off = tr.offsets.astype(np.int64)
    seg = np.diff(off)[order]
    idx = np.repeat(off[:-1][order] - np.concatenate([[0], np.cumsum(seg)[:-1]]), seg) + np.arange(int(seg.sum()))
    return tr.addresses.astype(np.int64)[idx]


def direct_mapped_hits(lines: np.ndarray, sets: int) -> np.ndarray:
    """Hits of a direct-mapped cache, empty at first: an access hits where the set's previous
    access had the same line."""
    s = lines % sets
    o = np.argsort(s, kind="stable")
    ls, ss = lines[o], s[o]
    hit = np.empty(len(lines), bool)
    hit[o] = np.r_[False, (ss[1:] == ss[:-1]) & (ls[1:] == ls[:-1])]
    return hit


def two_levels(a: np.ndarray, l1_line: int, l2_line: int):
    """Non-inclusive: (positions of L1 misses, whether each missed L2)."""
    mi = np.flatnonzero(~direct_mapped_hits(a // l1_line, L1_BYTES // l1_line))
    return mi, ~direct_mapped_hits(a[mi] // l2_line, L2_BYTES // l2_line)


def block_inclusive(a: np.ndarray, line: int = 16, block: int = 64):
    """16-byte lines at both levels, an L2 miss fetching its block, L1 a subset of L2 (one
    access at a time)."""
    n1, n2, per = L1_BYTES // line, L2_BYTES // block, block // line
    l1, l2 = [-1] * n1, [-1] * n2
    mi, m2 = [], []
    for k, x in enumerate((a // line).tolist()):
        if l1[x % n1] == x:
            continue
        mi.append(k)
        b = x // per
        miss = l2[b % n2] != b
        m2.append(miss)
        if miss:
            old = l2[b % n2]
            if old >= 0:  # the evicted block's lines leave L1 too
                for y in range(old * per, old * per + per):
                    if l1[y % n1] == y:
                        l1[y % n1] = -1
            l2[b % n2] = b
        l1[x % n1] = x
    return np.asarray(mi, np.int64), np.asarray(m2, bool)


def stall(mi: np.ndarray, m2: np.ndarray, fill: int, critical: bool) -> int:
    """Stall cycles of L1 misses ``mi`` (positions) of which ``m2`` missed L2."""
    n2 = int(m2.sum())
    cyc = (len(mi) - n2) * L2_HIT + n2 * (MEMORY + (0 if critical else fill))
    if critical and fill:
        k = np.flatnonzero(m2)
        k = k[k + 1 < len(mi)]
        cyc += int(np.maximum(0, fill - (mi[k + 1] - mi[k]) * SPACING).sum())
    return int(cyc)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default="headsmall,head")
    ap.add_argument("--modes", default="nonadaptive,adaptive")
    args = ap.parse_args(argv)
    from bench.bench_memory import machine_info
    from repro.records import Records
    from repro.setting import setting

    print(machine_info())
    rec = Records(setting())
    print("| frame | organization | L1 misses | L2 misses | stall, whole fetch | stall, own 16 bytes first |")
    print("|---|---|---|---|---|---|")
    for case in args.cases.split(","):
        for mode in args.modes.split(","):
            t = time.perf_counter()
            a = sgi_order_reads(rec.work(case, mode))
            rows = {
                "16 / 16 (DASH)": two_levels(a, 16, 16),
                "64 / 64": two_levels(a, 64, 64),
                "16 / 64 block, not inclusive": two_levels(a, 16, 64),
                "16 / 64 block, inclusive": block_inclusive(a),
            }
            base = stall(*rows["16 / 16 (DASH)"], 0, False)
            for name, (mi, m2) in rows.items():
                fill = 0 if name.startswith("16 / 16") else FILL
                s1, s2 = stall(mi, m2, fill, False), stall(mi, m2, fill, True)
                print(
                    f"| {case} {mode} | {name} | {len(mi):,} | {int(m2.sum()):,} | "
                    f"{s1:,} ({s1 / base:.2f}) | {s2:,} ({s2 / base:.2f}) |"
                )
            print(f"({case} {mode}: {len(a):,} reads, {time.perf_counter() - t:.0f} s)", file=sys.stderr)
    print("(ratios: against DASH's 16 / 16; below 1: the 64-byte fetch makes the SGI faster)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
