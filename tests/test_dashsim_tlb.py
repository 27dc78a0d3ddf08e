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
    n, distinct, entries = [(40, 3, 2), (400, 12, 4), (3000, 90, 56), (2000, 60, 56), (500, 7, 1), (1500, 40, 8)][seed]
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


PROGRAM_ORDER = T.TLB(order="program", pte="free")  # the model before per-processor TLBs


def test_profile_worked_by_hand():
    # two user entries; segments [1 2 1 3] and [3 4 1]
    tlb = T.TLB(entries=10, wired=8)
    lines = np.array([1, 2, 1, 3, 3, 4, 1]) * 256
    pr = T.profile(lines, [0, 4, 7], 16, tlb)
    # from empty: 1 2 miss (first accesses), 1 hits, 3 misses (first); internal misses: none
    assert pr.internal == [0, 0] and pr.first == [[1, 2, 3], [3, 4, 1]]
    assert pr.last == [[3, 1], [1, 4]]  # the TLB after each segment alone, most recent first
    # segment 0 from empty: 3 misses, TLB (3 1)
    n, missed, st = pr.run([], 0)
    assert (n, missed, st) == (3, [1, 2, 3], [3, 1])
    # segment 1 on that TLB: 3 hits (most recent), 4 misses, 1: 3 and 4 are more recent -> miss
    n, missed, st = pr.run(st, 1)
    assert (n, missed, st) == (2, [4, 1], [1, 4])
    # segment 1 on a TLB (1 3): 3 hits (1 more recent, 0 of the segment's pages so far: 1 < 2),
    # 4 misses, 1: 3 and 4 used since -> miss
    assert pr.run([1, 3], 1)[:2] == (2, [4, 1])
    # segment 1 on (9 3): 3 hits; 4 misses; 1 misses (not held)
    assert pr.run([9, 3], 1)[0] == 2
    # a repeat access that misses within the segment is its own, whatever the state:
    # [5 6 7 5] with two entries: 5 is evicted by 7, so the second 5 misses
    pr2 = T.profile(np.array([5, 6, 7, 5]) * 256, [0, 4], 16, tlb)
    assert pr2.internal == [1] and pr2.internal_pages == [[5]]
    assert pr2.run([5, 6], 0) == (2, [7], [5, 7])  # 5 and 6 hit, 7 misses, 5 misses again (internal)


@pytest.mark.parametrize("seed", range(12))
def test_per_processor_tlb_equals_each_processors_stream(seed):
    """Profile.run over each processor's segments, in the order it takes them, equals
    the one-access-at-a-time LRU over that processor's whole stream."""
    rng = np.random.default_rng(seed)
    E = int(rng.integers(1, 9))
    tlb = T.TLB(entries=E + 8)
    S = int(rng.integers(1, 15))
    off = np.concatenate([[0], np.cumsum(rng.integers(0, 40, S))])
    lines = rng.integers(0, int(rng.integers(2, 20)), off[-1]) * 256 + rng.integers(0, 256, off[-1])
    P = int(rng.integers(1, 4))
    order = rng.permutation(S)
    runs = [order[p::P].tolist() for p in range(P)]
    pr = T.profile(lines, off, 16, tlb)
    got = np.zeros(S, np.int64)
    for run in runs:
        st: list = []
        for s in run:
            got[s], _, st = pr.run(st, s)
    assert np.array_equal(got, T.misses_per_processor(lines, off, 16, runs, tlb))
    # one processor in the program's order: the stream model's counts
    st, one = [], []
    for s in range(S):
        n, _, st = pr.run(st, s)
        one.append(n)
    assert one == T.misses_per_segment(lines, off, 16, tlb).tolist()


def test_refills_are_memory_stall(frame):
    """Each tile's refills cost 20 cycles each on top of the caches' stall; off, none (one
    processor, so that both runs take the tiles in the same order through the same caches)."""
    on = dashsim.simulate(frame, 1, memory=DashMemory("dash", tlb=PROGRAM_ORDER))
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
    r8 = dashsim.simulate(frame, 8, memory=DashMemory("dash", tlb=PROGRAM_ORDER))
    assert np.array_equal(r8.memory.tlb_per_tile, a.tlb_per_tile)
    # one processor takes the tiles in the program's order: its own TLB counts the same
    mine = dashsim.simulate(frame, 1, memory=DashMemory("dash", tlb=T.TLB(pte="free")))
    assert np.array_equal(mine.memory.tlb_per_tile, a.tlb_per_tile)


def test_per_processor_tlbs_in_the_frame(frame):
    """On 4 processors each processor's TLB follows the tiles it took, in the order it took
    them (the tile-start times): the reference LRU over each processor's own stream."""
    from dashsim.accesses import AccessTrace
    from dashsim.layout import relocate

    r = dashsim.simulate(frame, 4, memory=DashMemory("dash", tlb=T.TLB(pte="free")))
    owner, start = r.owner.ravel(), r.tile_start.ravel()
    runs = [sorted(np.flatnonzero(owner == p).tolist(), key=lambda t: start[t]) for p in range(4)]
    model = DashMemory("dash")
    model.start_frame(r.machine, frame)
    model._tile_streams(frame.tile)
    want = T.misses_per_processor(model.t_lines, model.t_off, 16, runs)
    assert np.array_equal(r.memory.tlb_per_tile, want)
    assert relocate(AccessTrace.load(frame.accesses), "c-program") is model.trace


def test_page_table_entries_are_read_through_the_caches(frame):
    """With pte="cached" every refill also reads its page-table entry (one more read per
    refill, served by the caches: 4 entries share a 16-byte line); "free" reads nothing."""
    cached = dashsim.simulate(frame, 1, memory=DashMemory("dash"))
    free = dashsim.simulate(frame, 1, memory=DashMemory("dash", tlb=T.TLB(pte="free")))
    a, b = cached.memory, free.memory
    assert np.array_equal(a.tlb_per_tile, b.tlb_per_tile)
    reads = a.counts.index("reads")
    assert np.array_equal(a.per_tile[:, reads] - b.per_tile[:, reads], a.tlb_per_tile)
    assert (a.tile_stall >= b.tile_stall).all() and a.tile_stall.sum() > b.tile_stall.sum()
    with pytest.raises(OptionsError, match="page-table entry"):
        T.TLB(pte="never")
    with pytest.raises(OptionsError, match="TLB order"):
        T.TLB(order="random")


def test_adaptive_rays_refill(records):
    aw = dashsim.AdaptiveWork.load(records["trace"])
    on = dashsim.simulate(aw, 4, memory=DashMemory("dash", tlb=PROGRAM_ORDER))
    on.check()
    n = on.memory.tlb_per_processor.sum()
    assert n > 0 and on.memory.tlb_per_tile.sum() == n
    one = dashsim.simulate(aw, 1, memory=DashMemory("dash", tlb=PROGRAM_ORDER))
    one_off = dashsim.simulate(aw, 1, memory=DashMemory("dash", tlb=False))
    assert one.stall.sum() - one_off.stall.sum() == 20 * one.memory.tlb_per_processor.sum()
    assert one.memory.tlb_per_processor.sum() == n  # each ray's own, whoever traces it
    # per-processor TLBs (the default): rays that share pages on one processor refill less
    # or more than the program's order, each charged to the processor that took it
    mine = dashsim.simulate(aw, 4, memory=DashMemory("dash"))
    mine.check()
    m = mine.memory.tlb_per_tile.sum()
    assert m > 0 and mine.memory.tlb_per_processor.sum() == m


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
    assert sum(model._ray_sample_counts()) == int(np.asarray(frame.count("samples")).sum())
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
