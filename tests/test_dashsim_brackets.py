"""dashsim.brackets: the range over modelling choices, worked by hand, and each choice
reaching the memory model."""

import pytest

import dashsim
from dashsim import brackets as B


def _figs(**kw):
    base = dict(sgi_memory=0.20, dash_memory=0.30, increase=0.84, sync_idle=0.03, speedup=40.0, time_ms=700.0)
    base.update(kw)
    return base


def test_summary_by_hand():
    results = {
        ("default", "nonadaptive"): _figs(),  # the paper's figures exactly
        ("TLB off", "nonadaptive"): _figs(dash_memory=0.25, speedup=45.0),  # 17% and 12.5% off
        ("layout record", "nonadaptive"): _figs(dash_memory=0.32),
    }  # within 10%
    s = B.summary(results)
    row = next(r for r in s["rows"] if r["figure"] == "dash_memory")
    assert (row["default"], row["low"], row["high"], row["paper"]) == (0.30, 0.25, 0.32, 0.30)
    # six figures each, the SGI nonadaptive share (the calibration's target) left out: 5 predicted
    assert s["within"]["default"] == {"predicted": 5, "within_10pct": 5}
    assert s["within"]["TLB off"] == {"predicted": 5, "within_10pct": 3}
    assert s["within"]["layout record"] == {"predicted": 5, "within_10pct": 5}
    md = B.markdown(s)
    assert "25.0% – 32.0%" in md and "TLB off: 3 of 5" in md  # noqa: RUF001 - the range's en dash


@pytest.fixture(scope="module")
def frame(records):
    return dashsim.FrameWork.load(records["frame"])


def test_choices_reach_the_model(frame):
    costs = dashsim.costs.default_costs()
    d = B.bracket_frame(frame, costs, 4, {})
    off = B.bracket_frame(frame, costs, 4, {"tlb": False})
    cal = B.bracket_frame(frame, costs, 4, {"hidden_misses": 1.0})
    assert off["sgi_memory"] < d["sgi_memory"] < cal["sgi_memory"]
    assert set(d) == {k for k, *_ in B.FIGURES}
    names = [v for v, _ in B.VARIANTS]
    assert names[0] == "default" and B.NO_CALIBRATION in names and len(set(names)) == len(names)
