"""The corner-pixel protocol on real adaptive frames: the simulated image is volren's.

Fixtures render with volren once per session (one JIT compile per image size) and save
the ``AdaptiveTrace`` / ``TileWork`` records; dashsim reads only those records.  Cases:
``head-scaleddown4`` (91 x 91, the paper's rule '> 16'; skipped without the shared data),
and the built-in CT phantom (63 x 63) in C-reference mode ('>= 16' on 8-bit values) and
with threshold 8.  A data-free random case checks the protocol against an independent,
recursive serial implementation written here.
"""

import json
import types

import numpy as np
import pytest

import dashsim
from dashsim import AdaptiveWork, Costs, simulate
from dashsim.cli import main

SCHEMES = ("task-queue", "static-contiguous", "static-interleaved", "central-queue")
PS = (1, 2, 3, 7, 48)


def _render(tmp, name, volume, c_reference=False, **opts):
    from volren import adaptive, camera, prepare

    scene = prepare(volume, c_reference=c_reference)
    options = adaptive.AdaptiveOptions(**opts)
    f = adaptive.render_adaptive(scene, camera.orthographic(scene.shape, 90, -36), adaptive=options)
    trace, tw = tmp / f"{name}_trace.npz", tmp / f"{name}_tilework.npz"
    f.trace.save(trace)
    f.work.save(tw)
    rule = dict(threshold=options.threshold, compare=options.compare, c_reference=c_reference)
    aw = AdaptiveWork.load(trace, **rule, tilework=tw)
    return types.SimpleNamespace(name=name, frame=f, trace=f.trace, trace_path=trace, tilework=tw, rule=rule, work=aw)


@pytest.fixture(scope="session")
def cases(tmp_path_factory):
    from volren.volume import Volume, data_dir, dataset, load

    tmp = tmp_path_factory.mktemp("adaptive_traces")
    out = {}
    if (data_dir() / "head-scaleddown4.den").exists():
        # in voxel geometry (unit spacing): the protocol does not depend on it, and the
        # smaller working volume keeps the suite fast
        head4 = dataset("head-scaleddown4")
        out["head4"] = _render(tmp, "head4", Volume(head4.data, name=head4.name))
    phantom = load("phantom", shape=(40, 40, 36))
    out["phantom-cref"] = _render(tmp, "phantom-cref", phantom, c_reference=True, compare=">=")
    out["phantom-t8"] = _render(tmp, "phantom-t8", phantom, threshold=8.0)
    return out


def _case(cases, name):
    if name not in cases:
        pytest.skip(f"{name}: shared data absent")
    return cases[name]


def rebuild(case, res):
    """The image from the simulated traced pixels, filled as volren fills it."""
    from volren.fill import fill

    c_ref = case.rule["c_reference"]
    scale = 255.0 if c_ref else 1.0
    img = fill(res.colour.astype(np.float64) * scale, res.traced, case.trace.wmax, truncate=c_ref) / scale
    return img.astype(np.float32)


CASES = ("head4", "phantom-cref", "phantom-t8")


@pytest.mark.parametrize("name", CASES)
@pytest.mark.parametrize("scheme", SCHEMES)
def test_adaptive_image_equals_the_serial_one(cases, name, scheme):
    case = _case(cases, name)
    tr = case.trace
    for P in PS:
        r = simulate(case.work, P, scheme, record=False)
        a = r.adaptive
        assert a is not None and r.adaptive_protocol
        assert a.matches_serial, (P, a.problems)
        # the traced set, each pixel at most once, and the recomputed decisions
        assert np.array_equal(a.traced, tr.traced), P
        assert np.array_equal(a.trace_count, tr.traced.astype(np.int64)), P
        assert np.array_equal(a.region_split, tr.region_split), P
        assert (a.region_decider >= 0).all() and (a.region_decider < P).all()
        # the image, rebuilt from the simulated traced pixels, is volren's exactly
        assert np.array_equal(rebuild(case, a), case.frame.rgba), P
        assert int(a.rays.sum()) == int(tr.traced.sum()) == case.frame.work.totals()["rays_traced"]
        r.check()


