"""What ``dashsim sweep | run | fit`` do, once :mod:`dashsim.cli` has parsed their arguments.

Every output path and input record is checked before any simulation (:func:`_check_outputs`,
:func:`_work`); outputs are written atomically (:mod:`dashsim.files`).
"""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path

from . import cluster
from . import costs as _costs
from .adaptive_work import load_work
from .calibration import fit_with_memory
from .errors import OptionsError
from .experiment import named, parse_scheme, sweep
from .files import atomic_target, check_output, write_text
from .frame import simulate
from .machine import Machine
from .memory import memory_model
from .queueing import with_queueing
from .results import check_picture_path
from .work import FrameWork, synthetic_head


def _work(spec: str, args=None):
    if args is None and not (spec == "synthetic" or spec.startswith("synthetic:")):
        return FrameWork.load(spec)
    # fit takes no rule options: the traces' own rules
    return _work_by_rule(
        spec, getattr(args, "threshold", None), getattr(args, "compare", None), getattr(args, "c_reference", None)
    )


def _work_by_rule(spec: str, threshold=None, compare=None, c_reference=None):
    """A record (adaptive traces under the given rule, None: its own) or ``synthetic[:SIZE]``."""
    if spec == "synthetic" or spec.startswith("synthetic:"):
        try:
            size = int(spec.partition(":")[2] or 423)
        except ValueError:
            raise OptionsError(f"synthetic:SIZE needs an integer SIZE, got {spec!r}") from None
        return synthetic_head(size=size, tile=4)
    return load_work(spec, threshold, compare, c_reference)


def _sweep_work(spec: str, rule: tuple, name: str):
    """A sweep's frame as a Dask worker loads it (:class:`dashsim.cluster.Load`)."""
    return named(_work_by_rule(spec, *rule), name)


def _check_outputs(*paths) -> None:
    """Output files are checked before any simulation (:func:`dashsim.files.check_output`):
    an existing, writable folder, a regular file if the target exists, none of the run's
    inputs, and no two the same file."""
    seen: dict[str, str] = {}
    for what, path in paths:
        if path is None:
            continue
        path = check_output(path, what, error=OptionsError)
        parent = path.parent
        if not os.access(parent, os.W_OK):
            raise OptionsError(f"{what} {str(path)!r}: directory {str(parent)!r} is not writable")
        key = os.path.normcase(str(path.resolve()))
        if key in seen:
            raise OptionsError(f"{seen[key]} and {what} would both write {str(path)!r}")
        seen[key] = what


def _save_figure(fig, path, what: str) -> None:
    """A matplotlib figure to ``path`` atomically (format by extension)."""
    with atomic_target(path, what) as tmp:
        fig.savefig(tmp, dpi=120, bbox_inches="tight")


def _costs_from(path):
    """The costs JSON at ``path`` (None: the defaults), each field checked and named
    (:meth:`dashsim.costs.Costs.load`), as floats (what the simulation always used)."""
    if path is None:
        return None
    c = _costs.Costs.load(path)
    return replace(
        c,
        **{k: float(getattr(c, k)) for k in _costs.COST_FIELDS},
        miss=None if c.miss is None else float(c.miss),
        hidden_misses=float(c.hidden_misses),
    )


def fit_command(args) -> int:
    """``dashsim fit``."""
    _check_outputs(("--json", args.json))
    if args.memory is None:
        if args.records:
            raise OptionsError("records are fitted with the memory model: give --memory dash (or no-cache, ...)")
        print(_costs.report())
        costs = _costs.default_costs()
    else:
        if len(args.records) != 2:
            raise OptionsError("fit --memory needs 2 records: the head nonadaptive and adaptive, with access traces")
        works = [_work(r, args) for r in args.records]
        f = fit_with_memory(works, mode=args.memory, layout=args.layout, tlb=args.tlb == "on")
        print(f.table())
        costs = f.costs
    if args.json:
        write_text(args.json, json.dumps(costs.as_dict(), indent=1), "--json")
    return 0


MACHINES = ("dash", "sgi-4d320")


def _model(args, mode, costs):
    """The memory model the options ask for (``costs``: the run's, for their hidden misses)."""
    return memory_model(
        mode,
        page_bytes=args.page_bytes,
        layout=args.layout,
        tlb=args.tlb == "on",
        hidden_misses=costs.hidden_misses if costs else 0.0,
        write_buffer=getattr(args, "write_buffer", "on") == "on",
        index=getattr(args, "index", "physical"),
        stack=getattr(args, "stack", "off") == "on",
    )


