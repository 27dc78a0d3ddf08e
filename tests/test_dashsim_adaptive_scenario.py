"""The corner-pixel protocol, hand-worked: exact cycle logs for tiny hand-made traces.

No renderer involved: the traces are written out by hand (what ``AdaptiveTrace`` records).
"""

import types

import numpy as np
import pytest

from dashsim import AdaptiveWork, Costs, Machine, simulate

W, H = 8, 4  # image: two 4 x 4 tiles side by side, wmax 4


def hand_trace(samples_40: int):
    """An 8 x 4 image, tiles 0 (x 0-3) and 1 (x 4-7), wmax 4, threshold 16 (paper's '>').

    Top-level regions (side 4): A = (0, 0) in tile 0, corners (0,0) and (4,0) (the bottom
    ones, y = 4, lie outside); B = (4, 0) in tile 1, corner (4,0) only.  Grey values on the
    0-255 scale: (0,0) = 0, (4,0) = 20, every other pixel 10.  A differs by 20 > 16: it
    splits into (2,0,0) (2,2,0) (2,0,2) (2,2,2), each of which differs by at most 10, so
    the traced set is (0,0) (2,0) (4,0) (0,2) (2,2) (4,2).  B (one corner) never splits.
    Samples: (0,0) 2, (4,0) ``samples_40``, the rest 0.
    """
    grey = np.full((H, W), 10.0)
    grey[0, 0], grey[0, 4] = 0.0, 20.0
    traced = np.zeros((H, W), bool)
    for x, y in [(0, 0), (2, 0), (4, 0), (0, 2), (2, 2), (4, 2)]:
        traced[y, x] = True
    colour = np.zeros((H, W, 4), np.float32)
    colour[..., :3] = (grey / 255.0)[..., None]
    colour[..., 3] = 1.0
    colour[~traced] = 0
    samples = np.zeros((H, W), np.int32)
    samples[0, 0], samples[0, 4] = 2, samples_40
    xy = [(0, 0), (4, 0), (0, 0), (2, 0), (0, 2), (2, 2)]
    return types.SimpleNamespace(
        wmax=4,
        tile=4,
        width=W,
        height=H,
        region_size=np.array([4, 4, 2, 2, 2, 2]),
        region_xy=np.array(xy),
        region_tile=np.array([0, 1, 0, 0, 0, 0]),
        region_corners=np.array(
            [[0, 4, -1, -1], [4, -1, -1, -1], [0, 2, 16, 18], [2, 4, 18, 20], [16, 18, -1, -1], [18, 20, -1, -1]]
        ),
        region_split=np.array([True, False, False, False, False, False]),
        region_parent=np.array([-1, -1, 0, 0, 0, 0]),
        traced=traced,
        traced_level=np.where(traced, 0, -1),
        samples=samples,
        cells_visited=np.zeros((H, W), np.int32),
        cells_skipped=np.zeros((H, W), np.int32),
        colour=colour,
    )


COSTS = Costs(ray=100, sample=10, cell=0, pixel=5, entry=0)


