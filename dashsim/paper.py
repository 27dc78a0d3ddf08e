"""The paper's published figures in one place (Nieh & Levoy 1992; docs/paper.md).

Everything a reproduction compares against: Table 1 (rays, samples, 48-processor time and
speedup), Table 2 (load distribution), Table 3 (time shares), the no-cache run, Fig. 7
(interframe cache effects) and the 64-processor projection.  Table 1 and Table 3 are
defined where the cost fit and the overhead module use them and re-exported here.
"""

from __future__ import annotations

from .fit_data import PAPER_TABLE1 as TABLE1
from .overhead import PAPER_TABLE3 as TABLE3

__all__ = [
    "TABLE1",
    "TABLE2",
    "TABLE2_TASK_QUEUE_VARIATION",
    "TABLE3",
    "NO_CACHE",
    "FIG7",
    "PROJECTION",
    "DATASET_SHAPES",
    "IMAGE_SIZES",
]

DATASET_SHAPES = {"head": (256, 256, 226), "headsmall": (128, 128, 113), "ribonuclease": (300, 300, 91)}
IMAGE_SIZES = {"head": 416, "headsmall": 209, "ribonuclease": 432}

# Table 2 (head, nonadaptive, 48 processors): per-processor time range in ms, for the
# scheme and tile size; static interleaving at the tile sizes that gave its best times.
TABLE2 = {
    "task-queue:8": dict(min_ms=680, max_ms=700, variation_ms=20),
    "static-interleaved:8": dict(min_ms=570, max_ms=780, variation_ms=210),
    "static-interleaved:4": dict(min_ms=690, max_ms=800, variation_ms=110),
}
# "less than 4 percent" variation under task queues, nonadaptive and adaptive (section 4).
TABLE2_TASK_QUEUE_VARIATION = 0.04

# Section 4: caches off, the nonadaptive head on 48 processors (speedup against a
# uniprocessor that also runs without caches).
NO_CACHE = dict(time_ms=2700, speedup=23)

# Fig. 7 (48 processors, 10 frames rotating 3 degrees a frame): kept caches cut remote
# second-level misses by up to 50% (headsmall, adaptive); frames without interframe
# effects were at most 20 ms slower (head) and under 10 ms (headsmall).
FIG7 = dict(
    frames=10, degrees_per_frame=3.0, remote_reduction_max=0.50, slower_ms_max={"head": 20.0, "headsmall": 10.0}
)

# The projection for the 64-processor DASH: 4 frames/s on 256^3 and 15 frames/s on 128^3,
# which are the adaptive 48-processor times scaled by 48/64 (340 -> 255 ms, 90 -> 68 ms).
PROJECTION = dict(
    P=64, fps={"head": 4.0, "headsmall": 15.0}, time_ms={"head": 340 * 48 / 64, "headsmall": 90 * 48 / 64}
)
