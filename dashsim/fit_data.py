"""The declared data the compute-cost fit stands on (:mod:`dashsim.costs`).

The paper's Table 1 (rays, samples, 48-processor time and speedup) and Table 3's
uniprocessor CPU shares, which give the fit's targets; the C reference's counts of the same
frames (docs/c-reference.md, "Times"), which give its work; and the instruction counts of
the C program's loops behind each prior cost (``PRIOR_SOURCES``).  Nothing here is fitted.
"""

from __future__ import annotations

PRIOR_SOURCES = {
    "descend": "PYR(): 3 shifts, 2 loads of pyr_len, 2 integer multiplies (12 cycles each on the "
    "R3000), the bit's byte and shift: ~18 instructions + ~20 cycles of multiply latency; "
    "the test and level--: 5",
    "box": "PYR() 38 + per axis (3): the sign test, ROUNDDOWN (MIPS I has no trunc.w.s: cfc1/ctc1 "
    "around cvt.w.s, ~10 instructions), int->float, 2 mul.s, sub.s, MIN: ~36 cycles; "
    "next_box: 3 FMAs 21, 3 VXEL 45, the pop-up test ~20, copies 9: ~250 cycles",
    "position": "the span loop: 3 (long) casts 30, PYR(0) 38, the bit test, 3 add.s/stores and the "
    "loop step: ~90 cycles (the trilinear interpolation itself is `sample`)",
    "tile": "Ray_Trace_Non_Adaptively per tile: work / and % lnum_xblocks (one div, 35 cycles), 2 "
    "multiplies by the block lengths (24), the row loop's tests and the column loop's start "
    "per row (8 rows x 8): ~130 cycles (a 4 x 4 tile's 32 fewer are left out)",
    "miss": "a missed ray: its start (4 x 3 matrix-vector product), the box clip's 6 divisions "
    "(12 cycles each), the call: ~100 instructions + 70 cycles of division latency",
    "pixel": "4 loads and 3 linear blends with R3010 latencies",
    "sample": "the paper's ~320 instructions per interpolated sample, at CPI 1",
    "entry": "the normal from the 13-bit code, a software sqrt, 2 dot products, a 10th power, clamp",
}

# Paper, Table 1 (48 processors): time in ms, speedup; Table 3: uniprocessor CPU share.
PAPER_TABLE1 = {
    ("head", "nonadaptive"): dict(rays=173_056, samples=618_428, ms=700, speedup=40),
    ("head", "adaptive"): dict(rays=21_723, samples=245_132, ms=340, speedup=33),
    ("headsmall", "nonadaptive"): dict(rays=43_681, samples=87_683, ms=120, speedup=40),
    ("headsmall", "adaptive"): dict(rays=7_844, samples=62_337, ms=90, speedup=30),
    ("ribonuclease", "nonadaptive"): dict(rays=186_624, samples=882_553, ms=850, speedup=40),
    ("ribonuclease", "adaptive"): dict(rays=38_141, samples=456_258, ms=480, speedup=33),
}
PAPER_CPU_SHARE = {"nonadaptive": 0.80, "adaptive": 0.76}
PAPER_PIXELS = {"head": 416 * 416, "headsmall": 209 * 209, "ribonuclease": 432 * 432}
PAPER_TABLE_ENTRIES = 2**13
# The C reference at the same datasets (docs/c-reference.md, "Times"): 423^2 and 209^2 images.
# rays_hit: volren's count in the same geometry (the box test is the C program's), the
# adaptive frame's the rays it marches; the paper does not give one (all its rays count as hits).
# descents, box_steps, positions: the C program's pyramid walk in the same frames, counted
# from volren's access traces of them (dashsim.walk; the report's records, 2026-12-24).
CREF_COUNTS = {
    ("head", "nonadaptive"): dict(
        rays=178_929, rays_hit=100_023, samples=729_333, descents=894_113, box_steps=1_397_761, positions=1_133_986
    ),
    ("head", "adaptive"): dict(
        rays=24_581, rays_hit=15_871, samples=353_144, descents=389_786, box_steps=502_503, positions=562_470
    ),
    ("headsmall", "nonadaptive"): dict(
        rays=43_681, rays_hit=24_359, samples=101_436, descents=184_986, box_steps=236_465, positions=201_079
    ),
}
# headsmall adaptive has no C reference counts: this project's frame (its rays and walk)
WALK_ONLY = {("headsmall", "adaptive"): dict(rays=6_991, descents=84_287, box_steps=96_936, positions=117_934)}
CREF_PIXELS = {"head": 423 * 423, "headsmall": 209 * 209}
TILE = 8  # the paper's tiles (8 x 8 pixels)
CREF_TABLE_ENTRIES = 7_938
