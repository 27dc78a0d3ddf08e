"""dashsim.caches: hand-worked hits, misses and latencies; the vectorised model equals the
one-access-at-a-time one on random traces."""

import numpy as np
import pytest

from dashsim.caches import CLUSTER, HOME, L1, L2, LOCAL, READS, REMOTE, WRITES, Caches, WriteBuffer
from dashsim.errors import OptionsError

LAT = dict(l1_hit=1, l2_hit=14, local=30, home=100, remote_dirty=135)


def make(P=8, cluster_size=4, n1=4, n2=8, homes=None, lines=64, enabled=True):
    home = np.zeros(lines, np.int16) if homes is None else np.asarray(homes, np.int16)
    return Caches(P, cluster_size, n1, n2, home, LAT, enabled=enabled)


def run(cs, p, lines, writes=None, slow=False):
    x = np.asarray(lines, np.int64)
    w = np.zeros(len(x), bool) if writes is None else np.asarray(writes, bool)
    return (cs.access_slow if slow else cs.access)(p, x, w)


@pytest.mark.parametrize("slow", [False, True])
def test_hand_worked_single_processor(slow):
    # 4 L1 sets, 8 L2 sets; home of every line: cluster 0 (the processor's own)
    cs = make(P=1, cluster_size=1)
    counts, stall = run(cs, 0, [3, 3, 7, 3, 11, 3], slow=slow)
    # 3: miss both, local memory (29 stall);  3: L1 hit;  7: same L1 set (3 mod 4), other L2
    # set (7 mod 8): misses both, local (29), evicts 3 from L1;  3: L1 miss, L2 hit (13);
    # 11: L1 set 3, L2 set 3: evicts 3 from both (local, 29);  3: misses both (local, 29)
    assert counts[READS] == 6 and counts[L1] == 1 and counts[L2] == 1 and counts[LOCAL] == 4
    assert stall == 4 * 29 + 13
    # a repeated trace hits in the warm cache: L1 now holds 3 (set 3) only
    counts, stall = run(cs, 0, [3, 3, 3], slow=slow)
    assert counts[L1] == 3 and stall == 0


@pytest.mark.parametrize("slow", [False, True])
def test_two_lines_of_one_set_evict_each_other(slow):
    cs = make(P=1, cluster_size=1, n1=4, n2=4)
    counts, stall = run(cs, 0, [5, 9, 5, 9, 5], slow=slow)  # 5 and 9: both set 1
    assert counts[L1] == 0 and counts[L2] == 0 and counts[LOCAL] == 5 and stall == 5 * 29
    cs = make(P=1, cluster_size=1, n1=4, n2=8)  # in L2 they no longer conflict
    counts, stall = run(cs, 0, [5, 9, 5, 9, 5], slow=slow)
    assert counts[L1] == 0 and counts[L2] == 3 and counts[LOCAL] == 2 and stall == 2 * 29 + 3 * 13


@pytest.mark.parametrize("slow", [False, True])
def test_cluster_home_and_remote_dirty_latencies(slow):
    # 12 processors in 3 clusters; line 0 homed in cluster 0, line 1 in cluster 1, line 2 in 2
    cs = make(P=12, homes=[0, 1, 2] + [0] * 61)
    assert tuple(run(cs, 0, [0], slow=slow)[0][[LOCAL]]) == (1,)  # own cluster's memory: 30
    assert run(cs, 1, [0], slow=slow)[1] == 29  # p1, same cluster: another cache has it: 30
    assert run(cs, 1, [0], slow=slow)[0][L1] == 1
    counts, stall = run(cs, 4, [0, 2], slow=slow)  # p4 (cluster 1): line 0 from home 0, line 2 from home 2
    assert counts[HOME] == 2 and stall == 2 * 99
    # p8 (cluster 2) writes line 1 (home cluster 1): no stall; every other copy invalidated
    counts, stall = run(cs, 8, [1], [True], slow=slow)
    assert counts[WRITES] == 1 and counts[READS] == 0 and stall == 0
    counts, stall = run(cs, 0, [1], slow=slow)  # p0 (cluster 0): dirty in cluster 2, home 1: 3 hops
    assert counts[REMOTE] == 1 and stall == 134
    counts, stall = run(cs, 4, [1], slow=slow)  # now clean at home (sharing write-back): home is local
    assert counts[LOCAL] == 1 and stall == 29
    # a write invalidates: p0 held line 0; p5 writes it; p0 misses it again
    run(cs, 5, [0], [True], slow=slow)
    counts, stall = run(cs, 0, [0], slow=slow)  # dirty in cluster 1, home 0 = p0's: 2 hops
    assert counts[HOME] == 1 and stall == 99
    counts, stall = run(cs, 2, [0], slow=slow)  # p2, cluster 0: p0's cache has it now
    assert counts[CLUSTER] == 1


