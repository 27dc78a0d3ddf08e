"""The model's fits that need the simulator: compute costs fitted with the memory model's
stalls (:func:`fit_with_memory`) and the one calibrated stall parameter
(:func:`calibrate_hidden_misses`).

They sit above both the cost model (:mod:`dashsim.costs`, which the simulator uses) and the
simulator (:mod:`dashsim.frame`), so neither imports the other back.
"""

from __future__ import annotations

from dataclasses import replace

from .costs import PRIORS, Case, Costs, Fit, fit, paper_uniprocessor_cycles, split_rays
from .errors import OptionsError
from .frame import sequential_cycles
from .machine import Machine
from .memory import DashMemory
from .overhead import PAPER_TABLE3
from .walk import totals as walk_totals

__all__ = ["calibrate_hidden_misses", "fit_with_memory"]


def fit_with_memory(
    works,
    mode: str = "dash",
    names=("head-nonadaptive", "head-adaptive"),
    free=("ray", "sample"),
    fixed: Costs = PRIORS,
    layout: str = "c-program",
    tlb: bool = True,
    hidden_misses: float = 0.0,
) -> Fit:
    """Fit compute so that compute + the modelled SGI stalls equal the paper's uniprocessor times.

    ``works``: the frames named by ``names`` (``"<dataset>-<mode>"`` of Table 1; default the
    head's nonadaptive TileWork and adaptive AdaptiveTrace), with access traces.  Each
    one's stall on the SGI 4D/320 baseline is modelled (``dashsim.memory.DashMemory(mode)``
    over the arrays placed as ``layout`` says, with the TLB's refills unless ``tlb`` is False
    and ``hidden_misses`` calibrated misses per sample (:func:`calibrate_hidden_misses`),
    the sequential run; it does not depend on the compute costs), and the compute targets
    are the whole uniprocessor times (:func:`paper_uniprocessor_cycles`) less those stalls:
    memory time is counted once, by the model.  ``Fit.stall`` holds the stalls.  The units
    are the frames' counters and their pyramid walks counted from the access traces
    (:mod:`dashsim.walk`), so ``fixed``'s walk and tile costs (the instruction-count
    priors of :data:`dashsim.costs.PRIORS`) are charged as the simulator charges them.
    """
    works, names = list(works), tuple(names)
    if len(works) != len(names):
        raise OptionsError(f"{len(works)} frames for the {len(names)} cases {names}")
    zero = Costs(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    cases, stalls = [], {}
    for name, w in zip(names, works):
        ds, _, m = name.partition("-")
        model = DashMemory(mode, layout=layout, tlb=tlb, hidden_misses=hidden_misses)
        stall = sequential_cycles(w, zero, model.baseline())
        fw = w.framework() if hasattr(w, "framework") else w
        t = {**fw.totals(), **walk_totals(fw)}  # the pyramid walk's units from the access trace
        target = paper_uniprocessor_cycles(ds, m) - stall
        if target <= 0:
            raise OptionsError(f"{name}: the modelled stall ({stall} cycles) exceeds the paper's whole time")
        cases.append(Case(name, split_rays(t), float(target)))
        stalls[name] = int(stall)
    f = fit(cases, free, fixed, fit_on=names)
    return replace(f, stall=stalls)


def calibrate_hidden_misses(
    work,
    share: float | None = None,
    mode: str = "dash",
    layout: str = "c-program",
    tlb: bool = True,
    name: str = "head-nonadaptive",
) -> float:
    """The one calibrated stall parameter: hidden misses per interpolated sample
    (:class:`dashsim.memory.DashMemory`'s ``hidden_misses``) such that the SGI's modelled
    stall is ``share`` (default the paper's Table 3 figure for ``name``, 20% for the head
    nonadaptive) of the paper's uniprocessor time for that frame.

    With compute fitted to make compute + stall the paper's time (:func:`fit_with_memory`),
    the share is then the modelled stall over that time, linear in the parameter: the stall
    without it, plus ``k`` misses a sample at the SGI's memory latency (local, with its line
    fill).  Every other figure is predicted with it.  Raises if the trace's stall alone
    already exceeds the share (nothing to calibrate)."""
    ds, _, m = name.partition("-")
    if share is None:
        share = PAPER_TABLE3[m]["1 proc SGI"]["memory"]
    share = float(share)
    if not 0 < share < 1:
        raise OptionsError(f"calibration share {share}: a fraction between 0 and 1")
    zero = Costs(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    stall0 = sequential_cycles(work, zero, DashMemory(mode, layout=layout, tlb=tlb).baseline())
    whole = paper_uniprocessor_cycles(ds, m)
    sgi = Machine.sgi_4d320()
    lat = sgi.local + (sgi.fill_cycles if mode != "no-cache" else 0)
    fw = work.framework() if hasattr(work, "framework") else work
    samples = float(fw.totals()["samples"])
    k = (share * whole - stall0) / (samples * lat)
    if k < 0:
        raise OptionsError(
            f"{name}: the modelled SGI stall is already {100 * stall0 / whole:.1f}% of the paper's "
            f"time, above the {100 * share:.1f}% to calibrate to"
        )
    return float(k)
