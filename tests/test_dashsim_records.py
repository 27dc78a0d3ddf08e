"""Issue 21, item 5: dashsim refuses an inconsistent record before it simulates it.

Each test builds a valid record here (a 16 x 16 synthetic TileWork or a random adaptive
trace, with an access trace in volren's layout), corrupts one field, and expects a
:class:`dashsim.errors.DashsimError` naming that field; the property test corrupts a random
field of a saved record and expects loading and simulating it to give a DashsimError or
the same result twice, never another exception.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from dashsim import costs as C
from dashsim.adaptive_work import load_work
from dashsim.cli import main
from dashsim.errors import DashsimError, OptionsError
from dashsim.experiment import parse_scheme
from dashsim.frame import simulate
from dashsim.memory import DashMemory
from dashsim.schema import RULE_KEYS, TRACE_KEYS
from dashsim.work import MAX_SYNTHETIC_SIZE, synthetic_head
from test_dashsim_adaptive import random_trace

PAGE = 4096
SIDE = 16


def access_arrays(w: int, h: int, pixels, seed: int = 0) -> dict:
    """A valid access trace of the rays of ``pixels`` on a ``w x h`` image, in volren's
    page-aligned layout (``acc_*`` keys): a few reads per ray in the read-only arrays."""
    rng = np.random.default_rng(seed)
    sizes = [
        ("data", 1000),
        ("opacity", 512),
        ("normal", 1024),
        ("octree", 74),
        ("shading", 7938),
        ("depth_cue", 56),
        ("image", w * h),
        ("pixel_state", w * h),
        ("queues", 4160),
    ]
    base = np.arange(len(sizes), dtype=np.int64) * 2 * PAGE
    nbytes = np.array([n for _, n in sizes], np.int64)
    pixels = np.asarray(pixels, np.int64)
    R = len(pixels)
    per_ray = rng.integers(0, 6, R)
    arrays = rng.choice([1, 2, 3, 5], per_ray.sum())  # opacity, normal, octree, depth_cue
    addr = base[arrays] + (rng.random(len(arrays)) * nbytes[arrays]).astype(np.int64)
    return dict(
        acc_addresses=addr.astype(np.uint32),
        acc_offsets=np.concatenate([[0], np.cumsum(per_ray)]),
        acc_pixel=pixels.astype(np.int32),
        acc_write=(base[6] + pixels).astype(np.uint32),
        acc_samples=per_ray.astype(np.int32),
        acc_cells_visited=np.zeros(R, np.int32),
        acc_cells_skipped=np.zeros(R, np.int32),
        acc_layout_name=np.array([n for n, _ in sizes]),
        acc_layout_base=base,
        acc_layout_bytes=nbytes,
        acc_layout_writable=np.array([n in ("shading", "image", "pixel_state", "queues") for n, _ in sizes]),
        acc_align=np.int64(PAGE),
        acc_octree_levels=np.array([0, 64, 72, 73], np.int64),
        acc_width=np.int64(w),
        acc_height=np.int64(h),
    )


def tilework_arrays() -> dict:
    """A valid TileWork record with its access trace: the keys TileWork.save writes."""
    fw = synthetic_head(size=SIDE, tile=4)
    d = {"tile": np.int64(fw.tile), "image_shape": np.asarray(fw.image_shape), "shading_entries": np.int64(500)}
    d.update(
        {k: fw.count(k) for k in ("rays_cast", "rays_hit", "samples", "cells_visited", "cells_skipped", "rays_early")}
    )
    d.update(access_arrays(SIDE, SIDE, np.arange(SIDE * SIDE)))
    return d


def adaptive_arrays() -> dict:
    """A valid AdaptiveTrace record (the rule '> 16') with the access trace of its traced rays."""
    tr = random_trace(0, 20, 18, 8, 4, 16)
    d = {k: np.asarray(getattr(tr, k)) for k in TRACE_KEYS}
    d.update(threshold=np.float64(16), compare=np.array(">"), c_reference=np.bool_(False), metric=np.array("maxdiff"))
    d.update(access_arrays(20, 18, np.flatnonzero(tr.traced.ravel()), seed=1))
    return d


RECORDS = {"tilework": tilework_arrays, "adaptive": adaptive_arrays}


def run(path, P: int = 3):
    """Load and simulate as ``dashsim run PATH --memory dash`` does: the frame's cycles."""
    r = simulate(load_work(path), P, "task-queue", memory=DashMemory("dash"))
    r.check()
    return r.frame_cycles


