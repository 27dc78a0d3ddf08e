"""Brackets: the head's central figures under each modelling choice that spans a range.

Each choice the model makes where the machine or the program leaves a range open is run
alone, everything else at the default, on the head's nonadaptive and adaptive frames
(:func:`dashsim.overhead.table3`: the SGI uniprocessor and P DASH processors): where the
arrays lie (``layout``), the TLB (off; one TLB in the program's order with free page-table
loads, the model before per-processor TLBs), how caches are indexed (``index``), the
write buffer (off), the one calibrated stall parameter (``hidden_misses`` 0, the compute
costs refitted without it, :func:`dashsim.calibration.fit_with_memory`) and the split of
compute between samples and the pyramid walk (the costs refitted without the walk and the
tile, or with ``sample`` at the paper's 320 instructions and ``ray`` and ``box`` fitted;
the calibration kept).  :func:`summary`
gives, per figure, the default, the range over the choices and every choice's value, and
per choice how many of its figures lie within 10% of the paper's.  Every choice's costs
are the default's fitted ones (the calibration's are refitted), so a choice moves the
uniprocessor times too: the SGI rows are predicted under every choice but the default's
fitted nonadaptive share.
"""

from __future__ import annotations

from .overhead import PAPER_TABLE3, table3
from .paper import TABLE1
from .tlb import TLB

# (name, DashMemory options); "no calibration" also refits the compute costs without it
VARIANTS: tuple[tuple[str, dict[str, object]], ...] = (
    ("default", {}),
    ("layout record", {"layout": "record"}),
    ("TLB off", {"tlb": False}),
    ("one TLB, program order, PTE free", {"tlb": TLB(order="program", pte="free")}),
    ("virtual index", {"index": "virtual"}),
    ("write buffer off", {"write_buffer": False}),
    ("no calibration", {"hidden_misses": 0.0}),
    ("costs without the walk", {"costs": "no-walk"}),
    ("sample at 320 cycles", {"costs": "sample-320"}),
)
NO_CALIBRATION = "no calibration"
# compute-cost variants (refitted with the calibration kept, repro.tables.brackets): the
# model before the walk and the tile were charged (the octree folded into ``ray``), and
# ``sample`` fixed at the paper's 320 instructions with ``ray`` and ``box`` fitted instead
COST_VARIANTS = ("no-walk", "sample-320")

# the figures: (key, label, platform, field, kind); kind "share" prints a percentage
FIGURES = (
    ("sgi_memory", "memory share, SGI 1 proc", "1 proc SGI", "memory", "share"),
    ("dash_memory", "memory share, DASH 48", "48 proc DASH", "memory", "share"),
    ("increase", "increase in stall over the SGI", "48 proc DASH", "increase", "share"),
    ("sync_idle", "sync + idle, DASH 48", "48 proc DASH", "sync_idle", "share"),
    ("speedup", "speedup at 48", "48 proc DASH", "speedup", "number"),
    ("time_ms", "48-processor time (ms)", "48 proc DASH", "frame_ms", "number"),
)


def bracket_frame(work, costs, P: int, options: dict) -> dict:
    """The figures of one frame under one choice: ``{key: value}`` (:data:`FIGURES`)."""
    opts = dict(options)
    opts.pop("costs", None)  # a compute-cost variant: ``costs`` are already its refit
    hm = opts.pop("hidden_misses", getattr(costs, "hidden_misses", 0.0))
    t3 = table3(work, costs, P=P, hidden_misses=hm, **opts)
    plat = {"1 proc SGI": t3["1 proc SGI"], "48 proc DASH": t3[f"{P} proc DASH"]}
    return {key: float(plat[p][field]) for key, _l, p, field, _k in FIGURES}


def paper_figures(mode: str) -> dict:
    """The paper's head figures for ``mode`` (None where it gives none)."""
    t3, t1 = PAPER_TABLE3[mode], TABLE1.get(("head", mode), {})
    return {
        "sgi_memory": t3["1 proc SGI"]["memory"],
        "dash_memory": t3["48 proc DASH"]["memory"],
        "increase": t3["48 proc DASH"]["increase"],
        "sync_idle": t3["48 proc DASH"]["sync_idle"],
        "speedup": t1.get("speedup"),
        "time_ms": t1.get("ms"),
    }


def _within(v, p, tol=0.10) -> bool:
    return p not in (None, 0) and abs(v / p - 1) <= tol


def summary(results: dict, fitted=(("nonadaptive", "sgi_memory"),)) -> dict:
    """``results[(variant, mode)] = bracket_frame(...)`` -> ``{"rows": [...], "within": {...}}``:
    per (mode, figure) the paper, the default, the range and each variant's value; per
    variant the count of its figures with a paper value within 10% of it (the ``fitted``
    ones, the default's calibration target, left out of every count)."""
    variants = [v for v, _ in VARIANTS if any(k[0] == v for k in results)]
    modes = [m for m in ("nonadaptive", "adaptive") if any(k[1] == m for k in results)]
    rows, within = [], {v: [0, 0] for v in variants}
    for mode in modes:
        pap = paper_figures(mode)
        for key, label, _p, _f, kind in FIGURES:
            vals = {v: results[(v, mode)][key] for v in variants if (v, mode) in results}
            rows.append(
                dict(
                    mode=mode,
                    figure=key,
                    label=label,
                    kind=kind,
                    paper=pap.get(key),
                    default=vals.get("default"),
                    low=min(vals.values()),
                    high=max(vals.values()),
                    values=vals,
                )
            )
            if (mode, key) in fitted or pap.get(key) is None:
                continue
            for v, x in vals.items():
                within[v][0] += 1
                within[v][1] += _within(x, pap[key])
    return {"rows": rows, "within": {v: {"predicted": n, "within_10pct": k} for v, (n, k) in within.items()}}


def _fmt(kind: str, v) -> str:
    if v is None:
        return "–"  # noqa: RUF001 - an en dash: no value
    return f"{100 * v:.1f}%" if kind == "share" else (f"{v:.1f}" if abs(v) < 100 else f"{v:.0f}")


def markdown(summ: dict) -> str:
    """The brackets as a Markdown table (figure, paper, default, range, each choice) and
    the per-choice count line."""
    rows = summ["rows"]
    if not rows:
        return "(no brackets)\n"
    variants = [v for v in rows[0]["values"] if v != "default"]
    head = ["mode", "figure", "paper", "default", "range"] + variants
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        k = r["kind"]
        cells = [
            r["mode"],
            r["label"],
            _fmt(k, r["paper"]),
            _fmt(k, r["default"]),
            f"{_fmt(k, r['low'])} – {_fmt(k, r['high'])}",  # noqa: RUF001 - an en dash
        ]
        cells += [_fmt(k, r["values"].get(v)) for v in variants]
        lines.append("| " + " | ".join(cells) + " |")
    counts = "; ".join(f"{v}: {c['within_10pct']} of {c['predicted']}" for v, c in summ["within"].items())
    return "\n".join(lines) + f"\n\nPredicted figures above within 10% of the paper, per choice: {counts}.\n"
