"""Hand-worked frames: every cycle below was computed by hand from the documented model.

Model recap (dashsim.machine / partition / frame docstrings):
* a queue access by p: travel ``lat`` -> wait while held -> hold ``lat + 10`` -> release;
  lat = 30 if the queue's home is p's cluster, else 100;
* a barrier: arrival costs lat(p -> cluster 0); everyone leaves at last arrival + release,
  release = 30 with one cluster, 100 with several;
* frame-barrier time is idle, everything else waiting is sync.
"""

import numpy as np
import pytest

from dashsim import Costs, FrameWork, Machine, simulate


def _log(r):
    return [tuple(e) for e in r.log]


# Tiles in one row, costs 1000 1000 3000 500; P = 2 gives blocks {0, 1} and {2, 3}.
ROW = [[1000, 1000, 3000, 500]]


def test_two_processors_one_steal_one_cluster():
    """Both processors in cluster 0: every lock access is local (30 + 40 = 70 cycles).

    t=0     both arrive at the shading barrier (no entries), arrival done at 30;
            release 30 + 30 = 60.
    P0 60-130 takes t0 (queue 0), computes 130-1130; 1130-1200 takes t1, 1200-2200;
       2200-2270 finds queue 0 empty; 2270-2340 steals t3 from queue 1, 2340-2840;
       2840-2910 finds queue 1 empty -> next is itself: done; frame barrier from 2910.
    P1 60-130 takes t2, computes 130-3130; 3130-3200 queue 1 empty; 3200-3270 queue 0
       empty; done; frame barrier from 3270, arrival done 3300, release 3330.
    P0: busy 2500, sync 60 + 5 x 70 = 410, idle 3330 - 2910 = 420  (sum 3330)
    P1: busy 3000, sync 60 + 3 x 70 = 270, idle 3330 - 3270 = 60   (sum 3330)
    """
    r = simulate(FrameWork.from_cycles(ROW), 2, "task-queue", log=True)
    assert _log(r) == [
        (0, 0, "arrive", "shade"),
        (0, 1, "arrive", "shade"),
        (60, 0, "leave", "shade"),
        (60, 1, "leave", "shade"),
        (130, 0, "take", (0, 0)),
        (130, 0, "start", 0),
        (130, 1, "take", (1, 2)),
        (130, 1, "start", 2),
        (1130, 0, "end", 0),
        (1200, 0, "take", (0, 1)),
        (1200, 0, "start", 1),
        (2200, 0, "end", 1),
        (2270, 0, "empty", 0),
        (2340, 0, "take", (1, 3)),
        (2340, 0, "start", 3),
        (2840, 0, "end", 3),
        (2910, 0, "empty", 1),
        (2910, 0, "arrive", "frame"),
        (3130, 1, "end", 2),
        (3200, 1, "empty", 1),
        (3270, 1, "empty", 0),
        (3270, 1, "arrive", "frame"),
        (3330, 0, "leave", "frame"),
        (3330, 1, "leave", "frame"),
    ]
    assert r.frame_cycles == 3330
    assert r.busy.tolist() == [2500, 3000]
    assert r.sync.tolist() == [410, 270]
    assert r.idle.tolist() == [420, 60]
    assert r.stall.tolist() == [0, 0]
    assert r.lock_wait.tolist() == [0, 0]
    assert r.barrier_wait.tolist() == [60, 60]
    assert r.processor_time.tolist() == [2850, 3210]  # 2910 - 60, 3270 - 60
    assert r.steals.tolist() == [1, 0]
    assert r.accesses.tolist() == [5, 3]
    assert r.owner.tolist() == [[0, 0, 1, 0]]
    assert r.initial_owner.tolist() == [[0, 0, 1, 1]]
    assert r.tile_start.tolist() == [[130, 1200, 130, 2340]]
    assert r.tile_end.tolist() == [[1130, 2200, 3130, 2840]]
    assert r.baseline_cycles == 5500  # sequential SGI: the 4 tiles, no locks, no barriers
    assert r.speedup == pytest.approx(5500 / 3330)
    r.check()


