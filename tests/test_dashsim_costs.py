"""The compute cost model and its fit to the paper's uniprocessor times."""

import numpy as np
import pytest

from dashsim import Costs, FrameWork, default_costs, fit, fit_tilework, paper_cases, paper_target_cycles
from dashsim import costs as C


def test_targets_are_the_cpu_share_of_table_1():
    assert paper_target_cycles("head", "nonadaptive") == pytest.approx(700 * 40 * 0.80 * 33_000)
    assert paper_target_cycles("head", "nonadaptive") == pytest.approx(739.2e6)
    assert paper_target_cycles("head", "adaptive") == pytest.approx(340 * 33 * 0.76 * 33_000)


@pytest.mark.parametrize("counts", ["cref", "paper"])
def test_fit_on_head_predicts_headsmall(counts):
    f = fit(paper_cases(counts))
    assert set(f.fitted_on) == {"head-nonadaptive", "head-adaptive"}
    for name in f.fitted_on:
        assert abs(f.residual[name]) < 1e-9  # two equations, two unknowns
    for name, res in f.residual.items():
        if name.startswith("headsmall"):
            assert abs(res) < 0.10, (name, res)  # prediction, printed by dashsim fit
    assert f.costs.ray > 0 and f.costs.sample > 0


def test_per_sample_cost_against_320_instructions():
    # The paper: ~320 instructions per interpolated sample; at CPI 1 that is 320 cycles.
    # With the walk's priors the paper's own counts give 1.22 cycles per instruction; the C
    # reference's counts (our frames) only 0.49: their adaptive frame has 44% more samples
    # than the paper's, and the two head equations then put the time on ray and walk.
    cpi = {counts: fit(paper_cases(counts)).costs.sample / C.INSTRUCTIONS_PER_SAMPLE for counts in ("cref", "paper")}
    assert cpi["paper"] == pytest.approx(1.22, abs=0.01) and cpi["cref"] == pytest.approx(0.49, abs=0.01)
    # without the walk (the octree folded into ray) the C reference's counts gave 2.02
    assert fit(paper_cases("cref"), fixed=C.PRIORS_NO_WALK).costs.sample / 320 == pytest.approx(2.02, abs=0.01)


def test_320_cycles_per_sample_with_ray_and_box_free():
    from dataclasses import replace

    f = fit(paper_cases("cref"), free=("ray", "box"), fixed=replace(C.PRIORS, sample=320.0))
    assert round(f.costs.box) == 112 and round(f.costs.ray) == 1918
    assert 0.05 < f.residual["headsmall-nonadaptive"] < 0.10
    assert "ray and box free" in C.report()


def test_default_costs_are_the_cref_fit():
    c = default_costs()
    assert (round(c.ray), round(c.sample), c.cell, c.pixel, c.entry, c.miss) == (1181, 157, 0.0, 60.0, 300.0, 150.0)
    assert (c.descend, c.box, c.position, c.tile) == (45.0, 250.0, 90.0, 130.0)
    # the two head equations by hand: 7,938 entries at 300, the adaptive frame's 154,348
    # interpolated pixels at 60, the rays that miss (78,906 and 8,710) at 150, 2,809 tiles
    # at 130, the walk (descents, box steps, positions) at 45, 250 and 90
    for mode, hit, miss, samples, pixels, walk in (
        ("nonadaptive", 100_023, 78_906, 729_333, 0, (894_113, 1_397_761, 1_133_986)),
        ("adaptive", 15_871, 8_710, 353_144, 423 * 423 - 24_581, (389_786, 502_503, 562_470)),
    ):
        total = (
            c.ray * hit
            + 150 * miss
            + c.sample * samples
            + 60 * pixels
            + 300 * 7_938
            + 130 * 53 * 53
            + 45 * walk[0]
            + 250 * walk[1]
            + 90 * walk[2]
        )
        assert total == pytest.approx(C.paper_target_cycles("head", mode))
    text = C.report()
    assert "headsmall-nonadaptive" in text and "predict" in text
    assert "prior: PYR()" in text and "fitted" in text  # every cost with its source


def test_tile_cycles_and_totals():
    w = FrameWork(
        tile=8,
        image_shape=(8, 16),
        counts={"rays_cast": [[64, 10]], "samples": [[100, 0]], "cells_visited": [[5, 1]]},
        cycles=[[7, 0]],
    )
    c = Costs(ray=2.5, sample=3, cell=10, pixel=1, entry=1)
    assert c.tile_cycles(w).tolist() == [[160 + 300 + 50 + 7, 25 + 10]]
    # a tile's fixed cost: every tile, empty or not (no trace: no walk)
    assert Costs(ray=2.5, sample=3, cell=10, tile=130).tile_cycles(w).tolist() == [[517 + 130, 35 + 130]]
    assert c.cycles({"rays": 2, "samples": 1, "shading_entries": 4}) == 2 * 2.5 + 3 + 4
    # an adaptive record's rays_traced, where present, is what a ray costs
    w2 = FrameWork(tile=8, image_shape=(8, 8), counts={"rays_cast": [[64]], "rays_traced": [[9]]})
    assert c.tile_cycles(w2).tolist() == [[round(9 * 2.5)]] and w2.totals()["rays"] == 9
    # rays that miss the volume cost ``miss``; without it they cost what a ray does
    w3 = FrameWork(
        tile=8, image_shape=(8, 16), counts={"rays_cast": [[64, 10]], "rays_hit": [[40, 0]], "samples": [[100, 0]]}
    )
    m = Costs(ray=20, sample=3, miss=2)
    assert m.tile_cycles(w3).tolist() == [[40 * 20 + 24 * 2 + 300, 10 * 2]]
    assert m.cycles(w3.totals()) == 40 * 20 + 34 * 2 + 300 + 300 * 0 + 60 * 0
    assert Costs(ray=20, sample=3).tile_cycles(w3).tolist() == [[64 * 20 + 300, 10 * 20]]
    assert m.ray_cycles([5, 0], [1, 0], hit=[True, False]).tolist() == [20 + 15, 2]


def test_fit_tilework_recovers_known_costs():
    from dataclasses import replace

    truth = replace(C.PRIORS, ray=900, sample=700, cell=35)  # the priors' tile cost included (no walk: no trace)
    rng = np.random.default_rng(3)
    recs = []
    for i in range(4):
        counts = {k: rng.integers(0, 1000, (4, 4)) for k in ("rays_cast", "samples", "cells_visited")}
        w = FrameWork(8, (32, 32), counts, shading_entries=8192)
        recs.append((f"f{i}", w, truth.cycles(w.totals())))
    f = fit_tilework(recs, free=("ray", "sample", "cell"))
    assert f.costs.ray == pytest.approx(900) and f.costs.cell == pytest.approx(35)
    assert max(abs(v) for v in f.residual.values()) < 1e-9


def test_fit_errors():
    with pytest.raises(ValueError, match="cannot determine"):
        fit(paper_cases("cref"), free=("ray", "sample", "cell"))
    with pytest.raises(ValueError, match="unknown coefficient"):
        fit(paper_cases("cref"), free=("rays",))
    from dataclasses import replace

    with pytest.raises(ValueError, match="negative"):
        fit(paper_cases("cref"), fixed=replace(C.PRIORS, pixel=5000.0))
