"""The C program's layout (dashsim.layout): offsets worked by hand from SPLASH volrend's
declarations, the relocation of a trace, and private copies of the depth-cueing table."""

from types import SimpleNamespace

import numpy as np
import pytest

from dashsim import caches as C
from dashsim import layout as LY
from dashsim.accesses import AccessTrace, Layout
from dashsim.errors import OptionsError, RecordError
from dashsim.machine import Machine
from dashsim.memory import DashMemory

PAGE = 4096
# a record of a 10^3 map: inset 8^3 working volume, a 12 x 12 image, 14 sample indices
SIZES = [
    ("data", 1000),
    ("opacity", 512),
    ("normal", 1024),
    ("octree", 74),
    ("shading", 7938),
    ("depth_cue", 56),
    ("image", 144),
    ("pixel_state", 144),
    ("queues", 4160),
]
LEVELS = [0, 64, 72, 73]  # pyramid levels (8,8,8) 64 bytes, (4,4,4) 8, (2,2,2) 1, (1,1,1) 1


def record_layout() -> Layout:
    base = np.arange(len(SIZES), dtype=np.int64) * 2 * PAGE  # volren's page-aligned order
    return Layout(
        tuple(n for n, _ in SIZES),
        base,
        np.array([s for _, s in SIZES], np.int64),
        np.array([n in ("shading", "image", "pixel_state", "queues") for n, _ in SIZES]),
        PAGE,
        octree_levels=np.array(LEVELS, np.int64),
    )


def test_c_program_offsets_worked_by_hand():
    pl = LY.placement(record_layout(), "c-program")
    lay = pl.layout
    # each block: an 8-byte malloc header, then the next double-word boundary
    glob = 4 + 1025 * 256 * 4 + 5 * 16  # Index, Queue[MAX_NUMPROC+1][PAD] longs, 2 barriers, 3 locks
    q = 8
    data = -(-(q + glob + 8) // 8) * 8
    normal = -(-(data + 1000 + 8) // 8) * 8
    opacity = -(-(normal + 1024 + 8) // 8) * 8
    shading = -(-(opacity + 512 + 8) // 8) * 8
    image = -(-(shading + 7938 + 8) // 8) * 8
    oct0 = -(-(image + 144 + 8) // 8) * 8
    oct1 = -(-(oct0 + 64 + 8) // 8) * 8
    oct2 = -(-(oct1 + 8 + 8) // 8) * 8
    oct3 = -(-(oct2 + 1 + 8) // 8) * 8
    state = -(-(oct3 + 1 + 8) // 8) * 8
    assert (q, data, normal, opacity) == (8, 1049704, 1050712, 1051744)
    got = {n: int(b) for n, b in zip(lay.names, lay.base)}
    assert got == {
        "queues": q,
        "data": data,
        "normal": normal,
        "opacity": opacity,
        "shading": shading,
        "image": image,
        "octree": oct0,
        "pixel_state": state,
        "depth_cue": 5 * 256 * 1024,
    }
    assert lay.octree_levels.tolist() == [0, oct1 - oct0, oct2 - oct0, oct3 - oct0]
    # depth_cueing[MAX_OUTLEN] is each process's own static, on an L2-aligned private segment
    assert lay.is_private("depth_cue") and not lay.is_private("opacity")
    assert lay.private_span == (5 * 256 * 1024, 5 * 256 * 1024 + 4096 * 4)
    assert lay.total_bytes == -(-(state + 144) // PAGE) * PAGE
    # a read keeps its offset within its array (and within its pyramid level)
    rec = record_layout()
    a = [rec.base[1] + 37, rec.base[3] + 72, rec.base[3] + 5, rec.base[4] + 7937, rec.base[5] + 52]
    assert pl.move(a).tolist() == [opacity + 37, oct2, oct0 + 5, shading + 7937, 5 * 256 * 1024 + 52]


def test_the_record_layout_moves_nothing_and_unknown_reads_are_refused():
    rec = record_layout()
    pl = LY.placement(rec, "record")
    a = np.array([0, rec.base[2] + 1023, rec.base[8] + 4159])
    assert np.array_equal(pl.move(a), a)
    with pytest.raises(RecordError, match="outside the layout's arrays"):
        pl.move([rec.base[1] + 512])  # one past the opacity map
    with pytest.raises(RecordError, match="outside"):
        LY.placement(rec, "c-program").move([rec.base[0] + 1000 + 5])
    with pytest.raises(OptionsError, match="layout"):
        LY.placement(rec, "packed")
    with pytest.raises(OptionsError, match="layout"):
        DashMemory("dash", layout="packed")


def _frame(addresses_per_ray, pixels):
    rec = record_layout()
    flat = np.concatenate([np.asarray(a, np.int64) for a in addresses_per_ray])
    off = np.concatenate([[0], np.cumsum([len(a) for a in addresses_per_ray])]).astype(np.int64)
    pix = np.asarray(pixels, np.int64)
    tr = AccessTrace(rec, flat.astype(np.uint32), off, pix, rec.base[6] + pix, 12, 12)
    return SimpleNamespace(accesses=tr, grid=(2, 2), tile=8, shading_entries=0, name="t"), rec


def test_each_processor_reads_its_own_depth_cue_copy_in_its_own_cluster():
    # two clusters in use (P = 8); processors 0 (cluster 0) and 4 (cluster 1) read the same
    # depth-cueing factor.  The record's layout has one shared copy, on page 10: home cluster 0.
    work, _rec = _frame([[int(record_layout().base[5]) + 4]], [0])
    m = Machine(P=8)
    stride = 256 * 1024 // m.line_bytes
    for layout, served in (("c-program", {0: C.LOCAL, 4: C.LOCAL}), ("record", {0: C.LOCAL, 4: C.HOME})):
        model = DashMemory("dash", layout=layout, index="virtual")  # l2 tags below: virtual lines
        model.start_frame(m, work)
        line = model.trace.streams(m.line_bytes)[0][:1]  # the read's line in this layout
        got = {}
        for p in (0, 4):
            before = model.per_proc[p].copy()
            model._serve(p, line, np.zeros(1, bool))
            got[p] = int(np.flatnonzero((model.per_proc[p] - before)[:6])[0])
        assert got == served, layout
        if layout == "c-program":  # processor 4 holds its own copy, one private stride further
            assert model.caches.l2[4, (line[0] + 4 * stride) % model.caches.n2] == line[0] + 4 * stride


def test_the_sgis_64_byte_line_crosses_the_bus_longer():
    # 48 bytes more than the 16 the latencies were measured with, at 64 MB/s and 33 MHz
    sgi, dash = Machine.sgi_4d320(), Machine(P=4)
    assert sgi.fill_cycles == round(48 * 33e6 / 64e6) == 25 and dash.fill_cycles == 0
    work, _ = _frame([[int(record_layout().base[1]) + 100]], [0])  # an opacity byte
    for m, stall in ((sgi, 30 + 25 - 1), (dash, 30 - 1)):  # a cold read from local memory
        model = DashMemory("dash", layout="record")
        model.start_frame(m, work)
        line = model.trace.streams(m.line_bytes)[0][:1]
        assert model._serve(0, line, np.zeros(1, bool)) == stall
    # without caches a read fetches its word: no line fill
    model = DashMemory("no-cache", layout="record")
    model.start_frame(sgi, work)
    line = model.trace.streams(sgi.line_bytes)[0][:1]
    assert model._serve(0, line, np.zeros(1, bool)) == 30 - 1