def test_two_clusters_remote_steal_and_lock_contention():
    """Clusters of 1 processor: P1 and queue 1 live in cluster 1, so cross accesses cost
    100 + 110 = 210 cycles, local ones 70; barriers: P0 arrives in 30, P1 in 100, release 100.

    shading barrier: P0 arrival done 30, P1 100 -> release at 200.
    P0 200-270 takes t0, 270-1270; 1270-1340 takes t1, 1340-2340; 2340-2410 q0 empty;
       2410 -> request reaches lock 1 at 2510 (free), holds to 2620: steals t3, 2620-3120;
       3120 -> lock 1 at 3220, holds to 3330: q1 empty; next is itself: frame barrier at 3330.
    P1 200-270 takes t2, 270-3270; 3270 -> lock 1 at 3300, but P0 holds it until 3330:
       waits 30, holds 3330-3370: empty; 3370 -> lock 0 (remote) at 3470, holds to 3580:
       empty; done; frame barrier at 3580, arrival done 3680, release at 3780.
    P0: busy 2500, sync 200 + 70 + 70 + 70 + 210 + 210 = 830, idle 3780 - 3330 = 450
    P1: busy 3000, sync 200 + 70 + 100 + 210 = 580 (30 of it lock wait), idle 200
    """
    m = Machine(P=2, cluster_size=1)
    r = simulate(FrameWork.from_cycles(ROW), 2, "task-queue", machine=m, log=True)
    assert _log(r) == [
        (0, 0, "arrive", "shade"),
        (0, 1, "arrive", "shade"),
        (200, 0, "leave", "shade"),
        (200, 1, "leave", "shade"),
        (270, 0, "take", (0, 0)),
        (270, 0, "start", 0),
        (270, 1, "take", (1, 2)),
        (270, 1, "start", 2),
        (1270, 0, "end", 0),
        (1340, 0, "take", (0, 1)),
        (1340, 0, "start", 1),
        (2340, 0, "end", 1),
        (2410, 0, "empty", 0),
        (2620, 0, "take", (1, 3)),
        (2620, 0, "start", 3),
        (3120, 0, "end", 3),
        (3270, 1, "end", 2),
        (3300, 1, "wait", 1),
        (3330, 0, "empty", 1),
        (3330, 0, "arrive", "frame"),
        (3370, 1, "empty", 1),
        (3580, 1, "empty", 0),
        (3580, 1, "arrive", "frame"),
        (3780, 0, "leave", "frame"),
        (3780, 1, "leave", "frame"),
    ]
    assert r.frame_cycles == 3780
    assert r.busy.tolist() == [2500, 3000]
    assert r.sync.tolist() == [830, 580]
    assert r.idle.tolist() == [450, 200]
    assert r.lock_wait.tolist() == [0, 30]
    r.check()


def test_central_queue_contention():
    """One queue in cluster 0, tiles 100 100 100.

    Both leave the shading barrier at 60 and reach the lock at 90; P0 (scheduled first)
    gets it and holds 90-130 (t0); P1 waits 90-130, holds 130-170 (t1).  P0 computes
    130-230, then 230-300 takes t2 (its hold ends at 300, just as P1's request arrives),
    computes 300-400.  P1 computes 170-270, 270-300 travel, gets the lock at 300 after P0
    releases it, holds to 340: empty; frame barrier from 340.  P0 400-470 empty; frame
    barrier from 470, arrival done 500, release 530.
    P0: busy 200, sync 60 + 3 x 70 = 270, idle 530 - 470 = 60.
    P1: busy 100, sync 60 + 110 (60-170: 30 travel, 40 wait, 40 hold) + 70 (270-340;
        no wait, the lock is free at 300) = 240, idle 530 - 340 = 190.
    """
    r = simulate(FrameWork.from_cycles([[100, 100, 100]]), 2, "central-queue", log=True)
    assert _log(r) == [
        (0, 0, "arrive", "shade"),
        (0, 1, "arrive", "shade"),
        (60, 0, "leave", "shade"),
        (60, 1, "leave", "shade"),
        (90, 1, "wait", 0),
        (130, 0, "take", (0, 0)),
        (130, 0, "start", 0),
        (170, 1, "take", (0, 1)),
        (170, 1, "start", 1),
        (230, 0, "end", 0),
        (270, 1, "end", 1),
        (300, 0, "take", (0, 2)),
        (300, 0, "start", 2),
        (340, 1, "empty", 0),
        (340, 1, "arrive", "frame"),
        (400, 0, "end", 2),
        (470, 0, "empty", 0),
        (470, 0, "arrive", "frame"),
        (530, 1, "leave", "frame"),
        (530, 0, "leave", "frame"),
    ]
    assert r.frame_cycles == 530
    assert r.busy.tolist() == [200, 100]
    assert r.sync.tolist() == [270, 240]
    assert r.idle.tolist() == [60, 190]
    assert r.lock_wait.tolist() == [0, 40]
    assert (r.initial_owner == -1).all()
    r.check()


