"""The R3000's TLB (dashsim.tlb): misses and hits worked by hand, the fast stream model equal
to the one-access-at-a-time reference, and its refills in the memory model's stalls."""

import numpy as np
import pytest

import dashsim
from dashsim import tlb as T
from dashsim.cli import main
from dashsim.errors import OptionsError
from dashsim.memory import DashMemory


def test_misses_and_hits_worked_by_hand():
    # two entries: 1 miss, 2 miss, 1 hit (1 most recent), 3 miss evicting 2, 1 hit, 2 miss evicting 3
    pages = [1, 2, 1, 3, 1, 2]
    want = [True, True, False, True, False, True]
    assert T.misses(pages, 2).tolist() == want == T.misses_slow(pages, 2).tolist()
    # repeats of the page before always hit and leave the order alone: 1 1 2 2 1 3 3 2
    pages = [1, 1, 2, 2, 1, 3, 3, 2]
    assert T.misses(pages, 2).tolist() == [True, False, True, False, False, True, False, True]
    # one entry: every page change misses
    assert T.misses([5, 5, 6, 5, 5], 1).tolist() == [True, False, True, True, False]
    assert T.misses([], 4).tolist() == []


@pytest.mark.parametrize("seed", range(6))
def test_fast_model_equals_the_reference(seed):
    rng = np.random.default_rng(seed)
    n, distinct, entries = [(40, 3, 2), (400, 12, 4), (3000, 90, 56), (2000, 60, 56), (500, 7, 1),
                            (1500, 40, 8)][seed]
    pages = np.repeat(rng.integers(0, distinct, n), rng.integers(1, 4, n))
    assert np.array_equal(T.misses(pages, entries), T.misses_slow(pages, entries))


def test_misses_per_segment_counts_pages_of_lines():
    # 16-byte lines, 4 KB pages: 256 lines a page; one user entry
    tlb = T.TLB(entries=9, wired=8)
    lines = np.array([0, 255, 256, 0, 511, 512, 1024])  # pages 0 0 1 0 1 2 4
    assert T.misses_per_segment(lines, [0, 3, 7], 16, tlb).tolist() == [2, 4]
    assert T.misses_per_segment(lines, [0, 7], 16).tolist() == [4]  # 56 entries: each page once
    with pytest.raises(OptionsError, match="leave none"):
        T.TLB(entries=8, wired=8)
    with pytest.raises(OptionsError, match="power of two"):
        T.TLB(page_bytes=3000)


@pytest.fixture(scope="module")
def frame(records):
    return dashsim.FrameWork.load(records["frame"])


def test_refills_are_memory_stall(frame):
    """Each tile's refills cost 20 cycles each on top of the caches' stall; off, none (one
    processor, so that both runs take the tiles in the same order through the same caches)."""
    on = dashsim.simulate(frame, 1, memory=DashMemory("dash"))
    off = dashsim.simulate(frame, 1, memory=DashMemory("dash", tlb=False))
    a, b = on.memory, off.memory
    assert b.tlb_per_tile is None and "tlb_misses" not in b.levels()
    assert a.tlb_per_tile.sum() == a.levels()["tlb_misses"] > 0
    assert np.array_equal(a.per_tile, b.per_tile)  # the caches saw the same accesses
    assert np.array_equal(a.tile_stall - b.tile_stall, 20 * a.tlb_per_tile)
    # every page the frame touches misses at least once; at most every page change misses
    tr = frame.accesses
    lines, _, _ = tr.streams(16)
    pages = lines // 256
    assert len(np.unique(pages)) <= a.tlb_per_tile.sum() <= 1 + np.count_nonzero(np.diff(pages))
    # the SGI baseline refills the same pages in the same (scan-line) order
    assert on.baseline_cycles - off.baseline_cycles == 20 * a.tlb_per_tile.sum()
    # on 8 processors the refills are the same tiles' (their schedule moves with the stalls)
    r8 = dashsim.simulate(frame, 8, memory=DashMemory("dash"))
    assert np.array_equal(r8.memory.tlb_per_tile, a.tlb_per_tile)


def test_adaptive_rays_refill(records):
    aw = dashsim.AdaptiveWork.load(records["trace"])
    on = dashsim.simulate(aw, 4, memory=DashMemory("dash"))
    on.check()
    n = on.memory.tlb_per_processor.sum()
    assert n > 0 and on.memory.tlb_per_tile.sum() == n
    one = dashsim.simulate(aw, 1, memory=DashMemory("dash"))
    one_off = dashsim.simulate(aw, 1, memory=DashMemory("dash", tlb=False))
    assert one.stall.sum() - one_off.stall.sum() == 20 * one.memory.tlb_per_processor.sum()
    assert one.memory.tlb_per_processor.sum() == n  # each ray's own, whoever traces it


def test_cli_tlb_switch(records, capsys):
    assert main(["run", str(records["frame"]), "--P", "4", "--memory", "dash", "--tlb", "off"]) == 0
    assert "tlb_misses" not in capsys.readouterr().out
    assert main(["run", str(records["frame"]), "--P", "4", "--memory", "dash"]) == 0
    assert "tlb_misses" in capsys.readouterr().out


def test_hidden_misses_the_one_calibration(frame, records):
    """Hidden misses per sample cost the memory latency each, per tile on one processor and
    per ray in an adaptive frame; calibrated, the SGI's stall is the share asked for."""
    from dashsim import calibration as K
    from dashsim import costs as C
    from dashsim.frame import sequential_cycles
    from dashsim.machine import Machine

    k = 1.5
    on = dashsim.simulate(frame, 1, memory=DashMemory("dash", hidden_misses=k))
    off = dashsim.simulate(frame, 1, memory=DashMemory("dash"))
    model = DashMemory("dash", hidden_misses=k)
    model.start_frame(Machine(P=1), frame)
    lat = model._hidden_lat[0]
    # one DASH processor spills pages to idle clusters: between local and remote
    assert 30 <= lat <= 100
    want = sum(round(k * s * lat) for s in np.asarray(frame.count("samples")).ravel().tolist())
    assert on.memory.hidden_stall.sum() == want == on.stall.sum() - off.stall.sum()
    assert on.memory.levels()["hidden_stall_cycles"] == want and off.memory.hidden_stall is None
    # a ray's samples are its depth-cueing reads: the trace and the counters agree
    assert sum(model._ray_samples) == int(np.asarray(frame.count("samples")).sum())
    # the SGI: every hidden miss is a local one with the 64-byte line's fill, 55 cycles
    sgi = DashMemory("dash", hidden_misses=k).baseline()
    sgi.start_frame(Machine.sgi_4d320(), frame)
    assert sgi._hidden_lat == [55.0]
    # calibrated on a share, the modelled SGI stall is that share of the paper's time
    kk = K.calibrate_hidden_misses(frame, share=0.3)
    zero = C.Costs(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    stall = sequential_cycles(frame, zero, DashMemory("dash", hidden_misses=kk).baseline())
    whole = C.paper_uniprocessor_cycles("head", "nonadaptive")
    assert stall == pytest.approx(0.3 * whole, rel=1e-4)
    with pytest.raises(OptionsError, match="hidden_misses"):
        DashMemory("dash", hidden_misses=float("nan"))
    with pytest.raises(OptionsError, match="already"):
        K.calibrate_hidden_misses(frame, share=1e-9)
    # an adaptive frame charges each ray its own samples' hidden misses
    aw = dashsim.AdaptiveWork.load(records["trace"])
    a_on = dashsim.simulate(aw, 2, memory=DashMemory("dash", hidden_misses=k))
    a_on.check()
    assert a_on.memory.hidden_stall.sum() > 0
