"""Command line: ``dashsim sweep | run | fit`` (entry point ``dashsim = dashsim.cli:main``): the parser;
what each command does is :mod:`dashsim.commands`.

::

    dashsim sweep WORK [WORK ...] [--schemes task-queue,static-interleaved:4,...]
                  [--P 1,2,4,8,16,32,48,64] [--json OUT.json] [--plots DIR] [--no-progress]
                  [--threshold T] [--compare '>'] [--c-reference]
                  [--workers N | --scheduler ADDRESS]
    dashsim run WORK [--P 48] [--machine dash|sgi-4d320] [--scheme task-queue] [--tile N]
                [--timeline OUT.png] [--owners OUT.png] [--json OUT.json] [--log]
                [--threshold T] [--compare '>'] [--c-reference]
                [--memory none|dash|no-cache|one-cluster] [--page-bytes 4096] [--costs COSTS.json]
                [--layout c-program|record] [--tlb on|off] [--write-buffer on|off]
                [--index physical|virtual] [--stack on|off] [--contention on|off]
    dashsim fit                       # the cost-model fits and their residuals
    dashsim fit --memory dash HEAD.npz HEAD_TRACE.npz [--json COSTS.json]
                                      # compute fitted so that compute + modelled SGI stalls
                                      # equal the paper's uniprocessor times

``--memory`` needs records with access traces (``volren render ... --work FRAME.npz
--accesses``); the JSON of ``run`` then has ``frame_ms``, ``speedup`` (against the SGI
4D/320 modelled with the same memory mode), ``shares`` (compute, memory_stall, sync, idle:
fractions of the summed processor time) and ``memory`` (reads and misses per level).
``--layout`` places the arrays as SPLASH volrend allocates them (``c-program``, the
default) or as the record has them (``record``); see :mod:`dashsim.layout`.  ``--tlb``
(default on) charges the R3000's TLB refills as memory stall (:mod:`dashsim.tlb`).
``--stack on`` sends, with ``no-cache``, the program's stack loads to memory too
(:mod:`dashsim.stack_traffic`; default off); with caches on it changes nothing.
``--contention on`` (the default with ``one-cluster``, available in every mode) iterates
the frame with the bus and mesh queueing model until its time settles
(:func:`dashsim.queueing.with_queueing`; ``sweep`` runs it without queueing).
``sweep --workers N`` runs the simulations on a local Dask cluster of N worker processes,
``--scheduler ADDRESS`` on a running one (:mod:`dashsim.cluster`; the ``distributed``
extra): the same results in the same order, each worker loading the records itself.

WORK is a TileWork ``.npz`` (``TileWork.save``), an adaptive frame's ``AdaptiveTrace``
``.npz`` (``AdaptiveTrace.save``; recognised by its keys: the corner-pixel protocol is
simulated), or ``synthetic`` (a head-like 423 x 423 frame, :func:`dashsim.work.synthetic_head`);
``synthetic:SIZE`` picks another size.  An adaptive trace stores the rule it was rendered
with; ``--threshold``, ``--compare`` (``>`` the paper, ``>=`` the C reference) and
``--c-reference`` (corner values rounded to 8 bits) override it.  The trace is verified
against the rule and rejected if the rule does not reproduce it.
Exit status 2 on bad arguments (argparse) and on any input that cannot be simulated
(a :class:`dashsim.errors.DashsimError` or an ``OSError``: one line ``dashsim: error: ...``
on stderr), 130 after Ctrl-C, 1 on anything else (a bug: one line ``internal error``;
``--debug`` shows the traceback).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import cluster
from .adaptive_work import COMPARES
from .commands import MACHINES, fit_command, run_command, sweep_command
from .errors import DashsimError
from .experiment import PAPER_P, SCHEME_ORDER, parse_scheme
from .files import protecting_inputs
from .layout import DEFAULT_LAYOUT, LAYOUTS
from .memory import MODES
from .stack_traffic import TRACE_RAY


def _rule_args(p) -> None:
    g = p.add_argument_group(
        "adaptive traces (AdaptiveTrace .npz): the rule they were rendered with (default: the rule the trace stores)"
    )
    g.add_argument("--threshold", type=float, default=None, help="colour difference on 0-255 (paper: 16)")
    g.add_argument("--compare", choices=COMPARES, default=None, help="'>' paper, '>=' C reference")
    g.add_argument("--c-reference", action="store_true", default=None, help="corner values rounded to 8 bits")


def _ints(s: str) -> list[int]:
    try:
        out = [int(v) for v in s.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"a comma-separated list of integers, got {s!r}") from None
    if not out:
        raise argparse.ArgumentTypeError(f"at least one processor count, got {s!r}")
    return out


def _schemes(s: str) -> list[str]:
    out = [v.strip() for v in s.split(",") if v.strip()]
    if not out:
        raise argparse.ArgumentTypeError(f"at least one scheme, got {s!r}")
    for v in out:
        try:
            parse_scheme(v)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
    return out


def _positive_int(s: str) -> int:
    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"an integer, got {s!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"a positive integer, got {v}")
    return v


def _inputs(args) -> list:
    """The files a command reads, known before any work: records (not ``synthetic``) and
    the costs JSON."""
    specs = getattr(args, "work", None) or getattr(args, "records", None) or []
    specs = [specs] if isinstance(specs, str) else specs
    return [Path(s) for s in specs if not (s == "synthetic" or s.startswith("synthetic:"))] + [
        getattr(args, "costs", None)
    ]


def _memory_args(p) -> None:
    g = p.add_argument_group(
        "memory model (needs a record with access traces: volren render ... --work FRAME.npz --accesses)"
    )
    g.add_argument(
        "--memory",
        choices=("none",) + MODES,
        default="none",
        help="none: no stalls (default); dash: DASH's caches and directory, pages interleaved over "
        "the clusters in use; no-cache: every access to memory (baseline without caching too); "
        "one-cluster: every page on cluster 0, with bus and mesh queueing (the hot spot)",
    )
    g.add_argument(
        "--page-bytes",
        type=int,
        default=None,
        metavar="BYTES",
        help="page size for the placement (default: the machine's, 4096)",
    )
    g.add_argument(
        "--layout",
        choices=LAYOUTS,
        default=DEFAULT_LAYOUT,
        help="where the arrays lie: c-program (default), SPLASH volrend's allocation order, "
        "sizes and private data; record, the record's own page-aligned arrays",
    )
    g.add_argument(
        "--tlb",
        choices=("on", "off"),
        default="on",
        help="on (default): the R3000's 56 user TLB entries of 4 KB pages, 20 cycles a refill, "
        "charged as memory stall; off: every translation hits",
    )
    g.add_argument(
        "--write-buffer",
        choices=("on", "off"),
        default="on",
        help="on (default): the first-level cache's four-deep write buffer, a write stalling when "
        "it finds it full; off: writes never stall",
    )
    g.add_argument(
        "--stack",
        choices=("on", "off"),
        default="off",
        help="off (default): without caches (--memory no-cache) the trace's reads go to memory, the "
        "program's stack stays cached; on: its stack loads go to local memory too "
        f"({TRACE_RAY.ray:g} a ray, {TRACE_RAY.walk:g} a walk iteration, {TRACE_RAY.sample:g} a sample)",
    )
    g.add_argument(
        "--index",
        choices=("physical", "virtual"),
        default="physical",
        help="cache sets by the frames each home cluster's memory hands out in page order "
        "(physical, default) or by the program's addresses (virtual)",
    )
    g.add_argument(
        "--contention",
        choices=("on", "off"),
        default=None,
        help="queueing on the cluster buses and mesh ports, the frame iterated until its time "
        "settles (run only; default: on with one-cluster, off otherwise)",
    )
    g.add_argument(
        "--costs",
        type=Path,
        default=None,
        metavar="COSTS.json",
        help="compute costs (a 'dashsim fit --json' output; default: the fit of the paper's CPU share, dashsim fit)",
    )


class _Parser(argparse.ArgumentParser):
    """argparse, but a bad argument is one line ``dashsim: error: ...`` (exit status 2)."""

    def error(self, message: str):
        one_line = " ".join(str(message).split())
        print(f"dashsim: error: {one_line} (see '{self.prog} --help')", file=sys.stderr)
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``dashsim sweep | run | fit``."""
    ap = _Parser(prog="dashsim", description=__doc__.split("\n\n")[0])
    ap.add_argument("--debug", action="store_true", help="show the traceback of an internal error")
    sub = ap.add_subparsers(dest="cmd", required=True, parser_class=_Parser)

    sw = sub.add_parser("sweep", help="simulate every scheme and P; print Table 1/2-like summaries")
    sw.add_argument("work", nargs="+", help="TileWork or AdaptiveTrace .npz records, or 'synthetic[:SIZE]'")
    sw.add_argument(
        "--schemes",
        type=_schemes,
        default=list(SCHEME_ORDER),
        help="comma-separated schemes, each 'name' or 'name:tile' (default: all four)",
    )
    sw.add_argument("--P", type=_ints, default=list(PAPER_P), help="comma-separated processor counts")
    sw.add_argument("--json", type=Path, help="write every result's summary as JSON")
    sw.add_argument("--plots", type=Path, help="directory for speedup / owner / timeline pictures")
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    _rule_args(sw)
    _memory_args(sw)
    cluster.add_arguments(sw)

    rn = sub.add_parser("run", help="simulate one frame")
    rn.add_argument(
        "work", help="a TileWork or AdaptiveTrace .npz record (volren render --work), or 'synthetic[:SIZE]'"
    )
    rn.add_argument("--P", type=int, default=48, help="processors, 1 to 64 (default 48)")
    rn.add_argument(
        "--machine",
        choices=MACHINES,
        default="dash",
        help="dash (default); sgi-4d320: the paper's uniprocessor baseline (--P 1, 64-byte "
        "lines, all memory local, the tiles in scan-line order, no locks: Table 3's "
        "first column)",
    )
    rn.add_argument(
        "--scheme",
        default="task-queue",
        help="task-queue (default), static-contiguous, static-interleaved, central-queue; "
        "'name:tile' reschedules with larger tiles",
    )
    rn.add_argument("--tile", type=_positive_int, help="scheduling tile side (a multiple of the record's)")
    rn.add_argument("--timeline", type=Path, help="write the per-processor timeline picture")
    rn.add_argument("--owners", type=Path, help="write the tile-owner picture (the paper's Figure 1)")
    rn.add_argument(
        "--json",
        type=Path,
        help="write the result as JSON (frame_ms, speedup, shares, memory counts, per-processor arrays)",
    )
    rn.add_argument("--log", action="store_true", help="print the event log")
    _rule_args(rn)
    _memory_args(rn)

    ft = sub.add_parser("fit", help="print the cost-model fits and residuals")
    ft.add_argument(
        "records",
        nargs="*",
        metavar="RECORD.npz",
        help="with --memory: the head's nonadaptive TileWork and adaptive AdaptiveTrace records "
        "with access traces (C-reference geometry), in that order",
    )
    ft.add_argument(
        "--memory",
        choices=MODES,
        default=None,
        help="fit compute so that compute + the modelled SGI stalls equal the paper's uniprocessor times",
    )
    ft.add_argument(
        "--layout",
        choices=LAYOUTS,
        default=DEFAULT_LAYOUT,
        help="where the arrays lie for the modelled stalls (see run --layout)",
    )
    ft.add_argument(
        "--tlb", choices=("on", "off"), default="on", help="TLB refills in the modelled stalls (see run --tlb)"
    )
    ft.add_argument("--json", type=Path, help="write the fitted costs as JSON (for run --costs)")
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        with protecting_inputs(_inputs(args)):  # no output replaces what the command reads
            if args.cmd == "fit":
                return fit_command(args)
            if args.cmd == "run":
                return run_command(args)
            return sweep_command(args)
    except (DashsimError, OSError) as e:  # a bad input: records and options are checked where they enter
        msg = " ".join(str(e).split()) or type(e).__name__
        print(f"dashsim: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("dashsim: error: interrupted (nothing written after the interrupt)", file=sys.stderr)
        return 130
    except Exception as e:  # a bug, not a bad input
        if args.debug:
            raise
        msg = " ".join(str(e).split())
        print(
            f"dashsim: error: internal error: {type(e).__name__}: {msg} (a bug in dashsim; rerun with "
            f"--debug for the traceback)",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":
    sys.exit(main())
