"""Command line: ``dashsim sweep | run | fit`` (entry point ``dashsim = dashsim.cli:main``).

::

    dashsim sweep WORK [WORK ...] [--schemes task-queue,static-interleaved:4,...]
                  [--P 1,2,4,8,16,32,48,64] [--json OUT.json] [--plots DIR] [--no-progress]
                  [--threshold T] [--compare '>'] [--c-reference]
    dashsim run WORK [--P 48] [--scheme task-queue] [--tile N]
                [--timeline OUT.png] [--owners OUT.png] [--json OUT.json] [--log]
                [--threshold T] [--compare '>'] [--c-reference]
    dashsim fit                       # the cost-model fits and their residuals

WORK is a TileWork ``.npz`` (``TileWork.save``), an adaptive frame's ``AdaptiveTrace``
``.npz`` (``AdaptiveTrace.save``; recognised by its keys: the corner-pixel protocol is
simulated), or ``synthetic`` (a head-like 423 x 423 frame, :func:`dashsim.work.synthetic_head`);
``synthetic:SIZE`` picks another size.  An adaptive trace stores the rule it was rendered
with; ``--threshold``, ``--compare`` (``>`` the paper, ``>=`` the C reference) and
``--c-reference`` (corner values rounded to 8 bits) override it.  The trace is verified
against the rule and rejected (exit 1) if the rule does not reproduce it.
Exit status 2 on bad arguments (argparse), 1 on an input that cannot be simulated.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from . import costs as _costs
from .adaptive_work import COMPARES, load_work
from .experiment import PAPER_P, SCHEME_ORDER, parse_scheme, sweep
from .frame import simulate
from .work import FrameWork, synthetic_head


def _work(spec: str, args=None):
    if spec == "synthetic" or spec.startswith("synthetic:"):
        size = int(spec.partition(":")[2] or 423)
        return synthetic_head(size=size, tile=4)
    if args is None:
        return FrameWork.load(spec)
    return load_work(spec, args.threshold, args.compare, args.c_reference)


def _rule_args(p) -> None:
    g = p.add_argument_group("adaptive traces (AdaptiveTrace .npz): the rule they were rendered with "
                             "(default: the rule the trace stores)")
    g.add_argument("--threshold", type=float, default=None, help="colour difference on 0-255 (paper: 16)")
    g.add_argument("--compare", choices=COMPARES, default=None, help="'>' paper, '>=' C reference")
    g.add_argument("--c-reference", action="store_true", default=None, help="corner values rounded to 8 bits")


def _ints(s: str) -> list[int]:
    return [int(v) for v in s.split(",") if v]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="dashsim", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)

    sw = sub.add_parser("sweep", help="simulate every scheme and P; print Table 1/2-like summaries")
    sw.add_argument("work", nargs="+")
    sw.add_argument("--schemes", default=",".join(SCHEME_ORDER))
    sw.add_argument("--P", default=",".join(map(str, PAPER_P)))
    sw.add_argument("--json", type=Path)
    sw.add_argument("--plots", type=Path, help="directory for speedup / owner / timeline pictures")
    sw.add_argument("--no-progress", action="store_true")
    _rule_args(sw)

    rn = sub.add_parser("run", help="simulate one frame")
    rn.add_argument("work")
    rn.add_argument("--P", type=int, default=48)
    rn.add_argument("--scheme", default="task-queue")
    rn.add_argument("--tile", type=int)
    rn.add_argument("--timeline", type=Path)
    rn.add_argument("--owners", type=Path)
    rn.add_argument("--json", type=Path)
    rn.add_argument("--log", action="store_true", help="print the event log")
    _rule_args(rn)

    sub.add_parser("fit", help="print the cost-model fits and residuals")

    args = ap.parse_args(argv)
    try:
        if args.cmd == "fit":
            print(_costs.report())
            return 0
        if args.cmd == "run":
            return _run(args)
        return _sweep(args)
    except (ValueError, TypeError, FileNotFoundError) as e:
        print(f"dashsim: error: {e}", file=sys.stderr)
        return 1


def _run(args) -> int:
    name, tile = parse_scheme(args.scheme)
    r = simulate(_work(args.work, args), args.P, name, tile=args.tile or tile, log=args.log)
    r.check()
    if args.log:
        for ev in r.log:
            print(*ev)
    for k, v in r.summary().items():
        print(f"{k:18s} {v}")
    if args.json:
        args.json.write_text(json.dumps(r.to_dict(), indent=1))
    if args.timeline or args.owners:
        import matplotlib

        matplotlib.use("Agg")
        if args.timeline:
            r.plot_timeline().figure.savefig(args.timeline, dpi=120, bbox_inches="tight")
        if args.owners:
            r.plot_owners().figure.savefig(args.owners, dpi=120, bbox_inches="tight")
    return 0


def _sweep(args) -> int:
    works = {}
    for spec in args.work:
        fw = _work(spec, args)
        works[fw.name or spec] = fw
    P = _ints(args.P)
    s = sweep(works, P, [v for v in args.schemes.split(",") if v], progress=not args.no_progress,
              record=bool(args.plots))
    print(s.table())
    print()
    print(s.load_table(48 if 48 in P else max(P)))
    if any(r.adaptive is not None for r in s.results):
        print()
        print(s.adaptive_table(48 if 48 in P else max(P)))
    if args.json:
        args.json.write_text(json.dumps(s.rows(), indent=1))
    if args.plots:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        args.plots.mkdir(parents=True, exist_ok=True)
        s.plot_speedups().figure.savefig(args.plots / "speedups.png", dpi=120, bbox_inches="tight")
        top = max(P)
        for r in s.results:
            if r.P == top:
                stem = f"{r.work_name}_{r.scheme}_{r.tile}_P{r.P}"
                r.plot_owners().figure.savefig(args.plots / f"owners_{stem}.png", dpi=120, bbox_inches="tight")
                r.plot_timeline().figure.savefig(args.plots / f"timeline_{stem}.png", dpi=120,
                                                 bbox_inches="tight")
                plt.close("all")
    return 0


if __name__ == "__main__":
    sys.exit(main())