@pytest.mark.parametrize("slow", [False, True])
def test_one_cluster_has_nothing_remote(slow):
    rng = np.random.default_rng(3)
    cs = make(P=4, lines=40)
    for _ in range(30):
        p = int(rng.integers(4))
        n = int(rng.integers(1, 30))
        counts, _ = run(cs, p, rng.integers(0, 40, n), rng.random(n) < 0.2, slow=slow)
        assert counts[HOME] == counts[REMOTE] == 0


@pytest.mark.parametrize("buffer", [False, True])
@pytest.mark.parametrize("enabled", [True, False])
@pytest.mark.parametrize("seed", range(6))
def test_fast_equals_slow_on_random_traces(seed, enabled, buffer):
    rng = np.random.default_rng(seed)
    P, lines = int(rng.choice([4, 8, 12, 16])), int(rng.choice([24, 64, 300]))
    homes = rng.integers(0, -(-P // 4), lines)
    n1 = int(rng.choice([2, 4, 8]))
    n2 = n1 * int(rng.choice([1, 2, 4]))
    wb = WriteBuffer(int(rng.integers(1, 5)), int(rng.integers(0, 20)), int(rng.integers(0, 3))) if buffer else None
    a, b = (Caches(P, 4, n1, n2, np.asarray(homes, np.int16), LAT, enabled=enabled, write_buffer=wb) for _ in range(2))
    waits = rng.integers(0, 5, len(a.bus_wait))
    for cs in (a, b):
        cs.bus_wait[:] = waits
        cs.mesh_wait[:] = 3
    hot = rng.integers(0, lines, 6)  # lines written and read by many processors
    for _ in range(200):
        p = int(rng.integers(P))
        n = int(rng.integers(0, 80))
        x = np.where(rng.random(n) < 0.3, rng.choice(hot, n), rng.integers(0, lines, n))
        w = rng.random(n) < rng.choice([0.0, 0.05, 0.3])
        ca, sa = a.access(p, x, w)
        cb, sb = b.access_slow(p, x, w)
        assert np.array_equal(ca, cb) and sa == sb
    for u, v in zip(a.state(), b.state()):
        assert np.array_equal(u, v)
    assert np.array_equal(a.bus_lines, b.bus_lines) and np.array_equal(a.mesh_lines, b.mesh_lines)
    assert np.array_equal(a.wb_stall, b.wb_stall)
    if buffer and wb.spacing < 3 and not seed % 2:  # the random traces fill the buffer: a test that can fail
        assert a.wb_stall.sum() > 0


def test_caching_off_goes_to_memory():
    cs = make(P=8, homes=[0, 1] * 32, enabled=False)
    counts, stall = run(cs, 4, [0, 1, 1, 0], [False, False, True, False])
    assert counts[L1] == 0 and counts[LOCAL] == 1 and counts[HOME] == 2 and stall == 29 + 2 * 99


@pytest.mark.parametrize("slow", [False, True])
def test_write_hitting_l1_still_invalidates_the_others(slow):
    """A batch whose every access hits L1 (here one write) still takes ownership: the fast
    model returned early and left other processors' copies valid (found by the property
    test in test_properties.py)."""
    cs = make(P=8, homes=[0, 1] * 32)
    run(cs, 0, [5])  # p0 reads line 5
    run(cs, 6, [5])  # p6 (another cluster) too
    counts, stall = run(cs, 0, [5], [True], slow=slow)  # p0 writes it: an L1 hit
    assert counts[WRITES] == 1 and stall == 0
    assert cs.owner[5] == 0 and cs.l1[6, 5 % 4] == -1 and cs.l2[6, 5 % 8] == -1


@pytest.mark.parametrize("slow", [False, True])
def test_write_buffer_fills_and_stalls(slow):
    """Six writes one cycle apart into a four-deep buffer that retires a write in 14 cycles
    (each line already in L2): the first four enter at 0, 1, 2, 3 and retire at 14, 28,
    42, 56; the fifth (t = 4) waits for 14 (10 cycles) and retires at 70; the sixth
    issues at 5 + 10 = 15 and waits for 28 (13 cycles): 23 cycles in all."""
    wb = WriteBuffer(depth=4, spacing=1, write_gap=0)
    cs = Caches(4, 4, 8, 16, np.zeros(64, np.int16), LAT, write_buffer=wb)
    run(cs, 0, range(6))  # lines 0-5 into p0's caches (reads: 6 misses to local memory)
    counts, stall = run(cs, 0, range(6), [True] * 6, slow=slow)
    assert counts[WRITES] == 6 and stall == 23 and cs.wb_stall[0] == 23
    # the same writes spaced 14 cycles apart never find the buffer full
    cs2 = Caches(4, 4, 8, 16, np.zeros(64, np.int16), LAT, write_buffer=WriteBuffer(4, 14, 0))
    run(cs2, 0, range(6))
    assert run(cs2, 0, range(6), [True] * 6, slow=slow)[1] == 0
    # a write's own work (write_gap) spaces them too: 6 writes 15 cycles apart never wait
    cs4 = Caches(4, 4, 8, 16, np.zeros(64, np.int16), LAT, write_buffer=WriteBuffer(4, 1, 14))
    run(cs4, 0, range(6))
    assert run(cs4, 0, range(6), [True] * 6, slow=slow)[1] == 0
    # without a buffer model writes never stall
    cs3 = make(P=4)
    run(cs3, 0, range(6))
    assert run(cs3, 0, range(6), [True] * 6, slow=slow)[1] == 0


@pytest.mark.parametrize("slow", [False, True])
def test_write_buffer_drains_a_miss_at_memory_and_reads_delay_writes(slow):
    """Depth 1, spacing 0.  Write 0 misses L2 (home cluster 1, remote for p0: it retires
    after 100 cycles); the read of line 9 that follows misses to local memory (29 cycles of
    stall: it issues at 0, the write has 71 cycles left); the write of line 2 at t = 29
    finds the buffer full and waits 71 cycles."""
    homes = np.zeros(64, np.int16)
    homes[0] = 1
    cs = Caches(8, 4, 8, 16, homes, LAT, write_buffer=WriteBuffer(depth=1, spacing=0, write_gap=0))
    run(cs, 0, [2])  # line 2 in L2
    _, stall = run(cs, 0, [0, 9, 2], [True, False, True], slow=slow)
    assert stall == 29 + 71 and cs.wb_stall[0] == 71


def test_write_buffer_checks_its_numbers():
    with pytest.raises(OptionsError, match="depth"):
        WriteBuffer(depth=0)
    with pytest.raises(OptionsError, match="spacing"):
        WriteBuffer(spacing=-1)
    with pytest.raises(OptionsError, match="write_gap"):
        WriteBuffer(write_gap=1.5)
