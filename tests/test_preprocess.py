"""Preprocessing: gradients, classification, normal codes, shading table, octree (no rendering)."""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import numpy as np
import pytest

from volren import classify as C
from volren import octree as O
from volren import shading as S

DATA = Path(os.environ.get("VOLREN_DATA", Path(__file__).resolve().parents[1] / ".." / "shared" / "data"))
HEAD2 = DATA / "head-scaleddown2.den"


def read_den_raw(path: Path, shape_xyz) -> np.ndarray:
    nx, ny, nz = shape_xyz
    return np.fromfile(path, np.uint8, offset=62).reshape(nz, ny, nx).transpose(2, 1, 0)


def voxel(d: int, gx: int, gy: int, gz: int) -> np.ndarray:
    """3 x 3 x 3 uint8 volume whose single working voxel has density d and the given
    un-halved central differences."""
    v = np.zeros((3, 3, 3), np.uint8)
    v[1, 1, 1] = d
    for axis, g in enumerate((gx, gy, gz)):
        lo, hi = [1, 1, 1], [1, 1, 1]
        lo[axis], hi[axis] = 0, 2
        base = max(0, -g)
        v[tuple(lo)] = base
        v[tuple(hi)] = base + g
    return v


# --------------------------------------------------------------------------------------
# gradients
# --------------------------------------------------------------------------------------


def test_gradients_against_loop():
    rng = np.random.default_rng(0)
    d = rng.integers(0, 256, (6, 5, 7), dtype=np.uint8)
    g = C.gradients(d)
    assert g.shape == (4, 3, 5, 3) and g.dtype == np.int32
    for x in range(4):
        for y in range(3):
            for z in range(5):
                X, Y, Z = x + 1, y + 1, z + 1
                assert g[x, y, z, 0] == int(d[X + 1, Y, Z]) - int(d[X - 1, Y, Z])
                assert g[x, y, z, 1] == int(d[X, Y + 1, Z]) - int(d[X, Y - 1, Z])
                assert g[x, y, z, 2] == int(d[X, Y, Z + 1]) - int(d[X, Y, Z - 1])
    gf = C.gradients(d.astype(np.float64))
    assert gf.dtype == np.float32
    np.testing.assert_array_equal(gf, g.astype(np.float32))


