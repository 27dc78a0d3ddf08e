"""The C program's pyramid walk counted from an access trace, and the compute costs of the
walk and of a tile, hand-worked (dashsim.walk, dashsim.costs, dashsim.protocol)."""

import json
from dataclasses import replace

import numpy as np
import pytest

from dashsim import AdaptiveWork, Costs, FrameWork, simulate
from dashsim import costs as C
from dashsim.accesses import AccessTrace, Layout
from dashsim.protocol import ray_cycles
from dashsim.walk import WALK_UNITS, pixel_walk, ray_walk, tile_walk, totals
from test_dashsim_adaptive_scenario import COSTS, hand_trace

# an octree at byte 1000 whose levels 0..5 start 0, 100, 120, 130, 135, 137 bytes in; the
# opacity map below it (bytes 0-999)
LEVELS = np.array([0, 100, 120, 130, 135, 137], np.int64)
LAYOUT = Layout(
    ("opacity", "octree"),
    np.array([0, 1000], np.int64),
    np.array([1000, 138], np.int64),
    np.array([False, False]),
    1,
    octree_levels=LEVELS,
)
L5, L4, L3, L2, L0 = 1137, 1135, 1130, 1120, 1000


def trace(rays, pixels, width, height):
    flat = np.concatenate([np.asarray(r, np.int64) for r in rays])
    off = np.concatenate([[0], np.cumsum([len(r) for r in rays])]).astype(np.int64)
    return AccessTrace(
        LAYOUT, flat, off, np.asarray(pixels, np.int64), np.full(len(rays), 2000, np.int64), width, height
    )


# ray 0: L5 -> L4 -> L3 -> L2 (three descents), the L2 box is occupied: two level-0
# positions, one interpolated (its opacity read), then a leap at L2 and, popped up, an L3
# box (two more box steps; the walk goes up, not down, so neither is a descent).
# ray 1: an L4 read ending the ray (a box, though the next ray starts one level lower).
# ray 2: an L3 box, then a sample's read.  ray 3: no reads (it missed the box).
RAYS = [[L5, L4 + 1, L3 + 2, L2 + 3, L0, L0 + 1, 50, L2 + 4, L3 + 1], [L4], [L3, 60], []]
EXPECT = {"descents": [3, 0, 0, 0], "box_steps": [3, 1, 1, 0], "positions": [2, 0, 0, 0]}


def test_walk_counts_a_hand_written_trace():
    t = trace(RAYS, [0, 1, 6, 7], 4, 2)
    got = ray_walk(t)
    assert {k: v.tolist() for k, v in got.items()} == EXPECT
    assert ray_walk(t) is got  # cached on the trace
    # a 2 x 4 image in 2 x 2 tiles: rays 0, 1 in tile 0 (pixels 0, 1), rays 2, 3 in tile 1
    fw = FrameWork(tile=2, image_shape=(2, 4), counts={"rays_cast": [[4, 4]]}, accesses=t)
    tw = tile_walk(fw)
    assert {k: v.tolist() for k, v in tw.items()} == {
        "descents": [[3, 0]],
        "box_steps": [[4, 1]],
        "positions": [[2, 0]],
    }
    assert totals(fw) == {"descents": 3, "box_steps": 5, "positions": 2}
    pw = pixel_walk(t, 2, 4)
    assert pw["box_steps"].tolist() == [[3, 1, 0, 0], [0, 0, 1, 0]]
    # no trace, or a layout without the pyramid's levels: no walk
    assert totals(replace(fw, accesses=None)) == dict.fromkeys(WALK_UNITS, 0)
    bare = AccessTrace(replace(LAYOUT, octree_levels=None), t.addresses, t.offsets, t.pixel, t.write, 4, 2)
    assert all(v.sum() == 0 for v in ray_walk(bare).values())


def test_tile_cost_charges_the_walk_and_the_tile():
    t = trace(RAYS, [0, 1, 6, 7], 4, 2)
    fw = FrameWork(
        tile=2,
        image_shape=(2, 4),
        accesses=t,
        counts={"rays_cast": [[4, 4]], "rays_hit": [[2, 1]], "samples": [[2, 0]]},
    )
    c = Costs(ray=100, sample=10, miss=5, descend=1, box=20, position=3, tile=7)
    # tile 0: 2 hits x 100 + 2 misses x 5 + 2 samples x 10 + walk (3 x 1 + 4 x 20 + 2 x 3) + 7
    # tile 1: 1 hit x 100 + 3 misses x 5 + walk (1 x 20) + 7
    assert c.tile_cycles(fw).tolist() == [[200 + 10 + 20 + 89 + 7, 100 + 15 + 20 + 7]]
    # the same from summed counts (what the fit uses)
    t_all = {**fw.totals(), **totals(fw)}
    assert c.cycles(t_all) == 200 + 10 + 20 + 89 + 7 + 100 + 15 + 20 + 7
    # per ray (the adaptive protocol): a ray that missed is charged miss plus its walk
    walk = {k: np.array(v[:2]) for k, v in EXPECT.items()}
    assert c.ray_cycles([2, 0], [0, 0], hit=[True, False], walk=walk).tolist() == [100 + 20 + 3 + 60 + 6, 5 + 20]
    # without walk costs the trace is not read
    assert Costs(ray=100, sample=10, miss=5).tile_cycles(fw).tolist() == [[230, 115]]


def test_costs_json_without_the_walk_loads_with_zeros(tmp_path):
    p = tmp_path / "c.json"
    p.write_text(json.dumps({"ray": 1, "sample": 2, "cell": 0, "pixel": 3, "entry": 4, "miss": 5}))
    c = Costs.load(p)
    assert (c.descend, c.box, c.position, c.tile) == (0.0, 0.0, 0.0, 0.0) and not c.walks
    p.write_text(json.dumps(C.PRIORS.as_dict()))
    assert Costs.load(p) == C.PRIORS
    p.write_text(json.dumps({**C.PRIORS.as_dict(), "box": -1}))
    with pytest.raises(ValueError, match="box"):
        Costs.load(p)


def test_adaptive_tile_cost_and_walk_per_ray():
    """The hand-worked two-processor frame of test_dashsim_adaptive_scenario with a tile
    cost of 7: each processor's one tile adds 7 busy cycles (P0 585 -> 592, P1 265 -> 272),
    the baseline 850 -> 864."""
    aw = AdaptiveWork.load(hand_trace(10), 16, ">", shading_entries=0)
    r = simulate(aw, 2, "static-contiguous", costs=replace(COSTS, tile=7))
    assert r.busy.tolist() == [592, 272] and r.baseline_cycles == 864
    # a walk over the six traced rays: (0, 0) gets 2 box steps, (4, 0) one descent
    rays = [[L3, L3 + 1], [L5, L4], [], [], [], []]
    px = [0, 4, 2, 16, 18, 20]
    aw2 = replace(aw, accesses=trace(rays, px, 8, 4))
    c = replace(COSTS, descend=1, box=20)
    cyc = ray_cycles(aw2, c)
    assert cyc[0, 0] == 100 + 20 + 40 and cyc[0, 4] == 100 + 100 + 1 + 20 and cyc[0, 2] == 100
    assert (ray_cycles(aw2, COSTS) == aw.ray_cycles(COSTS)).all()  # no walk costs: the record's
