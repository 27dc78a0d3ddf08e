"""The memory model inside the schedule, on real records with access traces (head-scaleddown4),
the record contract between volren's writer and dashsim's reader, placement and the fit."""

import json

import numpy as np
import pytest

import dashsim
from dashsim import costs as C
from dashsim import schema
from dashsim.calibration import fit_with_memory
from dashsim.cli import main
from dashsim.errors import OptionsError
from dashsim.memory import DashMemory
from dashsim.placement import page_homes
from dashsim.stall import NoStall


def test_writer_and_reader_agree_on_the_record_schema(records):
    from volren import access_trace, shading, tilework

    assert access_trace.KEYS == schema.ACCESS_KEYS
    assert set(tilework.COUNTERS) == set(schema.COUNTERS) | set(schema.OPTIONAL)
    assert shading.N_CODES == schema.DEFAULT_SHADING_ENTRIES
    with np.load(records["frame"]) as z:
        assert set(z.files) == set(schema.TILEWORK_SCALARS) | set(tilework.COUNTERS) | set(schema.ACCESS_KEYS)
        assert int(z["shading_entries"]) == schema.DEFAULT_SHADING_ENTRIES
    with np.load(records["trace"]) as z:
        assert set(schema.TRACE_KEYS) | set(schema.RULE_KEYS) | set(schema.ACCESS_KEYS) <= set(z.files)
    fw = dashsim.FrameWork.load(records["frame"])
    assert set(fw.counts) == set(tilework.COUNTERS) and fw.accesses.rays == 91 * 91
    aw = dashsim.AdaptiveWork.load(records["trace"])
    assert aw.accesses.rays == aw.rays_traced
    assert dashsim.FrameWork.load(records["plain"]).accesses is None


@pytest.fixture(scope="module")
def frame(records):
    return dashsim.FrameWork.load(records["frame"])


def test_stalls_in_the_schedule(frame):
    r = dashsim.simulate(frame, 8, memory=DashMemory("dash"))
    r.check()
    st = r.memory
    # the schedule charged exactly what the model computed, processor by processor
    assert np.array_equal(r.stall, st.processor_stall) and r.stall.sum() > 0
    # every read of the trace went through the caches once, and one page-table entry per TLB
    # refill (plus the shading phase's writes)
    refills = int(st.tlb_per_processor.sum())
    assert refills > 0 and np.array_equal(st.tlb_per_tile.sum(), refills)
    assert st.total("reads") == frame.accesses.reads + refills
    assert st.total("writes") == frame.accesses.rays + frame.shading_entries
    assert st.per_tile[:, st.counts.index("reads")].sum() == frame.accesses.reads + refills
    served = sum(st.total(k) for k in ("l1", "l2", "cluster", "local", "home", "remote"))
    assert served == st.total("reads")
    # the same frame without stalls is faster, and runs repeat exactly
    assert r.frame_cycles > dashsim.simulate(frame, 8).frame_cycles
    again = dashsim.simulate(frame, 8, memory=DashMemory("dash"))
    assert again.frame_cycles == r.frame_cycles and np.array_equal(again.memory.per_tile, st.per_tile)


def test_one_cluster_has_nothing_remote_and_the_baseline_has_64_byte_lines(frame):
    m = DashMemory("dash")
    r = dashsim.simulate(frame, 4, memory=m)
    assert r.memory.total("home") == r.memory.total("remote") == 0
    assert m.baseline().stats().line_bytes == 64 and r.memory.line_bytes == 16
    # at 48 processors most misses cross the network
    r48 = dashsim.simulate(frame, 48, memory=DashMemory("dash"))
    lv = r48.memory.levels()
    assert lv["l2_misses_remote"] > lv["l2_misses_in_cluster"] > 0


def test_kept_caches_miss_less_in_the_next_frame(frame, records):
    kept, flushed = DashMemory("dash", keep=True), DashMemory("dash", keep=False)
    first = dashsim.simulate(frame, 16, memory=kept).memory.levels()
    next_frame = dashsim.FrameWork.load(records["frame"])  # another record of the same scene
    second = dashsim.simulate(next_frame, 16, memory=kept).memory.levels()
    again = dashsim.simulate(frame, 16, memory=flushed).memory.levels()
    assert second["l2_misses"] < first["l2_misses"]
    assert again == dashsim.simulate(frame, 16, memory=flushed).memory.levels()