def _simulate(args, work, P, scheme, tile):
    costs = _costs_from(args.costs)
    mode = args.memory
    if getattr(args, "machine", "dash") == "sgi-4d320":
        if P != 1:
            raise OptionsError(f"--machine sgi-4d320 is a uniprocessor: give --P 1, not --P {P}")
        # the sequential program: its tiles in scan-line order, no locks, no barriers
        model = _model(args, mode, costs)
        return simulate(
            work,
            1,
            "static-contiguous",
            tile=tile,
            costs=costs,
            memory=model,
            machine=Machine.sgi_4d320(),
            log=getattr(args, "log", False),
        )
    contention = getattr(args, "contention", None)
    if contention == "on" and mode == "none":
        raise OptionsError(
            "--contention on queues the memory model's transfers: give --memory dash (or no-cache, one-cluster)"
        )
    if mode != "none" and (contention == "on" or (contention is None and mode == "one-cluster")):
        return with_queueing(
            lambda m: simulate(work, P, scheme, tile=tile, costs=costs, memory=m, log=getattr(args, "log", False)),
            _model(args, mode, costs),
        )
    model = _model(args, mode, costs)
    return simulate(work, P, scheme, tile=tile, costs=costs, memory=model, log=getattr(args, "log", False))


def run_command(args) -> int:
    """``dashsim run``."""
    _check_outputs(("--json", args.json), ("--timeline", args.timeline), ("--owners", args.owners))
    for what, path in (("--timeline", args.timeline), ("--owners", args.owners)):
        if path is not None:
            check_picture_path(path, what)  # a picture format, before the simulation
    name, tile = parse_scheme(args.scheme)
    r = _simulate(args, _work(args.work, args), args.P, name, args.tile or tile)
    r.check()
    if args.log:
        for ev in r.log:
            print(*ev)
    for k, v in r.summary().items():
        print(f"{k:18s} {v}")
    if args.json:
        write_text(args.json, json.dumps(r.to_dict(), indent=1), "--json")
    if args.timeline or args.owners:
        import matplotlib

        matplotlib.use("Agg")
        if args.timeline:
            _save_figure(r.plot_timeline().figure, args.timeline, "--timeline")
        if args.owners:
            _save_figure(r.plot_owners().figure, args.owners, "--owners")
    return 0


def _absolute(spec: str) -> str:
    """A record's path as workers elsewhere can open it (``synthetic[:SIZE]`` as it is)."""
    return spec if spec == "synthetic" or spec.startswith("synthetic:") else str(Path(spec).resolve())


def sweep_command(args) -> int:
    """``dashsim sweep``."""
    _check_outputs(("--json", args.json))
    if args.contention == "on":
        raise OptionsError("sweep runs without queueing; --contention on is for run")
    if args.plots is not None and args.plots.exists() and not args.plots.is_dir():
        raise OptionsError(f"--plots {str(args.plots)!r} is a file, not a directory")
    works, specs = {}, {}
    for spec in args.work:
        fw = _work(spec, args)  # every record checked here, before any simulation
        works[fw.name or spec] = fw
        specs[fw.name or spec] = spec
    P = args.P
    costs = _costs_from(args.costs)
    with cluster.session(args.workers, args.scheduler) as pool:
        memory = _model(args, args.memory, costs)  # its options checked here either way
        if pool is not None:  # the workers load the records (by path) and the model themselves
            rule = (args.threshold, args.compare, args.c_reference)
            works = {name: cluster.Load(_sweep_work, (_absolute(specs[name]), rule, name)) for name in works}
            memory = cluster.Load(
                memory_model,
                (
                    args.memory,
                    False,
                    args.page_bytes,
                    args.layout,
                    args.tlb == "on",
                    costs.hidden_misses if costs else 0.0,
                    args.write_buffer == "on",
                    args.index,
                    args.stack == "on",
                ),
            )
        s = sweep(
            works,
            P,
            args.schemes,
            progress=not args.no_progress,
            record=bool(args.plots),
            costs=costs,
            memory=memory,
            pool=pool,
        )
    print(s.table())
    print()
    print(s.load_table(48 if 48 in P else max(P)))
    if any(r.adaptive is not None for r in s.results):
        print()
        print(s.adaptive_table(48 if 48 in P else max(P)))
    if args.json:
        write_text(args.json, json.dumps(s.rows(), indent=1), "--json")
    if args.plots:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        args.plots.mkdir(parents=True, exist_ok=True)
        _save_figure(s.plot_speedups().figure, args.plots / "speedups.png", "--plots")
        top = max(P)
        for r in s.results:
            if r.P == top:  # noqa: SIM300 - r.P is the result's processor count, not a constant
                stem = f"{r.work_name}_{r.scheme}_{r.tile}_P{r.P}"
                _save_figure(r.plot_owners().figure, args.plots / f"owners_{stem}.png", "--plots")
                _save_figure(r.plot_timeline().figure, args.plots / f"timeline_{stem}.png", "--plots")
                plt.close("all")
    return 0