def test_corner_in_progress_goes_to_the_wait_queue_and_resolves_by_busy_waiting():
    """P = 2 (one cluster: every latency 30), static-contiguous: P0 has tile 0, P1 tile 1.

    Rays cost 100 + 10 x samples: (0,0) 120, (4,0) 200, the others 100.
    t=0    both arrive at the shading barrier (no entries); arrival done 30, release 60.
    t=60   P0 starts tile 0, region A: (0,0) untraced -> P0 traces it, 60-180.
           P1 starts tile 1, region B: (4,0) untraced -> P1 traces it, 60-260.
    t=180  P0: (4,0) is in progress on P1, so A's difference is over (0,0) alone: 0, not
           above 16 -> A goes to P0's wait queue.  Tile 0 ends.  No more tiles: P0 drains
           its wait queue: A again, (4,0) still in progress -> busy wait from 180.
    t=260  P1: (4,0) traced; B (one corner) keeps; tile 1 ends; P1 arrives at the trace
           barrier (arrival done 290).  P0 is woken and sees the value 30 cycles later.
    t=290  P0: A with both corners, 20 > 16 -> split.  (2,0,0): traces (2,0) 290-390,
           (0,2) 390-490, (2,2) 490-590; keeps at 590.  (2,2,0): traces (4,2) 590-690,
           keeps; (2,0,2) and (2,2,2) keep at 690.  Trace barrier at 690, done 720,
           release 750.
    Interpolation: 32 - 6 = 26 pixels, 13 each at 5 cycles: 750-815; frame barrier
           arrival done 845, release 875.
    P0: busy 120 + 400 + 65 = 585; sync 60 + 110 (busy wait 180-290) + 60 (750 - 690) = 230;
        idle 60.  P1: busy 200 + 65 = 265; sync 60 + 490 (750 - 260) = 550; idle 60.
    Baseline (sequential): 120 + 200 + 4 x 100 rays + 26 x 5 = 850.
    """
    aw = AdaptiveWork.load(hand_trace(10), 16, ">", shading_entries=0)
    r = simulate(aw, 2, "static-contiguous", costs=COSTS, log=True)
    assert [tuple(e) for e in r.log] == [
        (0, 0, "arrive", "shade"),
        (0, 1, "arrive", "shade"),
        # a process runs until it yields: P0 starts its ray before P1 leaves the barrier
        (60, 0, "leave", "shade"),
        (60, 0, "start", 0),
        (60, 0, "ray", (0, 0)),
        (60, 1, "leave", "shade"),
        (60, 1, "start", 1),
        (60, 1, "ray", (4, 0)),
        (180, 0, "traced", (0, 0)),
        (180, 0, "defer", (4, 0, 0)),
        (180, 0, "end", 0),
        (180, 0, "resume", (4, 0, 0)),
        (180, 0, "spin", (4, 0)),
        (260, 1, "traced", (4, 0)),
        (260, 1, "keep", (4, 4, 0)),
        (260, 1, "end", 1),
        (260, 1, "arrive", "trace"),
        (290, 0, "seen", (4, 0)),
        (290, 0, "split", (4, 0, 0)),
        (290, 0, "ray", (2, 0)),
        (390, 0, "traced", (2, 0)),
        (390, 0, "ray", (0, 2)),
        (490, 0, "traced", (0, 2)),
        (490, 0, "ray", (2, 2)),
        (590, 0, "traced", (2, 2)),
        (590, 0, "keep", (2, 0, 0)),
        (590, 0, "ray", (4, 2)),
        (690, 0, "traced", (4, 2)),
        (690, 0, "keep", (2, 2, 0)),
        (690, 0, "keep", (2, 0, 2)),
        (690, 0, "keep", (2, 2, 2)),
        (690, 0, "arrive", "trace"),
        (750, 1, "leave", "trace"),
        (750, 0, "leave", "trace"),
        (815, 1, "arrive", "frame"),
        (815, 0, "arrive", "frame"),
        (875, 1, "leave", "frame"),
        (875, 0, "leave", "frame"),
    ]
    assert r.frame_cycles == 875
    assert r.busy.tolist() == [585, 265]
    assert r.sync.tolist() == [230, 550]
    assert r.idle.tolist() == [60, 60]
    assert r.stall.tolist() == [0, 0]
    assert r.barrier_wait.tolist() == [120, 550]
    assert r.tile_start.tolist() == [[60, 60]] and r.tile_end.tolist() == [[180, 260]]
    assert r.baseline_cycles == 850 and r.work_cycles == 850
    a = r.adaptive
    assert r.adaptive_protocol
    assert a.wait_entries.tolist() == [1, 0]
    assert a.busy_waits.tolist() == [1, 0]
    assert a.busy_wait_cycles.tolist() == [110, 0]
    assert a.early_splits.tolist() == [0, 0]
    assert a.rays.tolist() == [5, 1]
    # (4,0), traced by P1, is used by P0's decisions of A and of (2,2,0)
    assert a.shared_corners == 1 and a.shared_uses == 2 and r.shared_corners() == 1
    owner = np.full((H, W), -1)
    for x, y in [(0, 0), (2, 0), (0, 2), (2, 2), (4, 2)]:
        owner[y, x] = 0
    owner[0, 4] = 1
    assert a.pixel_owner.tolist() == owner.tolist()
    assert a.region_split.tolist() == [True, False, False, False, False, False]
    assert a.region_decider.tolist() == [0, 1, 0, 0, 0, 0]
    assert a.region_deferred.tolist() == [True, False, False, False, False, False]
    assert a.matches_serial, a.problems
    r.check()
    # the timeline tiles the frame up to the frame barrier: the busy wait is a sync segment
    segs = [(t0, t1, cat) for t0, t1, cat, _ in r.segments[0]]
    assert (180, 290, 2) in segs
    assert sum(t1 - t0 for t0, t1, _ in segs) == r.frame_cycles - r.idle[0]


