"""Invariants on random tile costs, for every scheme and several P."""

import numpy as np
import pytest

from dashsim import SCHEMES, Costs, FrameWork, Machine, simulate

PS = [1, 2, 3, 7, 16, 48, 64]


def _random_frame(seed, grid=(13, 11), zero_frac=0.3):
    rng = np.random.default_rng(seed)
    c = rng.integers(0, 50_000, grid)
    c[rng.random(grid) < zero_frac] = 0  # empty tiles, as outside the head
    return FrameWork(
        tile=8,
        image_shape=(grid[0] * 8 - 3, grid[1] * 8 - 5),
        shading_entries=97,
        counts={"pixels_interpolated": rng.integers(0, 40, grid)},
        cycles=c,
    )


COSTS = Costs(ray=0, sample=0, cell=0, pixel=7.5, entry=33.3)


@pytest.mark.parametrize("scheme", sorted(SCHEMES))
@pytest.mark.parametrize("P", PS)
def test_invariants(scheme, P):
    w = _random_frame(P)
    r = simulate(w, P, scheme, costs=COSTS)
    r.check()  # categories sum to the frame per processor; every tile traced once
    assert (r.visits == 1).all()
    assert (r.owner >= 0).all() and (r.owner < P).all()
    # work is conserved: the busy cycles are the frame's compute, however it was split
    total = int(w.cycles.sum()) + round(97 * 33.3) + round(int(w.count("pixels_interpolated").sum()) * 7.5)
    assert r.work_cycles == total == r.baseline_cycles
    assert r.tiles.sum() == w.ntiles
    assert r.frame_cycles * P >= total
    assert r.speedup <= P
    assert (r.stall == 0).all()  # no memory model yet
    if scheme.startswith("static"):
        assert (r.owner == r.initial_owner).all() and r.accesses.sum() == 0
    else:
        # every tile taken costs one access; each processor also finds every queue empty once
        n_queues = P if scheme.startswith("task-queue") else 1
        assert r.accesses.sum() == w.ntiles + P * n_queues
    if scheme.startswith("task-queue"):
        stolen = (r.owner != r.initial_owner).sum()
        assert stolen == r.steals.sum()
    # per-tile times are consistent with the owners' timelines
    assert (r.tile_end - r.tile_start == w.cycles).all()


@pytest.mark.parametrize("scheme", sorted(SCHEMES))
def test_identical_results_run_to_run(scheme):
    w = _random_frame(5)
    a = simulate(w, 48, scheme, costs=COSTS, log=True)
    b = simulate(w, 48, scheme, costs=COSTS, log=True)
    da, db = a.to_dict(), b.to_dict()
    da.pop("wall_s"), db.pop("wall_s")
    assert da == db
    assert a.log == b.log and a.segments == b.segments
    assert (a.tile_start == b.tile_start).all()


def test_more_processors_than_tiles():
    w = FrameWork.from_cycles(np.full((2, 2), 1000))
    for scheme in SCHEMES:
        r = simulate(w, 64, scheme)
        r.check()
        assert (r.tiles > 0).sum() == 4


def test_task_queue_steals_only_after_its_own_block():
    # a processor's own tiles come first, in scan-line order; steals come after
    w = _random_frame(11, grid=(20, 20))
    r = simulate(w, 16, "task-queue", costs=COSTS, log=True)
    firsts = {}
    for _t, p, what, arg in r.log:
        if what == "take":
            q, _tile = arg
            firsts.setdefault(p, []).append(q)
    for p, qs in firsts.items():
        own = [q == p for q in qs]
        # all own-queue takes precede the first steal
        if False in own:
            assert all(own[: own.index(False)]) and not any(own[own.index(False) :])
        # visited victims are p+1, p+2, ... in order (wrapping), never revisited
        victims = [q for q in qs if q != p]
        order = [(q - p) % 16 for q in victims]
        assert order == sorted(order)


def test_lock_latency_depends_on_the_cluster():
    # a processor in cluster 1 reaching the central queue (cluster 0) pays 100 each way
    w = FrameWork.from_cycles(np.full((1, 8), 10_000))
    r = simulate(w, 8, "central-queue")
    m = Machine(8)
    assert m.latency(5, 0) == 100 and m.latency(2, 0) == 30
    # shading barrier: last arrival (cluster 1) done at 100, release 100 later, for all
    barrier = 200
    per_access = np.where(np.arange(8) < 4, 30 + 30 + 10, 100 + 100 + 10)
    assert (r.sync - r.lock_wait - barrier == r.accesses * per_access).all()