def test_input_validation():
    with pytest.raises(ValueError, match="3-D"):
        C.classify(np.zeros((4, 4), np.uint8))
    with pytest.raises(ValueError, match="too small"):
        C.classify(np.zeros((4, 2, 4), np.uint8))
    bad = np.zeros((4, 4, 4), np.float32)
    bad[1, 2, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        C.classify(bad)
    with pytest.raises(TypeError):
        C.classify(np.zeros((4, 4, 4), np.complex64))
    # a bool mask is accepted as uint8 0 / 255 (issue 11; tests/test_robust.py)
    assert C.classify(np.zeros((4, 4, 4), bool)).opacity.max() == 0
    with pytest.raises(ValueError, match="c_reference"):
        C.classify(np.zeros((4, 4, 4), np.uint8), C.default_density_tf(), c_reference=True)
    with pytest.raises(ValueError, match="8-bit"):
        C.classify(np.full((4, 4, 4), 300, np.int16), c_reference=True)
    with pytest.raises(ValueError):
        C.RegionBoundary(low=10, high=5)
    with pytest.raises(ValueError):
        C.IsoContour(value=1, opacity=2, thickness=1)


# --------------------------------------------------------------------------------------
# region boundary classification
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("c_reference", [False, True])
def test_ct_ramp_values(c_reference):
    def op(d, g):
        return int(C.classify(voxel(d, *g), c_reference=c_reference).opacity[0, 0, 0])

    # a_d = 1 (d >= 135), |grad| = 0.5 * 140 = 70 -> a_g = 1
    assert op(200, (140, 0, 0)) == 255
    # a_d = (115 - 95)/40 = 0.5, |grad| = 35 -> 0.5 -> 0.25 * 255 = 63.75
    assert op(115, (70, 0, 0)) == 64
    # a_d = 1/40 at d = 96 would be stored, but d <= 96 is cut off
    assert op(96, (140, 0, 0)) == 0
    # d = 97: a_d = 2/40 -> 0.05 * 255 = 12.75
    assert op(97, (140, 0, 0)) == 13
    # squared length 1 is cut off, 4 is not: |grad| = 1 -> 255/70 = 3.64
    assert op(200, (1, 0, 0)) == 0
    assert op(200, (2, 0, 0)) == 4
    # |grad| = 0.5 sqrt(2) = 0.707: truncated to 0 in the C reference, 255 * 0.0101 = 2.58 otherwise
    assert op(200, (1, 1, 0)) == (0 if c_reference else 3)
    # non-integer |grad|: 0.5 sqrt(20^2 + 30^2 + 40^2) = 26.93: C truncates to 26 -> 94.71 -> 95,
    # the default keeps 26.93 -> 98.1 -> 98
    assert op(150, (20, 30, 40)) == (95 if c_reference else 98)


def test_ct_round_half_up_in_c_mode():
    # d >= 135, |grad| = 21: the C code's float32 tables give exactly 76.5 for a * 255,
    # which (int)(x + 0.5) makes 77; np.rint of the default mode's float makes 76
    v = voxel(135, 42, 0, 0)
    assert C.classify(v, c_reference=True).opacity[0, 0, 0] == 77
    assert C.classify(v, c_reference=False).opacity[0, 0, 0] == 76
    # the C tables are built by repeated float32 addition, not as (d - 95)/40
    t = C._ramp_table_c(95, 135, 256)
    acc = np.float32(0)
    for _ in range(20):
        acc = np.float32(acc + np.float32(1 / 40))
    assert t[115] == acc and t[135] == 1 and t[95] == 0 and t[255] == 1


def test_ct_colours():
    tf = C.RegionBoundary(colour=(1.0, 0.5, 0.25))
    c = C.classify(voxel(150, 40, 0, 0), tf)
    assert c.colour_index.dtype == np.uint8 and np.all(c.colour_index == 0)
    assert c.colour_lut.shape == (256, 3) and c.colour_lut.dtype == np.float32
    np.testing.assert_array_equal(c.colour_lut, np.tile([1.0, 0.5, 0.25], (256, 1)).astype(np.float32))


def test_classified_dtypes_and_shape():
    rng = np.random.default_rng(1)
    d = rng.integers(0, 256, (9, 8, 7), dtype=np.uint8)
    for mode in (False, True):
        c = C.classify(d, c_reference=mode)
        assert c.shape == (7, 6, 5)
        assert c.opacity.dtype == np.uint8 and c.normal_code.dtype == np.uint16
        assert c.colour_index.dtype == np.uint8 and c.colour_lut.shape == (256, 3)
        np.testing.assert_array_equal(c.normal_code, S.normal_codes(C.gradients(d), c_reference=mode))


# --------------------------------------------------------------------------------------
# isovalue contours
# --------------------------------------------------------------------------------------


def test_isocontour_on_linear_ramp():
    # f = 2 x: halved central difference |grad f| = 2, so the opacity falls linearly with
    # |f_v - f| and vanishes at r |grad f| = 3 * 2 = 6 density units (3 voxels)
    nx = 40
    f = np.broadcast_to((2.0 * np.arange(nx, dtype=np.float32))[:, None, None], (nx, 4, 4)).copy()
    s = C.IsoContour(value=40.0, opacity=0.8, thickness=3.0, colour=(1, 0, 0))
    c = C.classify(f, C.IsoContours((s,)))
    fx = 2.0 * np.arange(1, nx - 1)
    expect = 0.8 * np.clip(1 - np.abs(40.0 - fx) / 6.0, 0, None)
    np.testing.assert_array_equal(c.opacity[:, 1, 1], np.rint(expect * 255).astype(np.uint8))
    assert c.opacity[19, 1, 1] == round(0.8 * 255)  # f = 40 exactly
    assert np.all(c.opacity[np.abs(fx - 40) >= 6, 1, 1] == 0)
    # two surfaces combine as 1 - (1 - a1)(1 - a2)
    s2 = C.IsoContour(value=44.0, opacity=0.5, thickness=3.0, colour=(0, 0, 1))
    c2 = C.classify(f, C.IsoContours((s, s2)))
    e2 = 0.5 * np.clip(1 - np.abs(44.0 - fx) / 6.0, 0, None)
    both = 1 - (1 - expect) * (1 - e2)
    got = c2.opacity[:, 1, 1].astype(int)
    assert np.max(np.abs(got - np.rint(both * 255))) <= 1  # float32 vs float64 at .5 ties
    np.testing.assert_array_equal(
        got[np.abs(both * 255 - np.rint(both * 255)) < 0.49],
        np.rint(both * 255)[np.abs(both * 255 - np.rint(both * 255)) < 0.49],
    )


def test_isocontour_flat_region_and_colours():
    f = np.full((5, 5, 5), 100, np.uint8)
    tf = C.IsoContours((C.IsoContour(100.0, 0.6, 1.0, (1.0, 0.0, 0.0)), C.IsoContour(200.0, 0.9, 1.0, (0.0, 0.0, 1.0))))
    c = C.classify(f, tf)
    assert np.all(c.opacity == round(0.6 * 255))  # zero gradient at the isovalue: a_v
    assert np.all(c.colour_index == 100)
    assert np.all(C.classify(np.full((5, 5, 5), 101, np.uint8), tf).opacity == 0)
    lut = c.colour_lut
    np.testing.assert_allclose(lut[50], [1, 0, 0])  # constant below the first isovalue
    np.testing.assert_allclose(lut[150], [0.5, 0, 0.5], atol=1e-6)
    np.testing.assert_allclose(lut[255], [0, 0, 1])  # constant above the last
    d = C.default_density_tf()
    assert len(d.surfaces) == 3
    vals = [s.value for s in d.surfaces]
    ops = [s.opacity for s in d.surfaces]
    assert vals == sorted(vals) and ops == sorted(ops)
    hash(d), hash(C.default_ct_tf())  # hashable: renderer caches on them


# --------------------------------------------------------------------------------------
# normal codes
# --------------------------------------------------------------------------------------


def test_normal_code_layout():
    assert S.encode(-31, -31, 0) == 0 and S.encode(31, 31, 1) == S.N_CODES - 1 == 7937
    assert S.C_ZERO_NORMAL_CODE == 7879 and S.ZERO_NORMAL_CODE == 8191
    codes = np.arange(S.N_CODES)
    z, y, xb = S.decode(codes)
    np.testing.assert_array_equal(S.encode(z, y, xb), codes)
    assert z.min() == -31 and z.max() == 31 and y.min() == -31 and y.max() == 31


def test_normal_codes_hand_computed():
    g = np.array([[-1, 0, 0], [0, -1, 0], [0, 0, 1], [1, 1, 1], [3, -4, 0], [0, 0, 0]], np.int32)
    c_ref = S.normal_codes(g, c_reference=True)
    dflt = S.normal_codes(g, c_reference=False)
    # n = (1,0,0): xbit 1, y = z = 0
    assert c_ref[0] == dflt[0] == 3969
    # n = (0,1,0): y = 31; s g_x = -0.0 is not > 0
    assert c_ref[1] == dflt[1] == 3968 + 31 * 2
    # n = (0,0,-1): z = -31
    assert c_ref[2] == dflt[2] == 3968 - 63 * 31 * 2
    # n = -(1,1,1)/sqrt3: s g = -17.898 -> trunc -17, round -18
    assert c_ref[3] == 3968 + (63 * -17 - 17) * 2
    assert dflt[3] == 3968 + (63 * -18 - 18) * 2
    # n = (-0.6, 0.8, 0): y = 24.8 -> 24 (trunc) / 25 (round), xbit 0
    assert c_ref[4] == 3968 + 24 * 2 and dflt[4] == 3968 + 25 * 2
    assert c_ref[5] == 7879 and dflt[5] == 8191


def test_normal_codes_range_and_decode_error():
    rng = np.random.default_rng(2)
    g = rng.normal(size=(20000, 3))
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    n_true = -g
    for mode, delta in ((True, 1 / 31), (False, 0.5 / 31)):
        codes = S.normal_codes(g * 50, c_reference=mode)
        assert codes.dtype == np.uint16 and codes.min() >= 0 and codes.max() <= 7937
        normals, valid = S.code_normals(c_reference=mode)
        assert normals.shape == (8192, 3) and valid.shape == (8192,)
        assert np.all(valid[codes])
        z, y, xb = S.decode(codes)
        # the quantised y and z lie within one quantisation step of the true components
        assert np.all(np.abs(y / 31 - n_true[:, 1]) <= delta + 1e-6)
        assert np.all(np.abs(z / 31 - n_true[:, 2]) <= delta + 1e-6)
        # sign of x
        assert np.all((xb == 1) == (n_true[:, 0] > 0))
        # the reconstructed vector (y, z quantised, x from the unit length) is within the
        # bound that this quantisation allows: |dx| <= sqrt(|d(x^2)|), |d(x^2)| <= d(2|ny| + 2|nz| + 2d)
        q = np.stack(
            [np.where(xb == 1, 1, -1) * np.sqrt(np.maximum(1 - (y / 31) ** 2 - (z / 31) ** 2, 0)), y / 31, z / 31],
            axis=1,
        )
        bound2 = 2 * delta**2 + delta * (2 * np.abs(n_true[:, 1]) + 2 * np.abs(n_true[:, 2]) + 2 * delta)
        assert np.all(np.sum((q - n_true) ** 2, axis=1) <= bound2 + 1e-6)
        dec = normals[codes].astype(np.float64)
        if mode:  # C mode decodes without renormalising: exactly q in float32
            np.testing.assert_allclose(dec, q, atol=1e-5)
        else:  # renormalised: unit length, and within twice the bound
            np.testing.assert_allclose(np.linalg.norm(dec, axis=1), 1, atol=1e-6)
            assert np.all(np.sum((dec - n_true) ** 2, axis=1) <= 4 * bound2 + 1e-6)
        # away from the x = 0 rim the reconstruction is tight
        inner = np.abs(n_true[:, 0]) > 0.5
        assert np.max(np.linalg.norm(dec[inner] - n_true[inner], axis=1)) < 4 * delta


# --------------------------------------------------------------------------------------
# shading table
# --------------------------------------------------------------------------------------


def _shade(n, L, H):
    return min(30 + 100 * max(float(np.dot(n, L)), 0) + 130 * max(float(np.dot(n, H)), 0) ** 10, 255)


@pytest.mark.parametrize("c_reference", [False, True])
def test_shading_table_hand_computed(c_reference):
    L = np.array([0.6, 0.8, 0.0])
    H = np.array([0.0, 1.0, 0.0])
    t = S.shading_table(L, H, c_reference=c_reference)
    assert t.shape == (8192,) and t.dtype == np.float32
    cases = {
        S.encode(0, 0, 1): 90.0,  # n = (1, 0, 0): 30 + 60
        S.encode(0, 0, 0): 30.0,  # n = (-1, 0, 0): ambient only
        S.encode(0, 31, 1): 240.0,  # n = (0, 1, 0): 30 + 80 + 130
        S.encode(0, 31, 0): 240.0,  # n_x = 0: both x bits shade alike
    }
    n15 = np.array([math.sqrt(1 - (15 / 31) ** 2), 15 / 31, 0.0])
    cases[S.encode(0, 15, 1)] = _shade(n15, L, H)  # 121.31
    n15m = n15 * [-1, 1, 1]
    cases[S.encode(0, 15, 0)] = _shade(n15m, L, H)
    for code, v in cases.items():
        if c_reference:
            assert t[code] == math.floor(v + 0.5), (code, t[code], v)
        else:
            assert abs(float(t[code]) - v) < 1e-3, (code, t[code], v)
    # clamp at 255: n = L = H
    t2 = S.shading_table([1, 0, 0], [1, 0, 0], c_reference=c_reference)
    assert t2[S.encode(0, 0, 1)] == 255  # 30 + 100 + 130 = 260
    # zero normal and unused codes: ambient
    zero = S.C_ZERO_NORMAL_CODE if c_reference else S.ZERO_NORMAL_CODE
    assert t[zero] == 30 and t2[zero] == 30
    assert np.all(t[S.N_CODES :] == 30)


def test_shading_table_c_reference_rounds_half_up():
    t = np.asarray(S.shading_table([0.6, 0.8, 0.0], [0.0, 1.0, 0.0], c_reference=True))
    assert np.all(t == np.floor(t))
    assert S._round_half_up(np.array([76.5, 77.5, 2.49999], np.float32)).tolist() == [77, 78, 2]


def test_light_vectors():
    L0 = np.array([0.5, 0.7, -1.0]) / np.linalg.norm([0.5, 0.7, -1.0])
    E0 = np.array([0.0, 0.0, -1.0])
    H0 = (L0 + E0) / np.linalg.norm(L0 + E0)
    L, H = S.light_vectors(np.eye(3))
    np.testing.assert_allclose(L, L0, atol=1e-6)
    np.testing.assert_allclose(H, H0, atol=1e-6)
    # a rotation maps view directions d to d @ R
    c, s = math.cos(0.3), math.sin(0.3)
    R = np.array([[1, 0, 0], [0, c, s], [0, -s, c]])
    L, H = S.light_vectors(R)
    np.testing.assert_allclose(L, L0 @ R, atol=1e-6)
    np.testing.assert_allclose(H, H0 @ R, atol=1e-6)
    # C quirk: with no translation it is the same; with one, the light moves with it
    M = np.eye(4)
    M[:3, :3] = R
    Lc, Hc = S.light_vectors_c_reference(M)
    np.testing.assert_allclose(Lc, L0 @ R, atol=1e-6)
    np.testing.assert_allclose(Hc, H0 @ R, atol=1e-6)
    t = np.array([62.5, 62.5, 26.5])
    M[3, :3] = t
    Lc, Hc = S.light_vectors_c_reference(M)
    Lq = L0 @ R + t
    Lq /= np.linalg.norm(Lq)
    Eq = E0 @ R + t
    Eq /= np.linalg.norm(Eq)
    Hq = (Lq + Eq) / np.linalg.norm(Lq + Eq)
    np.testing.assert_allclose(Lc, Lq, atol=1e-6)
    np.testing.assert_allclose(Hc, Hq, atol=1e-6)
    assert Lc.dtype == np.float32


# --------------------------------------------------------------------------------------
# octree
# --------------------------------------------------------------------------------------


def test_octree_single_voxel_footprint():
    shape = (5, 4, 6)
    for pos in [(0, 0, 0), (4, 3, 5), (2, 1, 3), (0, 3, 2)]:
        op = np.zeros(shape, np.uint8)
        op[pos] = 7
        t = O.build_octree(op)
        lv0 = t.levels[0]
        assert lv0.shape == (4, 3, 5)
        expect = np.zeros(lv0.shape, bool)
        sl = tuple(slice(max(p - 1, 0), min(p + 1, s - 1)) for p, s in zip(pos, shape))
        expect[sl] = True  # cells {p-1, p} per axis, within range
        np.testing.assert_array_equal(lv0, expect)
        assert t.levels[-1].shape == (1, 1, 1) and bool(t.levels[-1][0, 0, 0])


def test_octree_or_up_odd_sizes():
    rng = np.random.default_rng(4)
    for shape in [(10, 7, 5), (2, 2, 2), (18, 3, 9), (33, 2, 4)]:
        op = (rng.random(shape) < 0.03).astype(np.uint8) * 200
        t = O.build_octree(op)
        assert t.levels[0].shape == tuple(s - 1 for s in shape)
        assert t.levels[t.top].shape == (1, 1, 1)
        assert t.top == max(math.ceil(math.log2(s - 1)) if s > 2 else 0 for s in shape)
        for L in range(1, t.top + 1):
            child, parent = t.levels[L - 1], t.levels[L]
            assert parent.shape == tuple(-(-s // 2) if s > 1 else 1 for s in child.shape)
            for p in np.ndindex(parent.shape):
                kids = child[tuple(slice(2 * q, 2 * q + 2) for q in p)]
                assert parent[p] == kids.any()
        assert t.occupied_counts() == tuple(int(lv.sum()) for lv in t.levels)
        assert t.empty_level.dtype == np.int8 and t.empty_level.shape == t.levels[0].shape


def test_empty_level_matches_descend():
    rng = np.random.default_rng(5)
    for shape, p in [
        ((9, 6, 12), 0.01),
        ((17, 17, 5), 0.004),
        ((4, 4, 4), 0.05),
        ((3, 9, 2), 0.05),
        ((12, 12, 12), 0.0),
    ]:
        op = (rng.random(shape) < p).astype(np.uint8)
        t = O.build_octree(op)
        for cell in np.ndindex(t.shape):
            visited, level = O.descend(t, cell)
            assert level == t.empty_level[cell], (shape, cell)
            assert visited == (t.top - level + 1 if level >= 0 else t.top + 1)
            # a descent from a lower start stops at the same empty level when it is below
            _v5, l5 = O.descend(t, cell, start_level=1)
            assert l5 == (min(level, 1) if level >= 0 else -1)


def test_c_reference_base():
    rng = np.random.default_rng(6)
    op = (rng.random((7, 6, 5)) < 0.05).astype(np.uint8)
    base = O.c_reference_base(op)
    assert base.shape == op.shape
    np.testing.assert_array_equal(base[:-1, :-1, :-1], O.build_octree(op).levels[0])
    occ = op != 0
    for x, y, z in np.ndindex(op.shape):
        xs, ys, zs = {x, min(x + 1, 6)}, {y, min(y + 1, 5)}, {z, min(z + 1, 4)}
        assert base[x, y, z] == any(occ[a, b, c] for a in xs for b in ys for c in zs)


# --------------------------------------------------------------------------------------
# real data
# --------------------------------------------------------------------------------------


@pytest.mark.skipif(not HEAD2.exists(), reason=f"{HEAD2} not present")
def test_head_scaleddown2_preprocessing():
    d = read_den_raw(HEAD2, (128, 128, 56))
    for mode in (True, False):
        t0 = time.perf_counter()
        c = C.classify(d, C.default_ct_tf(), c_reference=mode)
        t1 = time.perf_counter()
        tree = O.build_octree(c.opacity)
        t2 = time.perf_counter()
        assert c.shape == (126, 126, 54)
        assert tree.shape == (125, 125, 53) and tree.top == 7
        nz = int(np.count_nonzero(c.opacity))
        occ = tree.occupied_counts()
        print(
            f"\nhead-scaleddown2 c_reference={mode}: working volume {c.shape}, "
            f"{nz} voxels with opacity > 0, {occ[0]} of {tree.levels[0].size} level-0 cells "
            f"occupied, per level {occ}; classify {1e3 * (t1 - t0):.0f} ms, "
            f"octree {1e3 * (t2 - t1):.0f} ms"
        )
        assert 0 < nz < c.opacity.size
        # the C zero-normal code only where the gradient vanishes
        g = C.gradients(d)
        zero = (g * g).sum(-1) == 0
        code = S.C_ZERO_NORMAL_CODE if mode else S.ZERO_NORMAL_CODE
        np.testing.assert_array_equal(c.normal_code == code, zero)
        for cell in [(60, 60, 27), (0, 0, 0), (124, 124, 52), (30, 90, 10)]:
            assert O.descend(tree, cell)[1] == tree.empty_level[cell]


@pytest.mark.slow
def test_preprocessing_speed_256():
    """256 x 256 x 226 (14.8 M voxels): classification + octree in a few seconds."""
    if HEAD2.exists():
        from scipy import ndimage

        d2 = read_den_raw(HEAD2, (128, 128, 56)).astype(np.float32)
        d = np.clip(np.rint(ndimage.zoom(d2, (2, 2, 226 / 56), order=1)), 0, 255).astype(np.uint8)
    else:
        d = np.random.default_rng(7).integers(0, 256, (256, 256, 226), dtype=np.uint8)
    assert d.shape == (256, 256, 226)
    for mode in (True, False):
        t0 = time.perf_counter()
        c = C.classify(d, c_reference=mode)
        t1 = time.perf_counter()
        tree = O.build_octree(c.opacity)
        t2 = time.perf_counter()
        print(
            f"\n256x256x226 c_reference={mode}: classify {t1 - t0:.2f} s, octree {t2 - t1:.2f} s, "
            f"{int(np.count_nonzero(c.opacity))} non-zero voxels, {tree.occupied_counts()[0]} "
            f"occupied level-0 cells, top {tree.top}"
        )
        assert c.shape == (254, 254, 224) and tree.top == 8
        assert t2 - t0 < 10.0
