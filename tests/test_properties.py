"""Issue 11: property tests (hypothesis) of the renderer's and the simulator's invariants.

Profiles (tests/conftest.py): ``ci`` (default: 12 derandomized cases per invariant) and
``nightly`` (``HYPOTHESIS_PROFILE=nightly``: 1000 per invariant).  Every render uses the
same volume shape (10^3 in, 8^3 working: one octree block, so the block list never changes
size), image (16 x 16) and grey CT classification, so each kernel configuration compiles
once per process; the cases vary values, transfer functions, angles, steps and the traced
options.  The configurations compiled: the default, tile 4, and the adaptive kernel (the
nightly profile adds a smaller ray pool and one device).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import given  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import dashsim  # noqa: E402
from dashsim.caches import Caches  # noqa: E402
from volren import AdaptiveOptions, RenderOptions, Volume, orthographic, prepare, render  # noqa: E402
from volren.adaptive import render_adaptive  # noqa: E402
from volren.classify import ct_ramp_tf  # noqa: E402
from volren.scene import TransparentVolumeWarning  # noqa: E402

SHAPE = (10, 10, 10)
SIZE = 16
U = 2.0**-24


# (dtype, power-of-two exponents) of the data: 8-bit as it is, 16-bit over its whole range,
# floats scaled far beyond float32's range and down to tiny values (classify's safe range)
DTYPES = [
    (np.uint8, (0, 0)),
    (np.uint16, (0, 0)),
    (np.int16, (0, 0)),
    (np.float32, (-100, 100)),
    (np.float64, (-1000, 1000)),
]


@st.composite
def scenes(draw):
    """A random volume (a few blobs of random density and width over noise, on 0-255) of a
    random dtype and scale, and a random CT ramp in the data's units."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    x = np.indices(SHAPE).astype(np.float64)
    data = rng.uniform(0, draw(st.floats(0, 80)), SHAPE)
    for _ in range(draw(st.integers(0, 4))):
        c = rng.uniform(0, 9, 3)[:, None, None, None]
        r = np.sqrt(((x - c) ** 2).sum(0))
        data += rng.uniform(50, 255) * np.clip(1 - r / rng.uniform(1, 6), 0, 1)
    low = draw(st.integers(0, 250))
    high = draw(st.integers(low + 1, 255))
    dtype, (k_lo, k_hi) = draw(st.sampled_from(DTYPES))
    data = np.clip(data, 0, 255)
    if dtype is np.uint8:
        data, tf = data.astype(np.uint8), ct_ramp_tf(low, high)
    elif dtype in (np.uint16, np.int16):
        off = 0 if dtype is np.uint16 else -32768
        data, tf = (np.rint(data * 257) + off).astype(dtype), ct_ramp_tf(low * 257 + off, high * 257 + off)
    else:
        k = draw(st.integers(k_lo, k_hi))
        data, tf = np.ldexp(data, k).astype(dtype), ct_ramp_tf(np.ldexp(low, k), np.ldexp(high, k))
    vol = Volume(data, name=f"random {seed}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TransparentVolumeWarning)
        return prepare(vol, tf)


views = st.tuples(st.floats(-180, 180), st.floats(-180, 180), st.sampled_from([0.5, 1.0, 1.5, 2.0]))
options = st.builds(
    dict,
    cutoff=st.floats(0.3, 1.0),
    depth_cue=st.floats(0.0, 0.9),
    octree=st.booleans(),
    early_stop=st.booleans(),
    skip_tiles=st.booleans(),
)


def _camera(scene, view):
    ax, ay, step = view
    return orthographic(scene.shape, ax, ay, size=SIZE, step=step)


def _in_range(rgba, cam) -> bool:
    """Finite, in [0, 1] up to float32 rounding: at most N (12 (L + N) + 35) 2^-24 above 1
    for N samples per ray on a volume of side L (the bound of tests/test_stability.py)."""
    n = cam.kmax + 1
    tol = n * (12 * (max(cam.volume_shape) + n) + 35) * U
    return bool(np.isfinite(rgba).all() and rgba.min() >= 0 and rgba.max() <= 1 + tol and rgba[..., 3].max() <= 1)


@given(scenes(), views, options)
def test_finite_in_range_output(scene, view, opts):
    """Any volume (dtype, scale), CT ramp, angle, step and options: a finite image in range."""
    cam = _camera(scene, view)
    frame = render(scene, cam, RenderOptions(**opts))
    assert _in_range(frame.rgba, cam)
    t = frame.work.totals()
    assert 0 <= t["rays_hit"] <= t["rays_traced"] <= cam.n_pixels and t["samples"] >= 0


@given(scenes(), views, options, st.randoms(use_true_random=False))
def test_independent_of_tile_order(scene, view, opts, rnd):
    cam = _camera(scene, view)
    base = render(scene, cam, RenderOptions(**opts))
    order = list(range(int(np.prod(base.work.grid))))
    rnd.shuffle(order)
    other = render(scene, cam, RenderOptions(tile_order=tuple(order), **opts))
    assert np.array_equal(base.rgba, other.rgba)
    assert base.work.totals() == other.work.totals()


# Each variation compiles a kernel of its own (~13 s on this machine): the ci profile varies
# the tile size only (the pool size and the device count have fixed-case tests in
# test_render.py and test_pool.py); the nightly one all three.
VARIATIONS = ["tile"] if hypothesis.settings.default.max_examples < 100 else ["tile", "pool", "devices"]


@given(scenes(), views, options, st.sampled_from(VARIATIONS))
def test_independent_of_tile_size_pool_and_devices(scene, view, opts, what):
    """The same bits with tile 4 (instead of 8), a pool of 1 tile of rays (instead of 64),
    or one device (instead of all: conftest asks for at least 2)."""
    cam = _camera(scene, view)
    base = render(scene, cam, RenderOptions(**opts))
    change = {"tile": dict(tile=4), "pool": dict(batch_tiles=1), "devices": dict(devices=1)}[what]
    other = render(scene, cam, RenderOptions(**change, **opts))
    assert np.array_equal(base.rgba, other.rgba)
    t, u = base.work.totals(), other.work.totals()
    assert t["samples"] == u["samples"] and t["rays_hit"] == u["rays_hit"]


@given(scenes(), views, options)
def test_optimizations_within_their_bounds(scene, view, opts):
    """The octree leaps only over empty space: the same image with it off.  Early
    termination stops once alpha > cutoff, so the rest of the ray could have added at most
    1 - cutoff to any channel (plus float32 rounding, the stability bound)."""
    cam = _camera(scene, view)
    opts = {**opts, "early_stop": False}
    full = render(scene, cam, RenderOptions(**{**opts, "octree": False}))
    leap = render(scene, cam, RenderOptions(**{**opts, "octree": True}))
    assert np.array_equal(full.rgba, leap.rgba)
    early = render(scene, cam, RenderOptions(**{**opts, "early_stop": True}))
    n = cam.kmax + 1
    tol = n * (12 * (max(cam.volume_shape) + n) + 35) * U
    assert np.max(np.abs(early.rgba - full.rgba)) <= (1 - opts["cutoff"]) + tol
    assert early.work.totals()["samples"] <= full.work.totals()["samples"]


@given(scenes(), views, options, st.sampled_from([">", ">="]))
def test_adaptive_threshold_0_is_nonadaptive(scene, view, opts, compare):
    """Threshold 0 splits every region (README: <= 0 splits all), so every pixel is traced
    and the image is the nonadaptive one, bit for bit."""
    cam = _camera(scene, view)
    base = render(scene, cam, RenderOptions(**opts))
    af = render_adaptive(scene, cam, RenderOptions(**opts), AdaptiveOptions(wmax=4, threshold=0.0, compare=compare))
    assert np.array_equal(base.rgba, af.rgba)


# --------------------------------------------------------------------------- dashsim


@given(
    st.integers(0, 2**32 - 1),
    st.integers(1, 64),
    st.sampled_from(sorted(dashsim.SCHEMES)),
    st.tuples(st.integers(1, 20), st.integers(1, 20)),
    st.floats(0, 0.9),
)
def test_dashsim_every_tile_once_and_repeatable(seed, P, scheme, grid, zero):
    """Random tile costs, P and scheme: the frame finishes (no deadlock: simulate returns),
    every tile is traced exactly once, each processor's busy + stall + sync + idle is the
    frame time, the busy time is the frame's work, and a second run is identical."""
    rng = np.random.default_rng(seed)
    cycles = rng.integers(0, 100_000, grid)
    cycles[rng.random(grid) < zero] = 0
    fw = dashsim.FrameWork.from_cycles(cycles, tile=8)
    costs = dashsim.Costs(ray=0, sample=0, cell=0, pixel=0, entry=0)
    a = dashsim.simulate(fw, P, scheme, costs=costs)
    a.check()
    assert (a.visits == 1).all() and a.work_cycles == int(cycles.sum())
    assert np.all(a.busy + a.stall + a.sync + a.idle == a.frame_cycles)
    b = dashsim.simulate(fw, P, scheme, costs=costs)
    da, db = a.to_dict(), b.to_dict()
    da.pop("wall_s"), db.pop("wall_s")
    assert da == db


@given(
    st.integers(0, 2**32 - 1),
    st.sampled_from([1, 4, 8, 12, 16]),
    st.sampled_from([24, 64, 300]),
    st.sampled_from([1, 2, 4, 8]),
    st.sampled_from([1, 2, 4]),
    st.booleans(),
)
def test_fast_cache_model_equals_the_one_access_at_a_time_one(seed, P, lines, n1, f2, enabled):
    rng = np.random.default_rng(seed)
    lat = dict(l1_hit=1, l2_hit=14, local=30, home=100, remote_dirty=135)
    homes = rng.integers(0, -(-P // 4), lines).astype(np.int16)
    a, b = (Caches(P, 4, n1, n1 * f2, homes, lat, enabled=enabled) for _ in range(2))
    waits = rng.integers(0, 5, len(a.bus_wait))
    for cs in (a, b):
        cs.bus_wait[:] = waits
    hot = rng.integers(0, lines, 6)
    for _ in range(int(rng.integers(1, 40))):
        p = int(rng.integers(P))
        n = int(rng.integers(0, 60))
        x = np.where(rng.random(n) < 0.3, rng.choice(hot, n), rng.integers(0, lines, n)).astype(np.int64)
        w = rng.random(n) < rng.choice([0.0, 0.05, 0.3])
        ca, sa = a.access(p, x, w)
        cb, sb = b.access_slow(p, x, w)
        assert np.array_equal(ca, cb) and sa == sb
    for u, v in zip(a.state(), b.state()):
        assert np.array_equal(u, v)
