"""Results: load tables, shared corners, sweeps, plots, JSON, the command line."""

import json

import numpy as np
import pytest

from dashsim import shared_corners, simulate, sweep, synthetic_head
from dashsim.cli import main


@pytest.fixture(scope="module")
def small_head():
    return synthetic_head(size=96, tile=4, samples=30_000, shading_entries=500)


def test_load_and_breakdown(small_head):
    r = simulate(small_head, 16, "static-interleaved", tile=8)
    ld = r.load()
    t = r.frame_cycles - r.idle - r.barrier_wait
    assert (t == r.busy + r.stall + r.sync - r.barrier_wait).all()
    assert ld["max_ms"] == pytest.approx(r.machine.ms(t.max()))
    assert ld["variation"] == pytest.approx((t.max() - t.min()) / t.max())
    b = r.breakdown()
    assert b["busy"] + b["stall"] + b["sync"] + b["idle"] == pytest.approx(1.0)
    assert b["sync_idle"] == pytest.approx(b["sync"] + b["idle"])


def test_shared_corners_by_hand():
    # 2 x 2 tiles of 8 px (16 x 16 image), wmax 4: corner lattice 4 x 4 at 0, 4, 8, 12.
    # Owners split left/right: the lattice column x = 8 (4 points) touches both sides.
    owner = np.array([[0, 1], [0, 1]])
    assert shared_corners(owner, 8, (16, 16), 4) == 4
    # one owner: nothing shared; a checkerboard: the x = 8 column and y = 8 row (7 points)
    assert shared_corners(np.zeros((2, 2), int), 8, (16, 16), 4) == 0
    assert shared_corners(np.array([[0, 1], [1, 0]]), 8, (16, 16), 4) == 7
    with pytest.raises(ValueError):
        shared_corners(owner, 6, (16, 16), 4)


def test_blocks_share_fewer_corners_than_interleaving(small_head):
    tq = simulate(small_head, 16, "task-queue", tile=8)
    il = simulate(small_head, 16, "static-interleaved", tile=8)
    cq = simulate(small_head, 16, "central-queue", tile=8)
    # by how much depends on how much is stolen: every stolen tile can share its corners.
    # With rays that miss the volume cheap (costs.MISS_CYCLES) the empty tiles finish early
    # and more is stolen: here 230 shared corners against interleaving's 407.
    assert tq.shared_corners() < 0.6 * il.shared_corners()
    assert tq.shared_corners() < 0.6 * cq.shared_corners()


def test_sweep_tables_and_speedups(small_head):
    s = sweep({"h": small_head}, [1, 4, 16], ["task-queue:8", "static-interleaved:4"], progress=False)
    assert len(s.results) == 6
    for r in s.results:
        assert s.speedup_p1(r) <= r.P + 1e-9
    r16 = s.get("h", "task-queue:8", 16)
    assert r16.tile == 8 and s.speedup_p1(r16) > 10
    assert s.get("h", "static-interleaved:4", 4).tile == 4
    table = s.table()
    assert "task-queue:8" in table and "static-interleaved:4" in table
    assert "variation" in s.load_table(16)
    rows = s.rows()
    json.dumps(rows)
    # P = 1 is always simulated as the reference, but reported only when asked for
    s2 = sweep({"h": small_head}, [4], ["task"], progress=False)
    assert [r.P for r in s2.results] == [4] and s2.speedup_p1(s2.results[0]) > 3


def test_plots_render(small_head, tmp_path):
    mpl = pytest.importorskip("matplotlib")
    mpl.use("Agg")
    r = simulate(small_head, 8, "task-queue", tile=8)
    r.plot_owners().figure.savefig(tmp_path / "owners.png")
    r.plot_timeline().figure.savefig(tmp_path / "timeline.png")
    s = sweep({"h": small_head}, [1, 2, 8], ["task-queue:8"], progress=False)
    s.plot_speedups().figure.savefig(tmp_path / "speedups.png")
    assert all((tmp_path / f).stat().st_size > 1000 for f in ("owners.png", "timeline.png", "speedups.png"))
    with pytest.raises(ValueError, match="record=True"):
        simulate(small_head, 2, record=False).plot_timeline()


def test_cli(tmp_path, capsys, small_head):
    path = tmp_path / "w.npz"
    small_head.save(path)
    assert (
        main(["run", str(path), "--P", "8", "--scheme", "task", "--tile", "8", "--json", str(tmp_path / "r.json")]) == 0
    )
    out = capsys.readouterr().out
    assert "frame_ms" in out and "speedup" in out
    d = json.loads((tmp_path / "r.json").read_text())
    assert d["P"] == 8 and len(d["busy_per_processor"]) == 8
    assert (
        main(
            [
                "sweep",
                str(path),
                "--P",
                "1,8",
                "--schemes",
                "task-queue:8,central:8",
                "--no-progress",
                "--json",
                str(tmp_path / "s.json"),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "central-queue:8" in out and "load distribution" in out
    assert len(json.loads((tmp_path / "s.json").read_text())) == 4
    assert main(["fit"]) == 0
    assert "per sample" in capsys.readouterr().out
    assert main(["run", str(path), "--P", "65"]) == 2
    assert "1 to 64" in capsys.readouterr().err
    assert main(["run", str(tmp_path / "nope.npz")]) == 2