def test_caching_off_is_slower_and_serves_every_read_from_memory(frame):
    on = dashsim.simulate(frame, 16, memory=DashMemory("dash"))
    off = dashsim.simulate(frame, 16, memory=DashMemory("no-cache"))
    lv = off.memory.levels()
    assert lv["served"]["l1"] == lv["served"]["l2"] == 0 and lv["l2_misses"] == lv["reads"]
    assert off.frame_cycles > 2 * on.frame_cycles and off.baseline_cycles > on.baseline_cycles


def test_adaptive_protocol_with_the_memory_model(records):
    aw = dashsim.AdaptiveWork.load(records["trace"])
    r = dashsim.simulate(aw, 16, memory=DashMemory("dash"))
    r.check()  # the protocol still reproduces the serial frame
    st = r.memory
    assert np.array_equal(r.stall, st.processor_stall) and r.stall.sum() > 0
    # ray reads, plus each region decision's corner states and values
    assert st.total("reads") > aw.accesses.reads
    # pixel and pixel-state writes of every ray, the table, the interpolated pixels
    assert st.total("writes") == 2 * aw.rays_traced + aw.shading_entries + aw.pixels_interpolated


def test_queueing_model_on_one_cluster(frame):
    from dashsim.queueing import with_queueing

    r = with_queueing(lambda m: dashsim.simulate(frame, 48, memory=m), DashMemory("one-cluster"))
    q = r.extra["queueing"]
    assert len(q["frame_cycles"]) >= 2
    # cluster 0 holds every page: its bus carries the most lines
    assert int(np.argmax(r.memory.bus_lines)) == 0 and r.memory.bus_wait[0] >= r.memory.bus_wait[1:].max()


def test_page_placement():
    h = page_homes(10 * 4096, 4096, 3, 12, 14 * 2**20)
    assert h.tolist() == [0, 1, 2, 0, 1, 2, 0, 1, 2, 0]
    h = page_homes(10 * 4096, 4096, 2, 4, 3 * 4096)  # 2 clusters of 3 pages in use, spill to 2 and 3
    assert h.tolist() == [0, 1, 0, 1, 0, 1, 2, 3, 2, 3]
    assert not page_homes(5 * 4096, 4096, 4, 12, 4096, one_cluster=True).any()
    with pytest.raises(ValueError, match="do not fit"):
        page_homes(10 * 4096, 4096, 2, 2, 3 * 4096)


def test_fit_with_memory_counts_compute_and_stall_once(records, frame):
    from dataclasses import replace

    aw = dashsim.AdaptiveWork.load(records["trace"])
    # head-scaleddown4 stands in for the paper's head: with its few rays the split into rays
    # that hit and miss leaves the two equations without a positive solution, so every
    # ray costs ``ray`` here (miss=None); the bookkeeping checked is the same
    f = fit_with_memory([frame, aw], fixed=replace(C.PRIORS, miss=None))
    for case in ("head-nonadaptive", "head-adaptive"):
        whole = C.paper_uniprocessor_cycles(*case.split("-"))
        assert f.predicted[case] + f.stall[case] == pytest.approx(whole, rel=1e-9)
        assert 0 < f.stall[case] < whole
    assert "modelled SGI stall" in f.table()