@pytest.mark.parametrize(
    "scheme, frame, busy, idle",
    [
        # blocks {0,1} {2,3}: P0 2000, P1 3500 of compute after the barrier at 60;
        # P1 arrives at 3560 -> release 3590 + 30 = 3620.
        ("static-contiguous", 3620, [2000, 3500], [3620 - 2060, 3620 - 3560]),
        # round robin: P0 tiles 0, 2 (4000), P1 tiles 1, 3 (1500): release 4060 + 60.
        ("static-interleaved", 4120, [4000, 1500], [4120 - 4060, 4120 - 1560]),
    ],
)
def test_static_schemes(scheme, frame, busy, idle):
    r = simulate(FrameWork.from_cycles(ROW), 2, scheme)
    assert r.frame_cycles == frame
    assert r.busy.tolist() == busy
    assert r.sync.tolist() == [60, 60]  # the shading barrier only: no locks
    assert r.idle.tolist() == idle
    assert r.accesses.tolist() == [0, 0]
    r.check()


def test_phases_shading_and_interpolation():
    """3 table entries at 10 cycles and 5 pixels to interpolate at 5 cycles, P = 2.

    shading: split(3, 2) -> P0 1 entry (10), P1 2 (20); arrivals done 40 and 50;
    release 80.  Tiles (static interleaved): P0 100 -> 180, P1 200 -> 280.  Trace barrier:
    arrivals done 210 and 310, release 340.  Interpolation: split(5, 2) -> P0 2 pixels
    (10), P1 3 (15): P0 340-350, P1 340-355; frame barrier arrivals done 380 and 385,
    release 415.
    P0: busy 10 + 100 + 10 = 120, sync 70 + 160 = 230, idle 415 - 350 = 65.
    P1: busy 20 + 200 + 15 = 235, sync 60 + 60 = 120, idle 415 - 355 = 60.
    """
    w = FrameWork(
        tile=8, image_shape=(8, 16), counts={"pixels_interpolated": [[3, 2]]}, shading_entries=3, cycles=[[100, 200]]
    )
    costs = Costs(ray=0, sample=0, cell=0, pixel=5, entry=10)
    r = simulate(w, 2, "static-interleaved", costs=costs, log=True)
    assert r.frame_cycles == 415
    assert r.busy.tolist() == [120, 235]
    assert r.sync.tolist() == [230, 120]
    assert r.idle.tolist() == [65, 60]
    assert r.barrier_wait.tolist() == [230, 120]  # all of sync: no queue in static schemes
    assert r.processor_time.tolist() == [120, 235]  # = busy: the per-processor rendering time
    leaves = [(t, p, a) for t, p, what, a in r.log if what == "leave"]
    assert leaves == [
        (80, 0, "shade"),
        (80, 1, "shade"),
        (340, 0, "trace"),
        (340, 1, "trace"),
        (415, 0, "frame"),
        (415, 1, "frame"),
    ]
    assert r.baseline_cycles == 30 + 300 + 25
    assert r.adaptive_protocol is False
    r.check()


def test_timeline_segments_tile_the_frame():
    r = simulate(FrameWork.from_cycles(ROW), 2, "task-queue", machine=Machine(P=2, cluster_size=1))
    for p, segs in enumerate(r.segments):
        t = 0
        for t0, t1, _cat, _tile in segs:
            assert t0 == t and t1 >= t0
            t = t1
        assert t == r.frame_cycles - r.idle[p]  # the frame barrier's idle follows
        by_cat = np.zeros(4, np.int64)
        for t0, t1, cat, _ in segs:
            by_cat[cat] += t1 - t0
        assert by_cat.tolist() == [r.busy[p], r.stall[p], r.sync[p], 0]