def test_trace_and_tilework_agree(cases):
    for case in cases.values():
        fw = case.work.framework()
        tw = dashsim.FrameWork.load(case.tilework)
        for k in ("rays_traced", "pixels_interpolated", "samples", "cells_visited", "cells_skipped"):
            assert np.array_equal(fw.count(k), tw.count(k)), (case.name, k)
        assert case.work.shading_entries == tw.shading_entries


def test_invariants_on_real_frames(cases):
    for case in cases.values():
        base = None
        for scheme in SCHEMES:
            for P in (1, 16, 48):
                r = simulate(case.work, P, scheme)
                r.check()  # categories sum to the frame time, per processor
                s = r.busy + r.stall + r.sync + r.idle
                assert (s == r.frame_cycles).all()
                assert r.work_cycles == r.baseline_cycles  # work conserved (no memory model)
                assert r.speedup <= P
                assert (r.adaptive.busy_wait_cycles <= r.sync).all()
                if P == 1:
                    assert r.adaptive.wait_entries.sum() == 0 and r.adaptive.busy_waits.sum() == 0
                    assert r.adaptive.shared_corners == 0 and r.adaptive.early_splits.sum() == 0
                    base = r.frame_cycles if base is None else base
                # the timeline tiles each processor's time up to the frame barrier
                for p, segs in enumerate(r.segments):
                    assert sum(t1 - t0 for t0, t1, _, _ in segs) == r.frame_cycles - r.idle[p]


def test_identical_results_run_to_run(cases):
    case = next(iter(cases.values()))
    for scheme in SCHEMES:
        a = simulate(case.work, 48, scheme, log=True)
        b = simulate(AdaptiveWork.load(case.trace_path, **case.rule), 48, scheme, log=True)
        da, db = a.to_dict(), b.to_dict()
        da.pop("wall_s"), db.pop("wall_s")
        assert da == db
        assert a.log == b.log and a.segments == b.segments
        assert np.array_equal(a.adaptive.pixel_owner, b.adaptive.pixel_owner)


@pytest.mark.parametrize("name", CASES)
def test_interleaving_shares_more_corners_than_task_queue_blocks(cases, name):
    """The paper's argument: blocks keep neighbouring tiles on one processor."""
    case = _case(cases, name)
    for P in (4, 16, 48):
        tq = simulate(case.work, P, "task-queue", record=False).adaptive
        il = simulate(case.work, P, "static-interleaved", record=False).adaptive
        cq = simulate(case.work, P, "central-queue", record=False).adaptive
        assert 0 < tq.shared_corners < il.shared_corners, P
        assert tq.shared_corners < cq.shared_corners, P
        assert tq.shared_uses < il.shared_uses, P


def test_rescheduled_tiles_and_the_rule_check(cases):
    case = next(iter(cases.values()))
    for tile, scheme in ((4, "static-interleaved"), (16, "task-queue")):
        r = simulate(case.work, 7, scheme, tile=tile)
        assert r.tile == tile and r.adaptive.matches_serial
        assert np.array_equal(rebuild(case, r.adaptive), case.frame.rgba)
    wrong = dict(case.rule, threshold=case.rule["threshold"] + 9)
    with pytest.raises(ValueError, match="does not reproduce"):
        AdaptiveWork.load(case.trace_path, **wrong)


