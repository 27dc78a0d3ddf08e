"""Layouts of the partitioning schemes: block grids, remainders, scan-line order."""

import numpy as np
import pytest

from dashsim import block_grid, blocks, get_scheme, interleaved, split
from dashsim.partition import SCHEMES, block_grid_cref


@pytest.mark.parametrize(
    "P, expect",
    [
        (1, (1, 1)),
        (2, (1, 2)),
        (4, (2, 2)),
        (6, (2, 3)),
        (7, (1, 7)),
        (8, (2, 4)),
        (16, (4, 4)),
        (32, (4, 8)),
        (48, (6, 8)),
        (64, (8, 8)),
    ],
)
def test_block_grid_square_image(P, expect):
    assert block_grid(P, (53, 53)) == expect


def test_block_grid_follows_the_image_aspect():
    # a wide grid wants more block columns, a tall one more block rows
    assert block_grid(4, (10, 40)) == (1, 4)
    assert block_grid(4, (40, 10)) == (4, 1)
    # an exact tie (5 x 10 against 10 x 5 tile blocks) goes to fewer block rows
    assert block_grid(8, (40, 10)) == (4, 2)
    assert block_grid(48, (40, 60)) == (6, 8)
    assert block_grid(48, (60, 40)) == (8, 6)


def test_split_spreads_remainders_evenly():
    assert split(53, 8) == [0, 6, 13, 19, 26, 33, 39, 46, 53]
    sizes = np.diff(split(53, 6))
    assert sizes.tolist() == [8, 9, 9, 9, 9, 9]
    for n, k in [(53, 8), (100, 7), (5, 9), (0, 3), (423, 64)]:
        d = np.diff(split(n, k))
        assert d.sum() == n and d.max() - d.min() <= 1
        # larger runs are not bunched: any window of consecutive runs is within 1 of its share
        c = np.concatenate([[0], np.cumsum(d)])
        for i in range(k + 1):
            assert abs(c[i] - i * n / k) < 1


@pytest.mark.parametrize("P", [1, 2, 3, 7, 16, 48, 64])
@pytest.mark.parametrize("grid", [(53, 53), (5, 9), (3, 3)])
def test_blocks_partition_the_grid_into_rectangles_in_scan_line_order(P, grid):
    ty, tx = grid
    bl = blocks(P, grid)
    assert len(bl) == P
    flat = sorted(t for b in bl for t in b)
    assert flat == list(range(ty * tx))
    for b in bl:
        assert b == sorted(b)  # scan-line order within the block
        if b:
            ys, xs = np.divmod(np.array(b), tx)
            h, w = ys.max() - ys.min() + 1, xs.max() - xs.min() + 1
            assert h * w == len(b)  # a full rectangle
    # blocks are numbered in scan-line order of blocks
    firsts = [divmod(b[0], tx) for b in bl if b]  # top-left tile of each block
    assert firsts == sorted(firsts)


def test_blocks_for_48_on_the_head_grid_differ_by_at_most_one_row_and_column():
    bl = blocks(48, (53, 53))
    shapes = set()
    for b in bl:
        ys, xs = np.divmod(np.array(b), 53)
        shapes.add((ys.max() - ys.min() + 1, xs.max() - xs.min() + 1))
    assert {h for h, _ in shapes} <= {8, 9} and {w for _, w in shapes} <= {6, 7}


def test_interleaved_round_robin():
    assert interleaved(3, 7) == [[0, 3, 6], [1, 4], [2, 5]]
    assert interleaved(5, 2) == [[0], [1], [], [], []]


def test_scheme_names_and_aliases():
    assert set(SCHEMES) == {"task-queue", "task-queue-cref", "static-contiguous", "static-interleaved", "central-queue"}
    assert get_scheme("task").name == "task-queue"
    assert get_scheme("dynamic").name == "central-queue"
    with pytest.raises(ValueError, match="unknown scheme"):
        get_scheme("round-robin-ish")


@pytest.mark.parametrize(
    "P, expect",
    [
        (1, (1, 1)),
        (2, (2, 1)),
        (4, (4, 1)),
        (7, (7, 1)),
        (12, (6, 2)),
        (16, (8, 2)),
        (32, (8, 4)),
        (48, (12, 4)),
        (64, (16, 4)),
    ],
)
def test_block_grid_of_the_c_reference(P, expect):
    # main.c: image_section[X] = the largest factor of P in 2 .. floor(sqrt(P)) - 1, else 1
    assert block_grid_cref(P) == expect


def test_task_queue_cref_starts_from_the_c_reference_blocks():
    import dashsim
    from dashsim.work import synthetic_head

    bl = blocks(48, (53, 53), rule="cref")
    assert len(bl) == 48 and sorted(t for b in bl for t in b) == list(range(53 * 53))
    ys, xs = np.divmod(np.array(bl[0]), 53)
    assert (ys.max() + 1, xs.max() + 1) == (4, 13)  # 53 rows in 12 block rows, 53 columns in 4
    with pytest.raises(ValueError, match="block rule"):
        blocks(4, (5, 5), rule="diagonal")
    w = synthetic_head()
    r = dashsim.simulate(w, 48, "task-queue-cref")
    r.check()
    assert np.array_equal(r.initial_owner.ravel()[bl[5]], np.full(len(bl[5]), 5))
    assert not np.array_equal(r.initial_owner, dashsim.simulate(w, 48, "task-queue").initial_owner)
