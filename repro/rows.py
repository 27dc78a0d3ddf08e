"""The report's rows: one number of ours beside the paper's, and their tables in Markdown.

A row is a dict with the keys of :data:`ROW_KEYS`: ``table`` ("1", "2", "3", "fig6",
"fig7", and "projection" for the 64-processor projection), ``dataset``, ``mode``
("nonadaptive" / "adaptive"), ``scheme`` (``"task-queue:8"``, ``"static-interleaved:4"``,
...; ``"sgi-4d320"`` for the uniprocessor baseline), ``quantity`` (:data:`QUANTITIES`;
shares are fractions of 1), ``P``, ``paper`` (None where the paper gives no figure),
``ours``, ``ratio`` (ours / paper, None without a paper figure) and ``variant``, which
says what else distinguishes the row ("octree off", "no cache", "caches kept", "max over
processors", ...; None for the plain case), and ``basis``: "fitted" for the rows the model
was calibrated on (:func:`mark_fitted`), "predicted" for every other.
"""

from __future__ import annotations

import math

ROW_KEYS = ("table", "dataset", "mode", "scheme", "quantity", "P", "paper", "ours", "ratio", "variant", "basis")
QUANTITIES = (
    "rays",
    "samples",
    "time_ms",
    "speedup",
    "utilization",
    "memory_overhead",
    "memory_increase",
    "sync_idle",
    "variation",
    # Fig. 7 and the projection need three more: second-level read misses per
    # cluster served remotely, their cut by keeping caches, and frames per second
    "remote_misses",
    "remote_miss_reduction",
    "fps",
)
SHARES = {"utilization", "memory_overhead", "memory_increase", "sync_idle", "variation", "remote_miss_reduction"}


def row(
    table: str,
    dataset: str,
    mode: str,
    scheme: str,
    quantity: str,
    P: int,
    ours,
    paper=None,
    variant: str | None = None,
) -> dict:
    """One row; ``ratio`` is computed (None without a non-zero paper figure)."""
    if quantity not in QUANTITIES:
        raise ValueError(f"unknown quantity {quantity!r}")
    ours = float(ours)
    paper = None if paper is None else float(paper)
    ratio = ours / paper if paper not in (None, 0.0) else None
    return dict(
        table=str(table),
        dataset=dataset,
        mode=mode,
        scheme=scheme,
        quantity=quantity,
        P=int(P),
        paper=paper,
        ours=ours,
        ratio=ratio,
        variant=variant,
        basis="predicted",
    )


# What the full setting's model is calibrated on (repro.tables.fitted_costs): the
# compute costs make the head's two uniprocessor frames take the paper's times, and the
# hidden misses make the SGI's nonadaptive memory share the paper's (and so its CPU share)
FITTED = (
    (("3", "head", "nonadaptive", "sgi-4d320"), ("time_ms", "memory_overhead", "utilization")),
    (("3", "head", "adaptive", "sgi-4d320"), ("time_ms",)),
)


def mark_fitted(rows: list[dict], quick: bool) -> list[dict]:
    """Set ``basis`` to "fitted" on the rows the model was calibrated on (none in the quick
    setting, whose costs are the simulator's defaults); returns ``rows``."""
    if quick:
        return rows
    for r in rows:
        for (table, ds, mode, scheme), qs in FITTED:
            if (
                (r["table"], r["dataset"], r["mode"], r["scheme"]) == (table, ds, mode, scheme)
                and r["quantity"] in qs
                and r["P"] == 1
            ):
                r["basis"] = "fitted"
    return rows


def within(rows: list[dict], tol: float = 0.10) -> tuple[int, int]:
    """(predicted rows with a paper figure, of them within ``tol`` of it)."""
    pred = [r for r in rows if r["basis"] == "predicted" and r["ratio"] is not None]
    return len(pred), sum(abs(r["ratio"] - 1) <= tol for r in pred)


def fmt(quantity: str, v) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"  # noqa: RUF001 - an en dash: the tables' mark for no value
    if quantity in SHARES:
        return f"{100 * v:.1f}%"
    if quantity in ("rays", "samples", "remote_misses"):
        return f"{v:,.0f}"
    if quantity == "time_ms":
        return f"{v:.1f}" if abs(v) < 100 else f"{v:.0f}"
    return f"{v:.2f}" if abs(v) < 10 else f"{v:.1f}"


def markdown(rows: list[dict], columns=("dataset", "mode", "scheme", "variant", "P")) -> str:
    """A Markdown table of rows: the identifying columns that vary, then quantity, paper,
    ours and ratio."""
    if not rows:
        return "(no rows)\n"
    cols = [c for c in columns if len({r[c] for r in rows}) > 1 or c in ("dataset", "mode")]
    head = cols + ["quantity", "paper", "ours", "ours / paper"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [("" if r[c] is None else str(r[c])) for c in cols]
        q = r["quantity"]
        ratio = "–" if r["ratio"] is None else f"{r['ratio']:.2f}"  # noqa: RUF001 - as in fmt
        cells += [q, fmt(q, r["paper"]), fmt(q, r["ours"]), ratio]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def select(rows: list[dict], **match) -> list[dict]:
    """The rows whose fields equal every ``match`` item."""
    return [r for r in rows if all(r[k] == v for k, v in match.items())]