def test_cli_and_sweep_accept_adaptive_traces(cases, tmp_path, capsys):
    case = next(iter(cases.values()))
    rule = ["--threshold", str(case.rule["threshold"]), "--compare", case.rule["compare"]]
    if case.rule["c_reference"]:
        rule.append("--c-reference")
    assert main(["run", str(case.trace_path), "--P", "8", *rule, "--json", str(tmp_path / "r.json")]) == 0
    out = capsys.readouterr().out
    assert "wait_queue_entries" in out and "matches_serial" in out
    d = json.loads((tmp_path / "r.json").read_text())
    assert d["adaptive_protocol"] and len(d["wait_entries_per_processor"]) == 8
    assert (
        main(
            [
                "sweep",
                str(case.trace_path),
                "--P",
                "1,4",
                "--schemes",
                "task-queue,static-interleaved",
                "--no-progress",
                *rule,
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "corner-pixel protocol" in out and "static-interleaved" in out
    bad = ["--threshold", str(case.rule["threshold"] + 9)]
    assert main(["run", str(case.trace_path), *bad]) == 2
    assert "does not reproduce" in capsys.readouterr().err
    s = dashsim.sweep({"f": case.work}, [1, 4], ["task-queue"], progress=False)
    assert s.get("f", "task-queue", 4).adaptive.matches_serial and "f" in s.adaptive_table(4)


# -- data-free: random frames against an independent recursive serial implementation --------
def random_trace(seed, w, h, tile, wmax, threshold, compare=">"):
    """A hand-rolled serial adaptive sampler (recursive, depth first) over a random image."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    grey = 120 + 70 * np.sin(xx / 9.0 + seed) * np.cos(yy / 7.0) + rng.normal(0, 1.5, (h, w))
    colour = np.zeros((h, w, 4), np.float32)
    colour[..., :3] = np.clip(grey, 0, 255)[..., None] / 255.0
    colour[..., 1] *= 0.9  # channels differ
    colour[..., 3] = 1
    traced = np.zeros((h, w), bool)
    regions = []

    def visit(b, x, y, parent):
        cs = [(cx, cy) for cx, cy in ((x, y), (x + b, y), (x, y + b), (x + b, y + b)) if cx < w and cy < h]
        for cx, cy in cs:
            traced[cy, cx] = True
        v = np.array([colour[cy, cx, :3].astype(np.float64) * 255.0 for cx, cy in cs])
        d = (v.max(0) - v.min(0)).max()
        split = b > 1 and (threshold <= 0 or (d > threshold if compare == ">" else d >= threshold))
        me = len(regions)
        regions.append((b, x, y, split, parent))
        if split:
            hb = b // 2
            for cx, cy in ((x, y), (x + hb, y), (x, y + hb), (x + hb, y + hb)):
                if cx < w and cy < h:
                    visit(hb, cx, cy, me)

    for y in range(0, h, wmax):
        for x in range(0, w, wmax):
            visit(wmax, x, y, -1)
    reg = np.array(regions)
    samples = np.where(traced, rng.integers(0, 60, (h, w)), 0)
    return types.SimpleNamespace(
        wmax=wmax,
        tile=tile,
        width=w,
        height=h,
        region_size=reg[:, 0],
        region_xy=reg[:, 1:3],
        region_split=reg[:, 3].astype(bool),
        region_parent=reg[:, 4],
        traced=traced,
        samples=samples,
        cells_visited=rng.integers(0, 9, (h, w)) * traced,
        cells_skipped=np.zeros((h, w)),
        colour=np.where(traced[..., None], colour, 0),
    )


@pytest.mark.parametrize(
    "seed, w, h, tile, wmax, threshold, compare",
    [
        (0, 37, 29, 8, 4, 16, ">"),
        (1, 30, 30, 4, 2, 8, ">="),
        (2, 21, 34, 8, 8, 24, ">"),
        (3, 19, 17, 4, 4, 0, ">"),  # threshold 0: every pixel traced
    ],
)
def test_random_frames(seed, w, h, tile, wmax, threshold, compare):
    tr = random_trace(seed, w, h, tile, wmax, threshold, compare)
    aw = AdaptiveWork.load(tr, threshold, compare)
    if threshold == 0:
        assert aw.traced.all()
    costs = Costs(ray=300, sample=97, cell=11, pixel=7, entry=3)
    waits = 0
    for scheme in SCHEMES:
        for P in (1, 2, 5, 16, 64):
            r = simulate(aw, P, scheme, costs=costs)
            r.check()
            a = r.adaptive
            assert a.matches_serial, (scheme, P, a.problems)
            assert np.array_equal(a.traced, tr.traced)
            assert np.array_equal(a.region_split, tr.region_split)
            assert r.work_cycles == r.baseline_cycles
            waits += int(a.wait_entries.sum())
    assert waits > 0 or threshold == 0  # the protocol's deferral path was exercised