def saved(tmp_path, kind: str, name: str = "rec", **change) -> str:
    d = RECORDS[kind]()
    for k, v in change.items():
        if v is None:
            del d[k]
        else:
            d[k] = v(d[k]) if callable(v) else v
    path = tmp_path / f"{name}.npz"
    np.savez(path, **d)
    return path


@pytest.mark.parametrize("kind", sorted(RECORDS))
def test_the_valid_records_simulate(tmp_path, kind):
    path = saved(tmp_path, kind)
    assert run(path) == run(path) > 0
    assert main(["run", str(path), "--memory", "dash", "--P", "4"]) == 0


def _truncate_rays(n):
    """The access trace of the first ``n`` rays only (a consistent trace of too few rays)."""

    def change(d):
        off = d["acc_offsets"][: n + 1]
        return {
            "acc_offsets": off,
            "acc_addresses": d["acc_addresses"][: off[-1]],
            **{
                k: d[k][:n] for k in ("acc_pixel", "acc_write", "acc_samples", "acc_cells_visited", "acc_cells_skipped")
            },
        }

    change.whole = True  # a change of the whole record, not of one array
    return change


TILEWORK_CASES = [  # (field, corruption, the field the error names)
    ("tile", np.int64(0), "tile"),
    ("tile", np.array([4, 4]), "tile"),
    ("tile", np.array("four"), "tile"),
    ("tile", np.float64("nan"), "tile"),
    ("tile", np.float64(1e300), "tile"),
    ("tile", np.float64(4.5), "tile"),
    ("image_shape", np.array([16]), "image_shape"),
    ("image_shape", np.array([16.5, 16]), "image_shape"),
    ("image_shape", np.array([0, 16]), "image_shape"),
    ("image_shape", np.array([10**9, 16]), "image_shape"),
    ("image_shape", np.array([17, 16]), "image_shape"),  # a grid of 5 x 4 tiles: the counters are 4 x 4
    ("shading_entries", np.int64(-1), "shading_entries"),
    ("shading_entries", np.array([1, 2]), "shading_entries"),
    ("shading_entries", np.int64(1 << 50), "shading_entries"),
    ("shading_entries", np.int64(9000), "shading_entries"),  # more than the layout's 7,938-entry table
    ("samples", lambda a: -a, "samples"),
    ("samples", lambda a: np.where(a > 0, np.nan, 0.0), "samples"),
    ("samples", lambda a: a.astype(str), "samples"),
    ("samples", lambda a: a.astype(complex), "samples"),
    ("samples", lambda a: a[:, :3], "samples"),
    ("samples", lambda a: a * 1e300, "samples"),
    ("rays_hit", lambda a: a.astype(np.uint64) + np.uint64(2**63), "rays_hit"),
    ("rays_cast", None, "rays_cast"),  # missing
    ("extra_cycles_direct", np.full((4, 4), 1 << 60, np.int64), "cycles"),
    ("acc_addresses", lambda a: a.astype(np.int64) - 2**40, "acc_addresses"),
    ("acc_addresses", lambda a: np.where(np.arange(len(a)) == 0, 3 * PAGE - 1, a), "acc_addresses"),  # a gap
    ("acc_addresses", lambda a: a.astype(np.float64) + 0.5, "acc_addresses"),
    ("acc_offsets", lambda a: a[::-1], "acc_offsets"),
    ("acc_offsets", lambda a: a[:-1], "acc_offsets"),
    ("acc_pixel", lambda a: np.where(a == 3, SIDE * SIDE, a), "acc_pixel"),
    ("acc_pixel", lambda a: np.where(a == 3, 4, a), "acc_pixel"),  # pixel 4 twice, pixel 3 not at all
    ("acc_write", lambda a: a + 2 * PAGE, "acc_write"),
    ("acc_samples", lambda a: a[:-1], "acc_samples"),
    ("acc_align", np.int64(0), "acc_align"),
    ("acc_align", np.int64(3), "acc_align"),
    ("acc_align", np.float64(1e300), "acc_align"),
    ("acc_align", np.array([PAGE, PAGE]), "acc_align"),
    ("acc_layout_base", lambda a: a[:-1], "acc_layout_base"),  # unequal lengths
    ("acc_layout_base", lambda a: a // 4, "acc_layout_base"),  # arrays overlap
    ("acc_layout_bytes", lambda a: -a, "acc_layout_bytes"),
    ("acc_layout_bytes", lambda a: a * 10**6, "acc_layout_bytes"),
    ("acc_layout_name", lambda a: np.where(a == "image", "picture", a), "acc_layout_name"),
    ("acc_layout_name", lambda a: np.arange(len(a)), "acc_layout_name"),
    ("acc_layout_name", lambda a: np.where(a == "data", "opacity", a), "acc_layout_name"),
    ("acc_layout_writable", lambda a: a[:2], "acc_layout_writable"),
    ("acc_octree_levels", lambda a: a[::-1], "acc_octree_levels"),
    ("acc_width", np.int64(10**9), "acc_width"),
    ("acc_width", np.int64(8), "acc_"),  # pixels beyond 8 x 16, or a frame of another size
    ("acc_height", np.array([16, 16]), "acc_height"),
    ("acc_pixel", _truncate_rays(100), "acc_pixel"),  # the probe's trace of 100 of the frame's rays
]


def _corrupt(tmp_path, kind, field, value):
    d = RECORDS[kind]()
    if value is None:
        del d[field]
    elif callable(value):
        got = value(d) if getattr(value, "whole", False) else value(d[field])
        d.update(got if isinstance(got, dict) else {field: got})
    else:
        d[field] = value
    path = tmp_path / "bad.npz"
    np.savez(path, **d)
    return path


@pytest.mark.parametrize("field, value, named", TILEWORK_CASES)
def test_a_corrupt_tilework_field_is_refused_by_name(tmp_path, field, value, named):
    path = _corrupt(tmp_path, "tilework", field, value)
    with pytest.raises(DashsimError, match=named):
        run(path)


ADAPTIVE_CASES = [
    ("wmax", np.int64(3), "wmax"),
    ("wmax", np.int64(0), "wmax"),
    ("wmax", np.array([4, 4]), "wmax"),
    ("tile", np.float64("nan"), "tile"),
    ("width", np.int64(10**9), "width"),
    ("width", np.array("wide"), "width"),
    ("height", np.int64(17), "traced"),  # the per-pixel arrays are 18 rows high
    ("traced", lambda a: np.where(a, np.nan, 0.0), "traced"),
    ("traced", lambda a: a[:, :-1], "traced"),
    ("samples", lambda a: a - 100, "samples"),
    ("samples", lambda a: a.astype(str), "samples"),
    ("cells_visited", lambda a: np.where(a >= 0, np.inf, 0.0), "cells_visited"),
    ("colour", lambda a: np.where(a > 0, np.nan, a), "colour"),
    ("colour", lambda a: a[..., :3], "colour"),
    ("region_size", lambda a: a[:-1], "region_"),  # region arrays of unequal lengths
    ("region_size", lambda a: a * 1000, "region_size"),
    ("region_xy", lambda a: a.ravel()[:-1], "region_xy"),
    ("region_xy", lambda a: a + 10**6, "region_xy"),
    ("region_split", lambda a: a[1:], "region_split"),
    ("region_parent", lambda a: a + 10**6, "region_parent"),
    ("threshold", np.float64("nan"), "threshold"),
    ("threshold", np.array("sixteen"), "threshold"),
    ("threshold", np.array([16.0, 8.0]), "threshold"),
    ("threshold", np.float64(-1), "threshold"),
    ("compare", np.array([">", ">="]), "compare"),
    ("c_reference", np.array([True, False]), "c_reference"),
    ("metric", np.int64(5), "metric"),
    ("acc_pixel", _truncate_rays(10), "acc_pixel"),
    ("acc_width", np.int64(16), "acc_"),
]


@pytest.mark.parametrize("field, value, named", ADAPTIVE_CASES)
def test_a_corrupt_adaptive_trace_field_is_refused_by_name(tmp_path, field, value, named):
    path = _corrupt(tmp_path, "adaptive", field, value)
    with pytest.raises(DashsimError, match=named):
        run(path)


@pytest.mark.parametrize("kind", sorted(RECORDS))
def test_an_array_header_larger_than_its_data_is_refused(tmp_path, kind):
    # an .npy member whose header declares 10^12 values: loading it would allocate them
    import zipfile

    member = "samples" if kind == "tilework" else "acc_pixel"
    path = saved(tmp_path, kind, **{member: None})
    header = b"{'descr': '<i8', 'fortran_order': False, 'shape': (1000000000000,), }"
    header += b" " * (63 - (len(header) + 10) % 64) + b"\n"
    with zipfile.ZipFile(path, "a") as zf:
        zf.writestr(f"{member}.npy", b"\x93NUMPY\x01\x00" + len(header).to_bytes(2, "little") + header + b"\0" * 64)
    with pytest.raises(DashsimError, match="declares shape"):
        run(path)


COST_CASES = [
    (dict(ray=-1.0), "ray"),
    (dict(sample=float("nan")), "sample"),
    (dict(cell=1e300), "cell"),
    (dict(pixel="60"), "pixel"),
    (dict(entry=True), "entry"),
    (dict(miss=-5.0), "miss"),
    (dict(miss=float("inf")), "miss"),
    (dict(hidden_misses=float("nan")), "hidden_misses"),
    (dict(hidden_misses=1e6), "hidden_misses"),
    (dict(ray=[1.0]), "ray"),
]


@pytest.mark.parametrize("change, named", COST_CASES)
def test_a_corrupt_cost_is_refused_by_name(tmp_path, change, named):
    good = dict(ray=900.0, sample=700.0, cell=0.0, pixel=60.0, entry=300.0, miss=150.0, hidden_misses=2.0)
    C.Costs(**good)
    with pytest.raises(DashsimError, match=named):
        C.Costs(**{**good, **change})
    # the same field in a costs file
    path = tmp_path / "costs.json"
    path.write_text(json.dumps({**good, **change}))
    with pytest.raises(DashsimError, match=named):
        C.Costs.load(path)


def test_a_costs_file_that_is_not_one(tmp_path):
    path = tmp_path / "costs.json"
    good = C.default_costs().as_dict()
    path.write_text(json.dumps(good))
    assert C.Costs.load(path) == C.Costs(**good)
    for text, named in (
        ("[1, 2]", "object"),
        ('{"ray": 1}', "sample"),
        ("{not json", "not a costs JSON"),
        ('{"ray": 1e999, "sample": 1, "cell": 0, "pixel": 1, "entry": 1}', "ray"),
        ('{"ray": NaN, "sample": 1, "cell": 0, "pixel": 1, "entry": 1}', "ray"),
    ):
        path.write_text(text)
        with pytest.raises(DashsimError, match=named):
            C.Costs.load(path)
    # through the command line: one line, exit status 2
    path.write_text(json.dumps({**good, "sample": -1}))
    assert main(["run", "synthetic:16", "--costs", str(path)]) == 2


@pytest.mark.parametrize("spec", ["synthetic:100000", "synthetic:0", "synthetic:-5"])
def test_synthetic_frames_are_bounded(spec, capsys):
    assert main(["run", spec]) == 2
    assert "synthetic frame size" in capsys.readouterr().err
    with pytest.raises(OptionsError, match=str(MAX_SYNTHETIC_SIZE)):
        synthetic_head(size=MAX_SYNTHETIC_SIZE + 1)
    synthetic_head(size=8, tile=4)


@pytest.mark.parametrize("spec", ["task-queue:abc", "task-queue:0", "task-queue:-4", "task-queue:99999999"])
def test_a_schemes_tile_must_be_an_integer(spec, capsys):
    with pytest.raises(OptionsError, match="tile"):
        parse_scheme(spec)
    assert main(["run", "synthetic:16", "--scheme", spec]) == 2
    assert "internal error" not in capsys.readouterr().err


@pytest.mark.parametrize(
    "kind, field, value",
    [
        ("tilework", "acc_align", np.int64(0)),
        ("tilework", "acc_pixel", _truncate_rays(100)),
        ("adaptive", "region_size", lambda a: a[:-1]),
        ("adaptive", "threshold", np.array("x")),
    ],
)
def test_the_command_line_reports_a_corrupt_record_in_one_line(tmp_path, capsys, kind, field, value):
    path = _corrupt(tmp_path, kind, field, value)
    assert main(["run", str(path), "--memory", "dash", "--P", "4"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("dashsim: error: ") and "internal error" not in err and err.count("\n") == 1


# -- property: a record with any one field corrupted loads and simulates, or is refused --------
hypothesis = pytest.importorskip("hypothesis")
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

CORRUPTIONS = ("shape", "dtype", "nan", "negative", "huge", "missing", "extra", "scalar")


def corrupt(a: np.ndarray, how: str, rng) -> np.ndarray | None:
    """``a`` corrupted ``how`` (None: the field removed)."""
    a = np.asarray(a)
    if how == "missing":
        return None
    if how == "shape":
        return a.reshape(-1)[: max(0, a.size - 1)] if a.size > 1 else np.stack([a, a])
    if how == "dtype":
        if a.dtype.kind in "US":  # a string field as numbers
            return np.arange(a.size, dtype=np.float64).reshape(a.shape)
        return a.astype(str) if rng.random() < 0.5 else a.astype(np.complex128)
    if how == "extra":
        flat = a.reshape(-1)
        return np.concatenate([flat, flat[:1] if flat.size else np.zeros(1, a.dtype)])
    if how == "scalar":
        return np.asarray(a.reshape(-1)[0] if a.size else 0)
    if a.dtype.kind in "US":
        return np.asarray(rng.integers(-5, 5))
    f = a.astype(np.float64)
    pick = rng.random(f.shape) < 0.3 if f.ndim else True
    value = {"nan": np.nan, "negative": -7.0, "huge": 1e300}[how]
    return np.where(pick, value, f)


def saved_with_corrupt_field(d: dict, key: str, how: str, seed: int, folder) -> Path:
    """``d`` written as ``folder/bad.npz`` with its field ``key`` corrupted ``how``."""
    d = dict(d)
    bad = corrupt(d[key], how, np.random.default_rng(seed))
    if bad is None:
        del d[key]
    else:
        d[key] = bad
    path = Path(folder) / "bad.npz"
    np.savez(path, **d)
    return path


@settings(max_examples=30)
@given(
    kind=st.sampled_from(sorted(RECORDS)),
    key_index=st.integers(0, 10**6),
    how=st.sampled_from(CORRUPTIONS),
    seed=st.integers(0, 2**32 - 1),
)
def test_any_corrupt_field_is_refused_or_simulates_consistently(tmp_path_factory, kind, key_index, how, seed):
    d = RECORDS[kind]()
    keys = sorted(set(d) - ({"metric"} if kind == "adaptive" else set()) | (set(RULE_KEYS) & set(d)))
    key = keys[key_index % len(keys)]
    path = saved_with_corrupt_field(d, key, how, seed, tmp_path_factory.mktemp("prop"))
    try:
        first = run(path)
    except DashsimError:
        return
    assert run(path) == first  # accepted: the same frame, simulated the same way


def test_a_picture_path_must_name_a_format():
    from dashsim.results import check_picture_path

    for ok in ("t.png", "t.PDF", "t.svg", "t"):
        check_picture_path(ok)
    with pytest.raises(OptionsError, match=r"--timeline.*xyz"):
        check_picture_path("t.xyz", "--timeline")


def test_a_corrupt_compressed_member_is_a_record_error(tmp_path):
    d = tilework_arrays()
    path = tmp_path / "z.npz"
    np.savez_compressed(path, **d)
    raw = bytearray(path.read_bytes())
    at = raw.find(b"samples.npy") + 200  # inside the compressed data of one member
    raw[at : at + 64] = bytes(64)
    path.write_bytes(bytes(raw))
    with pytest.raises(DashsimError):
        run(path)


@pytest.mark.parametrize("field, value", [("sample", "abc"), ("ray", [1, 2]), ("miss", "x"), ("pixel", True)])
def test_run_costs_file_fields_are_named(tmp_path, capsys, field, value):
    """run --costs reads the file with Costs.load: a non-numeric field is one line naming
    it (it was float()'s ValueError, an internal error)."""
    path = tmp_path / "costs.json"
    path.write_text(json.dumps({**C.default_costs().as_dict(), field: value}))
    assert main(["run", "synthetic:16", "--costs", str(path)]) == 2
    err = capsys.readouterr().err
    assert field in err and "internal error" not in err and err.count("\n") == 1


def test_run_costs_file_gives_the_same_frame_as_before(tmp_path, capsys):
    """Integer coefficients in the JSON are read as the floats the simulation always used."""
    path = tmp_path / "costs.json"
    path.write_text(json.dumps({k: int(v) for k, v in C.default_costs().as_dict().items() if v is not None}))
    assert main(["run", "synthetic:16", "--P", "4", "--costs", str(path), "--json", str(tmp_path / "a.json")]) == 0
    capsys.readouterr()
    got = json.loads((tmp_path / "a.json").read_text())
    costs = C.Costs(**{k: float(v) for k, v in json.loads(path.read_text()).items()})
    from dashsim.frame import simulate

    want = simulate(synthetic_head(size=16, tile=4), 4, "task-queue", costs=costs)
    assert got["frame_ms"] == pytest.approx(want.frame_ms, rel=0, abs=0)


@pytest.mark.parametrize("flag", ["--timeline", "--owners"])
def test_run_picture_extension_checked_before_simulating(tmp_path, capsys, flag):
    assert main(["run", "synthetic:16", "--json", str(tmp_path / "a.json"), flag, str(tmp_path / "t.xyz")]) == 2
    err = capsys.readouterr().err
    assert flag in err and "picture format" in err and "internal error" not in err
    assert not (tmp_path / "a.json").exists()  # refused before anything was written
