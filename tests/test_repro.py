"""repro and bench/report.py: the paper's tables as rows, on the quick setting.

The quick setting's records (small stand-in frames with access traces) are rendered once
per session into ``$VOLREN_RECORDS`` when set (``.ci/run`` points it at a folder the
notebooks then reuse), else into a temporary folder (the ``quick_records`` and
``quick_report`` fixtures, in conftest.py: tests/test_dask_sweeps.py uses them too).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from conftest import need_data
from repro import rows as R
from repro.records import RECORD_TILE, Records
from repro.setting import QUICK_ENV, setting

# one xdist worker for every test of the quick records and report (pyproject.toml: --dist loadgroup)
pytestmark = [need_data("head-scaleddown2.den"), pytest.mark.xdist_group("quick_records")]


# ----------------------------------------------------------------------------- rows


def test_row_ratio_and_schema():
    r = R.row("1", "head", "adaptive", "task-queue:8", "speedup", 48, 36.0, 33)
    assert tuple(r) == R.ROW_KEYS
    assert r["ratio"] == pytest.approx(36 / 33) and r["paper"] == 33.0
    assert R.row("fig6", "head", "adaptive", "task-queue:8", "speedup", 8, 7.0)["ratio"] is None
    assert R.row("3", "head", "adaptive", "sgi-4d320", "sync_idle", 1, 0.0, 0.0)["ratio"] is None  # 0 / 0
    with pytest.raises(ValueError, match="unknown quantity"):
        R.row("1", "head", "adaptive", "task-queue:8", "speed", 48, 1.0)


def test_markdown_shows_paper_ours_and_ratio():
    rows = [
        R.row("3", "head", "nonadaptive", "task-queue:8", "memory_overhead", 48, 0.057, 0.30),
        R.row("3", "head", "adaptive", "task-queue:8", "memory_overhead", 48, 0.08, 0.38),
    ]
    md = R.markdown(rows)
    assert "| head | nonadaptive | memory_overhead | 30.0% | 5.7% | 0.19 |" in md
    assert md.count("\n") == 4


def test_setting_from_environment(monkeypatch):
    monkeypatch.setenv(QUICK_ENV, "1")
    assert setting().quick and setting().case("head").source == "head-scaleddown2"
    monkeypatch.setenv(QUICK_ENV, "0")
    full = setting()
    assert not full.quick and full.case("head").source == "head" and 48 in full.P and 64 in full.P
    with pytest.raises(KeyError, match="no case"):
        full.case("ribosome")


def test_record_paths_tell_frames_apart(tmp_path):
    rec = Records(setting(quick=True), tmp_path)
    paths = {rec.path("head", m, v, o) for m in ("nonadaptive", "adaptive") for v in (0, 1) for o in (True, False)}
    assert len(paths) == 8
    with pytest.raises(ValueError, match="mode"):
        rec.path("head", "both")


# ----------------------------------------------------------------------------- records


def test_records_trace_tiles_in_scan_order(quick_records):
    """The memory model serves a tile's rays in scan-line order within the scheduled tile
    (dashsim.memory); volren's records are already in that order for their own tile, so
    the model sees the rays exactly as the kernel traced them."""
    from dashsim.accesses import AccessTrace

    assert RECORD_TILE == 8
    for tile in (8, 4):
        w = quick_records.work("headsmall", "nonadaptive", tile=tile)
        tr = AccessTrace.load(w.accesses)
        px, py = tr.pixel % tr.width, tr.pixel // tr.width
        t_of = (py // tile) * (-(-tr.width // tile)) + px // tile
        assert w.tile == tile
        assert np.array_equal(np.lexsort((px, py, t_of)), np.arange(tr.rays))


def test_a_damaged_or_replaced_record_is_rendered_again(quick_records, tmp_path):
    """Records carry a check file (name, size, SHA-256): a record that does not agree with
    it is rendered again, not loaded (a truncated one raised, a swapped one was used)."""
    import shutil

    from repro import records as RC

    src = quick_records.path("headsmall", "nonadaptive")
    quick_records.work("headsmall", "nonadaptive")  # rendered (and sealed) if not yet
    rec = Records(quick_records.setting, tmp_path, progress=False)
    path = rec.path("headsmall", "nonadaptive")
    shutil.copy(src, path)
    shutil.copy(RC._check_path(src), RC._check_path(path))
    assert RC._sealed(path)
    want = rec.work("headsmall", "nonadaptive")
    other = rec.path("headsmall", "adaptive")
    for damage in ("truncate", "swap", "no check"):
        if damage == "truncate":
            path.write_bytes(src.read_bytes()[:1000])
        elif damage == "swap":  # another frame's record under this name
            rec.work("headsmall", "adaptive")
            shutil.copy(other, path)
        else:
            RC._check_path(path).unlink()
        assert not RC._sealed(path)
        rec.forget()
        got = rec.work("headsmall", "nonadaptive")
        assert RC._sealed(path)
        assert np.array_equal(got.count("samples"), want.count("samples")) and got.image_shape == want.image_shape


# ----------------------------------------------------------------------------- the report


def test_report_rows_follow_the_schema(quick_report):
    rows = json.loads((quick_report / "report.json").read_text())
    assert {r["table"] for r in rows} == {"1", "2", "3", "fig6", "fig7", "projection"}
    for r in rows:
        assert tuple(r) == R.ROW_KEYS
        assert r["quantity"] in R.QUANTITIES and r["mode"] in ("nonadaptive", "adaptive")
        assert math.isfinite(r["ours"])
        if r["paper"]:
            assert r["ratio"] == pytest.approx(r["ours"] / r["paper"])
        else:
            assert r["ratio"] is None
        if r["quantity"] in R.SHARES - {"memory_increase"}:
            assert -1e-9 <= r["ours"] <= 1 + 1e-9, r
    # Table 1 carries the paper's figures for every data set and mode
    t1 = [r for r in rows if r["table"] == "1"]
    assert len(t1) == 3 * 2 * 4 and all(r["paper"] is not None for r in t1)


def test_report_markdown_has_every_row(quick_report):
    md = (quick_report / "report.md").read_text()
    rows = json.loads((quick_report / "report.json").read_text())
    for r in rows:
        if r["table"] == "fig6" and r["P"] not in (16, 32, 48, 64) and r["paper"] is None:
            continue  # Fig. 6 is a plot; its table shows the large P
        assert R.fmt(r["quantity"], r["ours"]) in md, r
    for png in ("fig6_speedups.png", "fig1_owners.png", "fig7_interframe.png", "timeline_task_queue.png"):
        assert (quick_report / png).stat().st_size > 1000


def test_table3_shares_sum_to_one(quick_report):
    rows = json.loads((quick_report / "report.json").read_text())
    for mode in ("nonadaptive", "adaptive"):
        for P in (1, 48):
            got = {
                r["quantity"]: r["ours"]
                for r in rows
                if r["table"] == "3" and r["mode"] == mode and r["P"] == P and r["variant"] is None
            }
            assert got["utilization"] + got["memory_overhead"] + got["sync_idle"] == pytest.approx(1.0)


def test_pareto_front():
    from repro.pareto import Point, pareto_front

    def pt(label, ms, err):
        return Point("k", label, {}, ms, 0.0, 0.0, 0, 0, {"ciede2000_mean": err})

    pts = [pt("a", 10, 1.0), pt("b", 5, 2.0), pt("c", 12, 1.5), pt("d", 5, 2.0), pt("e", 20, 0.5)]
    assert [p.label for p in pareto_front(pts)] == ["a", "b", "d", "e"]  # c is beaten by a; ties kept


def test_pareto_sweep_points(quick_records):
    """Each knob's point: the octree changes samples but not the image; a coarser step
    takes fewer samples; threshold 0 traces every ray."""
    from repro import pareto

    st = quick_records.setting
    pts = {p.label: p for p in pareto.sweep(quick_records, progress=False)}
    d = pts["default"]
    assert pts["octree off"].samples > d.samples
    assert pts["octree off"].error["ciede2000_mean"] == pytest.approx(d.error["ciede2000_mean"], abs=1e-6)
    assert pts["step 2"].samples < d.samples
    assert pts["adaptive 0 / w 4"].rays == d.rays
    assert pts["adaptive 16 / w 4"].rays < d.rays
    assert any(p.front for p in pts.values()) and len(pts) == len(pareto.configurations(st))


def test_report_has_the_end_game_and_rotation_rows(quick_report):
    rows = json.loads((quick_report / "report.json").read_text())
    for mode in ("nonadaptive", "adaptive"):
        cref = [
            r
            for r in rows
            if r["table"] == "2"
            and r["mode"] == mode
            and r["scheme"] == "task-queue-cref:8"
            and r["quantity"] == "variation"
        ]
        last = [r for r in rows if r["table"] == "2" and r["mode"] == mode and r["variant"] == "last tile, mean"]
        longest = [r for r in rows if r["table"] == "2" and r["mode"] == mode and r["variant"] == "longest tile"]
        assert len(cref) == 1 and 0 <= cref[0]["ours"] < 1
        assert len(last) == 1 and 0 < last[0]["ours"] <= longest[0]["ours"]
        lo = [r for r in rows if r["table"] == "fig7" and r["mode"] == mode and r["variant"] == "min over the rotation"]
        hi = [r for r in rows if r["table"] == "fig7" and r["mode"] == mode and r["variant"] == "max over the rotation"]
        assert lo and hi and all(a["ours"] <= b["ours"] for a, b in zip(lo, hi))
        n = [r for r in rows if r["table"] == "3" and r["mode"] == mode and r["quantity"] == "samples"]
        assert len(n) == 1 and n[0]["P"] == 1 and n[0]["ours"] > 0


def test_last_tile_is_each_processors_final_tile():
    import numpy as np

    import dashsim
    from dashsim.work import synthetic_head
    from repro.tables import last_tile_ms

    r = dashsim.simulate(synthetic_head(size=96), 4, "task-queue")
    own, end, dur = r.owner.ravel(), r.tile_end.ravel(), (r.tile_end - r.tile_start).ravel()
    expect = np.mean([dur[np.flatnonzero(own == p)[np.argmax(end[own == p])]] for p in range(4)])
    assert last_tile_ms(r) == pytest.approx(r.machine.ms(expect))


def test_memory_note_relates_the_stall_to_the_samples():
    from repro import notes
    from repro.rows import row
    from repro.setting import setting

    rows = [
        row("3", "head", "nonadaptive", "sgi-4d320", "memory_overhead", 1, 0.05, 0.20),
        row("3", "head", "nonadaptive", "sgi-4d320", "time_ms", 1, 28000.0),
        row("3", "head", "nonadaptive", "sgi-4d320", "samples", 1, 700_000, 618_428),
    ]
    text = notes._memory_why(rows, setting(quick=False))
    # 0.20 x 28 s x 33 MHz / 618,428 samples = 299 cycles; 0.05 x ... / 700,000 = 66
    assert "is 299 stall cycles per interpolated sample" in text and "is 66 (700,000)" in text
    assert "from data reads alone would need 10.3 of every sample's 25 reads" in text
    assert "hidden misses" not in text and "the model leaves out" in text
    # with the calibration: 2.05 hidden misses x (30 + 25 cycles of the SGI's memory and line fill)
    text = notes._memory_why(rows, setting(quick=False), hidden=2.05)
    assert "of which 113 are the hidden misses" in text and "the 2.05 calibrated hidden misses" in text


def test_speedup_from_table3_shares():
    from repro import notes
    from repro.rows import row

    # the paper's own Table 3 (adaptive) gives its Table 1 speedup, 33
    assert notes.shares_speedup(48, 0.24, 1.42, 0.08) == pytest.approx(32.9, abs=0.05)
    assert notes.shares_speedup(48, 0.20, 0.84, 0.03) == pytest.approx(39.9, abs=0.05)  # the paper: 40
    rows = [
        row("3", "head", "adaptive", "sgi-4d320", "memory_overhead", 1, 0.08, 0.24),
        row("3", "head", "adaptive", "task-queue:8", "memory_increase", 48, 1.60, 1.42),
        row("3", "head", "adaptive", "task-queue:8", "sync_idle", 48, 0.134, 0.08),
    ]
    text = notes._speedup_from_shares(rows)
    assert "speedup 36.9 (the simulated frame's)" in text and "it would be 30.0" in text
    assert "the paper's three shares give 32.9" in text
    # 36.85 - 32.93: 36.85 - 30.03 from the share, 30.03 - 32.93 from the rest
    assert "adaptive +3.9: +6.8 from the uniprocessor share, -2.9 from the increase" in text


def test_variation_note_tells_the_end_game_from_the_tile_costs():
    from repro import notes
    from repro.rows import row
    from repro.setting import setting

    def rows(central):
        return [
            row("2", "head", "nonadaptive", "task-queue:8", "time_ms", 48, 650.0),
            row("2", "head", "nonadaptive", "task-queue:8", "time_ms", 48, 109.0, None, "longest tile"),
            row("2", "head", "nonadaptive", "task-queue:8", "time_ms", 48, 46.0, None, "last tile, mean"),
            row("2", "head", "nonadaptive", "task-queue:8", "variation", 48, 0.086),
            row("2", "head", "nonadaptive", "central-queue:8", "variation", 48, central),
        ]

    low = notes.table2(rows(0.004), setting(quick=False))
    high = notes.table2(rows(0.12), setting(quick=False))
    assert "the spread is the task queues' end game" in low and "0.4%" in low
    assert "the tile costs themselves bound" in high and "end game on this data" not in high