def test_cli_run_with_memory(records, tmp_path, capsys):
    out = tmp_path / "o.json"
    assert main(["run", str(records["frame"]), "--P", "16", "--memory", "dash", "--json", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["frame_ms"] > 0 and d["speedup"] > 1
    assert set(d["shares"]) == {"compute", "memory_stall", "sync", "idle"}
    assert sum(d["shares"].values()) == pytest.approx(1.0) and d["shares"]["memory_stall"] > 0
    assert d["memory"]["reads"] > 0 and "l2_misses_remote" in d["memory"]
    capsys.readouterr()
    assert main(["run", str(records["plain"]), "--memory", "dash"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no access trace" in err and "--accesses" in err
    bad = tmp_path / "bad.npz"
    bad.write_text("not a record")
    assert main(["run", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a work record" in err


def test_cli_run_on_the_sgi_is_table_3s_first_column(records, frame, tmp_path, capsys):
    from dashsim import overhead

    out = tmp_path / "sgi.json"
    assert (
        main(
            ["run", str(records["frame"]), "--P", "1", "--machine", "sgi-4d320", "--memory", "dash", "--json", str(out)]
        )
        == 0
    )
    d = json.loads(out.read_text())
    t3 = overhead.table3(frame, C.default_costs(), P=4)["1 proc SGI"]
    assert d["frame_ms"] == pytest.approx(t3["frame_ms"])
    assert d["shares"]["memory_stall"] == pytest.approx(t3["memory"], abs=1e-6)
    assert d["speedup"] == pytest.approx(1.0, abs=1e-6) and d["steals"] == 0 and d["lock_wait_cycles"] == 0
    capsys.readouterr()
    assert main(["run", str(records["frame"]), "--P", "4", "--machine", "sgi-4d320"]) == 2
    assert "uniprocessor" in capsys.readouterr().err


def test_nostall_is_the_default_and_charges_nothing(frame):
    r = dashsim.simulate(frame, 8)
    assert r.memory is None and r.stall.sum() == 0 and NoStall().baseline() is not None


def test_one_dash_processor_spills_pages_to_idle_clusters(frame):
    """P = 1 on DASH uses one cluster, but a frame larger than its memory spills to the
    machine's idle clusters (the head's 58 MB on 14 MB clusters), not an error."""
    from dashsim.machine import Machine

    small = Machine(1, usable_memory_bytes=64 * 4096)  # a quarter of the record's layout
    r = dashsim.simulate(frame, 1, memory=DashMemory("dash"), machine=small)
    r.check()
    assert r.memory.total("home") > 0  # pages homed on other clusters: remote reads
    with pytest.raises(ValueError, match="do not fit"):
        page_homes(10 * 4096, 4096, 1, 1, 3 * 4096)  # the SGI baseline: its one memory only


def test_cli_contention_in_every_mode(records, tmp_path, capsys):
    """--contention on queues transfers in dash and no-cache too; it only slows a frame."""
    got = {}
    for mode in ("no-cache", "dash"):
        for c in ("off", "on"):
            out = tmp_path / f"{mode}-{c}.json"
            assert (
                main(
                    ["run", str(records["frame"]), "--P", "16", "--memory", mode, "--contention", c, "--json", str(out)]
                )
                == 0
            )
            got[mode, c] = json.loads(out.read_text())
        assert got[mode, "on"]["frame_ms"] >= got[mode, "off"]["frame_ms"]
        assert "queueing" in got[mode, "on"] and "queueing" not in got[mode, "off"]
        assert got[mode, "on"]["queueing"]["frame_cycles"][0] == pytest.approx(got[mode, "off"]["frame_cycles"])
    # with every read going to memory the buses are busy enough to queue
    assert got["no-cache", "on"]["frame_ms"] > got["no-cache", "off"]["frame_ms"]
    capsys.readouterr()
    assert main(["run", str(records["frame"]), "--contention", "on"]) == 2
    assert "--memory" in capsys.readouterr().err
    assert main(["sweep", str(records["frame"]), "--P", "4", "--memory", "dash", "--contention", "on"]) == 2
    assert "for run" in capsys.readouterr().err


def test_write_buffer_in_the_memory_model(frame):
    """The default buffer (4 deep, writes at least 60 cycles apart) never fills on a frame's
    pixel writes; a one-deep buffer with no time between accesses does, and its stall is
    exactly the difference from the run without a buffer (one processor: the same order)."""
    from dashsim.caches import WriteBuffer

    on = dashsim.simulate(frame, 1, memory=DashMemory("dash"))
    off = dashsim.simulate(frame, 1, memory=DashMemory("dash", write_buffer=False))
    assert on.memory.levels()["write_buffer_stall_cycles"] == 0
    assert off.memory.write_buffer_stall is None and "write_buffer_stall_cycles" not in off.memory.levels()
    assert on.frame_cycles == off.frame_cycles
    tight = dashsim.simulate(frame, 1, memory=DashMemory("dash", write_buffer=WriteBuffer(1, 0, 0)))
    wb = int(tight.memory.write_buffer_stall.sum())
    assert wb > 0 and tight.stall.sum() - off.stall.sum() == wb
    assert np.array_equal(tight.memory.per_tile, off.memory.per_tile)  # the same accesses, served alike
    with pytest.raises(OptionsError, match="write_buffer"):
        DashMemory("dash", write_buffer=4)