def test_corner_already_traced_needs_no_wait_queue():
    """The same frame with (4,0) cheap (0 samples: 100 cycles): P1 has traced it (60-160)
    before P0 decides A at 180, so A splits at once: children 180-580, trace barrier
    arrival 580, done 610, release 640; interpolation 640-705; frame release 765."""
    aw = AdaptiveWork.load(hand_trace(0), 16, ">", shading_entries=0)
    r = simulate(aw, 2, "static-contiguous", costs=COSTS, log=True)
    assert r.frame_cycles == 765
    assert (180, 0, "split", (4, 0, 0)) in r.log
    a = r.adaptive
    assert a.wait_entries.tolist() == [0, 0] and a.busy_wait_cycles.tolist() == [0, 0]
    assert a.shared_corners == 1
    assert r.busy.tolist() == [120 + 400 + 65, 100 + 65]
    r.check()


def test_busy_wait_across_clusters_sees_the_pixel_later():
    """Clusters of one processor: the value crosses the mesh (100 instead of 30 cycles).
    Barriers: P0 arrives in 30, P1 in 100, release 100 -> tracing starts at 200; P0's
    ray (0,0) 200-320, busy wait from 320 until (4,0) is traced at 400, seen at 500."""
    aw = AdaptiveWork.load(hand_trace(10), 16, ">", shading_entries=0)
    r = simulate(aw, 2, "static-contiguous", costs=COSTS, machine=Machine(P=2, cluster_size=1), log=True)
    assert (320, 0, "spin", (4, 0)) in r.log and (500, 0, "seen", (4, 0)) in r.log
    assert r.adaptive.busy_wait_cycles.tolist() == [180, 0]
    r.check()


@pytest.mark.parametrize("scheme", ["task-queue", "central-queue", "static-interleaved"])
def test_every_scheme_reproduces_the_hand_frame(scheme):
    aw = AdaptiveWork.load(hand_trace(10), 16, ">", shading_entries=0)
    for P in (1, 2, 3):
        r = simulate(aw, P, scheme, costs=COSTS)
        r.check()
        assert r.adaptive.traced.tolist() == aw.traced.tolist()
        assert r.work_cycles == r.baseline_cycles == 850
        if P == 1:
            assert r.adaptive.wait_entries.sum() == 0 and r.adaptive.shared_corners == 0


def test_the_rule_is_checked_against_the_record():
    tr = hand_trace(10)
    with pytest.raises(ValueError, match="does not reproduce"):
        AdaptiveWork.load(tr, 25, ">")  # 20 is not above 25: A would not split
    with pytest.raises(ValueError, match="compare"):
        AdaptiveWork.load(tr, 16, "<")
    # threshold 0 always splits: side-2 regions would split too and need untraced pixels
    with pytest.raises(ValueError, match="did not trace"):
        AdaptiveWork.load(tr, 0, ">")
    # the replay recomputes decisions: a record whose split flags lie is rejected
    tr.region_split = np.array([True, True, False, False, False, False])
    with pytest.raises(ValueError, match="differ"):
        AdaptiveWork.load(tr, 16, ">")
    with pytest.raises(ValueError, match="multiple of wmax"):
        AdaptiveWork.load(hand_trace(10), 16, ">").at_tile(6)
