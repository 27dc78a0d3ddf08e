"""Issue 11: numerical stability, each case against the float64 reference
(:mod:`volren.reference`) or a closed form.

Most cases share one working volume (16^3) and one image (18 x 18 pixels of spacing 1),
so the kernel compiles once for them.  Every output is checked for NaN and Inf.

Tolerance of the kernel (float32) against the reference (float64) on the same samples
(the two take the same sample set: the default mode decides the box in float64, see
``volren.rays.box_samples``): per sample,

* the position ``start + k step d`` is off by at most a few ulps of its magnitude:
  ``<= 4 (L + N) 2^-24`` per coordinate (``L`` the largest side, ``N`` samples per ray),
  and the trilinear fields (opacity in [0, 1], shaded colour in [0, 1]) change by at most
  1 per voxel of motion per coordinate, so by ``<= 3 * 4 (L + N) 2^-24``;
* interpolation (8 weights, 8 products and sums, the shading table product, depth cue)
  adds ``<= 32 2^-24``;
* compositing ``c += c_s (1 - a)``, ``a += a_s (1 - a)`` adds ``<= 3 2^-24``, and earlier
  errors are damped by ``(1 - a_s) <= 1``, so they add up at most linearly in ``N``.

Hence ``|kernel - reference| <= N (12 (L + N) + 35) 2^-24`` (:func:`tolerance`), and
an output is "in range" when it lies in ``[0, 1 + tolerance]``: the exact composite is at
most 1 (colour <= alpha <= 1), the float32 one may exceed it by its rounding (a fully
opaque white sample gives 255 * (1 / 255) = 1.0000001 in float32).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from conftest import hand_classified
from volren import RenderOptions, Volume, prepare, render
from volren.camera import Camera, look_at, orthographic
from volren.classify import classify, ct_tf_for
from volren.errors import VolumeError
from volren.rays import box_samples, ray_setup
from volren.reference import render_reference
from volren.rendering import view_table
from volren.scene import TransparentVolumeWarning, scene_from_classified

U = 2.0**-24  # float32 unit roundoff
DENSE = RenderOptions(octree=False, early_stop=False, skip_tiles=False)  # every sample, as the reference
SHAPE = (18, 18, 18)  # input; working volume 16^3, box [0, 15]^3
PIX = 18


def tolerance(camera: Camera) -> float:
    """The float32-vs-float64 bound of the module docstring for ``camera``'s rays."""
    n = camera.kmax + 1
    return n * (12 * (max(camera.volume_shape) + n) + 35) * U


def _sphere(dtype=np.uint8, lo=None, hi=None) -> np.ndarray:
    """A ball of ``hi`` in ``lo`` (default: the dtype's limits) in the 18^3 input."""
    info = np.iinfo(dtype) if np.issubdtype(dtype, np.integer) else np.finfo(dtype)
    x = np.indices(SHAPE) - 8.5
    inside = (x**2).sum(0) < 36
    return np.where(inside, info.max if hi is None else hi, info.min if lo is None else lo).astype(dtype)


@pytest.fixture(scope="module")
def scene():
    """An 8-bit ball with noise inside (so every ray meets varying opacity and normals)."""
    rng = np.random.default_rng(11)
    d = _sphere(np.uint8, 0, 200).astype(np.int32) + rng.integers(0, 55, SHAPE)
    return prepare(Volume(np.clip(d, 0, 255).astype(np.uint8), name="noisy ball"))


def _basis(w):
    """Two axes perpendicular to the dominant axis of ``w`` (image columns and rows)."""
    axis = int(np.argmax(np.abs(w)))
    rest = [a for a in range(3) if a != axis]
    u, v = np.zeros(3), np.zeros(3)
    u[rest[0]], v[rest[1]] = 1.0, 1.0
    return axis, u, v


def axis_camera(w, shape=(16, 16, 16), step=1.0, pix=PIX, depth=None) -> Camera:
    """Orthographic rays of direction ``w`` from a plane 2 voxels before the box, pixels of
    spacing 1 at -1, 0, 1, ..., 16 across it: rays exactly on the faces (0 and 15) and
    edges of the box, and just outside them."""
    w = np.asarray(w, np.float64)
    w = w / np.linalg.norm(w)
    axis, u, v = _basis(w)
    origin = -u - v
    origin[axis] = -2.0 if w[axis] > 0 else shape[axis] + 1.0
    return Camera(
        width=pix,
        height=pix,
        origin=origin,
        u=u,
        v=v,
        w=w,
        rotation=np.eye(3),
        matrix=np.eye(4),
        volume_shape=tuple(shape),
        step=step,
        depth=float(depth or shape[axis] + 4),
    )


def in_range(rgba, camera) -> bool:
    return bool(np.isfinite(rgba).all() and rgba.min() >= 0 and rgba.max() <= 1 + tolerance(camera))


def _check(frame, ref, camera):
    assert in_range(frame.rgba, camera)
    assert np.max(np.abs(frame.rgba - ref)) <= tolerance(camera)
    k0, k1 = box_samples(camera)
    assert np.array_equal(np.stack([k0, k1]), np.stack(ray_setup(camera)[2:]))  # the reference's samples
    assert frame.work.totals()["samples"] == int(np.sum(np.maximum(k1 - k0 + 1, 0)))


def test_box_samples_are_the_references():
    """The kernel's per-frame float64 box (rays.box_samples, a fast path) takes exactly the
    samples of the reference's ray_setup, for random and axis-aligned cameras."""
    rng = np.random.default_rng(4)
    for k in range(60):
        shape = tuple(int(x) for x in rng.integers(4, 60, 3))
        if k % 2:
            ax, ay = (float(rng.choice([0, 90, 180, -90, rng.uniform(-180, 180)])) for _ in range(2))
            cam = orthographic(shape, ax, ay, size=int(rng.integers(2, 50)), step=float(rng.choice([0.3, 1, 2])))
        else:
            cam = look_at(
                shape, eye=rng.uniform(-50, 100, 3), size=int(rng.integers(2, 50)), fov=float(rng.uniform(10, 120))
            )
        assert np.array_equal(box_samples(cam), np.stack(ray_setup(cam)[2:])), k


def test_device_box_is_the_hosts():
    """The default mode's box on the device (volren.kernels.box, float64 under
    jax.enable_x64) takes exactly rays.box_samples' samples: random views, views along
    and within 1e-7 / 1e-4 of each axis (parallel slabs), tiny and odd image sizes."""
    import jax

    from volren.kernels import box

    rng = np.random.default_rng(18)
    cams = []
    for _ in range(40):
        shape = tuple(int(x) for x in rng.integers(4, 90, 3))
        ax, ay = (
            float(rng.choice([0, 90, 180, -90, rng.uniform(-180, 180), rng.uniform(-1e-6, 1e-6)])) for _ in range(2)
        )
        cams.append(orthographic(shape, ax, ay, size=int(rng.integers(2, 70)), step=float(rng.choice([0.3, 1, 2]))))
    for w in AXES:
        _axis, u, v = _basis(np.asarray(w, float))
        cams += [axis_camera(np.asarray(w, float) + t * (u + 0.5 * v)) for t in (0.0, 1e-7, -1e-7, 1e-4)]
    cams.append(look_at((20, 30, 40), eye=(-40.0, 10.0, 70.0), size=33))  # perspective: the host's, put there
    devs = jax.devices()[:1]
    for k, cam in enumerate(cams):
        k0, k1 = (
            np.asarray(a).reshape(cam.height, box.row_stride(cam.width))[:, : cam.width].reshape(-1)
            for a in box.box_samples(cam, devs)
        )
        assert np.array_equal(np.stack([np.where(k1 < 0, 0, k0), k1]), box_samples(cam)), k


AXES = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]


@pytest.mark.parametrize("tilt", [0.0, 1e-7, -1e-7, 1e-4])
def test_rays_along_and_near_the_axes(scene, tilt):
    """Exactly along each axis and within 1e-7 (and 1e-4: the issue's case, where float32
    clipping took a sample outside the box) of it, on and beside faces and edges."""
    for w in AXES:
        w = np.asarray(w, float)
        _axis, u, v = _basis(w)
        cam = axis_camera(w + tilt * (u + 0.5 * v))
        _check(render(scene, cam, DENSE), render_reference(scene, cam), cam)


@pytest.mark.parametrize("w", [(1, 1, 1), (-1, 1, 1), (1, 1, 0), (0, 1, -1), (1, 1e-7, 1e-7)])
def test_grazing_edges_and_corners(scene, w):
    """Diagonals through the box's corners and face diagonals along its edges (the pixel
    grid puts rays on them up to rounding)."""
    cam = axis_camera(w)
    _check(render(scene, cam, DENSE), render_reference(scene, cam), cam)


def test_camera_inside_the_volume(scene):
    """A perspective eye in the middle of the box: rays start on the image plane 1 voxel
    before it, so the near half of the volume is behind the camera."""
    cam = look_at(scene.shape, eye=(7.5, 7.5, 7.5), target=(7.5, 7.5, 15.0), up=(0, 1, 0), size=PIX, fov=90)
    frame = render(scene, cam)
    ref = render_reference(scene, cam)
    assert frame.rgba[..., 3].max() > 0.5  # it sees the far shell
    dense = render(scene, cam, DENSE)
    _check(dense, ref, cam)
    # early termination stops at alpha > 0.95: at most 1 - 0.95 short of the reference
    assert np.max(np.abs(frame.rgba - ref)) <= 0.05 + tolerance(cam)


@pytest.mark.slow
def test_1e5_samples_of_tiny_opacity():
    """100001 samples of opacity a' = 1 - (1 - 1/255)^(1e-4) = 3.9e-7 (step 1e-4 through a
    volume of opacity 1/255): alpha = 1 - (1 - a')^N, the colour alpha times the shade.

    Float32 bound.  Each step computes A <- fl(A + fl(a' fl(1 - A))): the sum rounds by at
    most half an ulp of A (h = spacing(A_N) / 2, A growing to A_N), the product by
    a' 2^-24 and 1 - A by 2^-25 (times a'); earlier errors are damped by (1 - a') <= 1,
    so they add up to at most N (h + a' 2^-24 (1 + 1/2)).  a' itself is off by at most
    12 2^-24 relative (trilinear weights summing to 1 within 8 ulps, log1p/expm1 and the
    product), which moves A_N by at most N a' 12 2^-24 (dA_N/da' = N (1 - a')^(N-1) <= N).
    Total: |A - A_N| <= N (h + 13.5 a' 2^-24) = 1.9e-4 here.  (1 - (1 - a)^step, the
    kernel's former correction, cancels to an absolute error of up to 2^-24 in a': 15% of
    a', 6e-3 in A: caught by this bound.)
    """
    shape = (16, 16, 16)
    scene = scene_from_classified(hand_classified(np.ones(shape, np.uint8)))
    cam = axis_camera((0, 0, 1), shape, step=1e-4, depth=10.0)
    cam = Camera(**{**cam.__dict__, "origin": np.array([14.0, 14.0, 2.5])})  # 2 x 2 rays inside the box
    frame = render(scene, cam, RenderOptions(depth_cue=0.0))
    n = cam.kmax + 1
    assert n == 100001
    hit = frame.rgba[:2, :2]
    assert frame.work.totals()["samples"] == 4 * n and np.all(frame.rgba[2:, 2:] == 0)
    a1 = -np.expm1(1e-4 * np.log1p(-1 / 255))
    alpha = -np.expm1(n * np.log1p(-a1))
    bound = n * (np.spacing(np.float32(alpha)) / 2 + 13.5 * a1 * U)
    assert np.isfinite(frame.rgba).all()
    assert np.max(np.abs(hit[..., 3] - alpha)) <= bound
    shade = float(view_table(scene, cam)[scene.classified.normal_code[0, 0, 0]]) / 255
    assert np.max(np.abs(hit[..., :3] - shade * alpha)) <= bound + n * a1 * 4 * U


@pytest.mark.parametrize("value", [0, 255])
def test_opacity_exactly_0_and_1(value):
    shape = (16, 16, 16)
    scene = scene_from_classified(hand_classified(np.full(shape, value, np.uint8)))
    cam = axis_camera((0.3, 0.2, 1), shape)
    frame = render(scene, cam)
    ref = render_reference(scene, cam)
    assert np.isfinite(frame.rgba).all()
    if value == 0:
        assert not frame.rgba.any() and frame.work.totals()["samples"] == 0  # nothing to sample
    else:
        hit = ref[..., 3] > 0
        assert np.all(frame.rgba[..., 3][hit] == 1.0) and np.all(frame.rgba[..., 3][~hit] == 0)
        assert np.max(np.abs(frame.rgba - ref)) <= tolerance(cam)
        assert frame.work.totals()["samples"] == int(hit.sum())  # one sample, then early termination


@pytest.mark.parametrize(
    "data",
    [np.full(SHAPE, 100, np.uint8), np.full(SHAPE, -1e300), np.full(SHAPE, np.finfo(np.float32).max, np.float32)],
    ids=["u8", "f64", "f32"],
)
def test_constant_volumes(data):
    """No gradient anywhere: CT boundaries are transparent (with the warning), the image is
    empty and finite; an isovalue equal to the constant makes every voxel its peak opacity
    with the flat normal (classification only: a coloured scene would compile another kernel)."""
    from volren.classify import iso_tf
    from volren.shading import ZERO_NORMAL_CODE

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TransparentVolumeWarning)
        scene = prepare(Volume(data, name="constant"))
    cam = axis_camera((0.3, 0.2, 1))
    frame = render(scene, cam)
    assert not scene.classified.opacity.any() and not frame.rgba.any() and np.isfinite(frame.rgba).all()
    v = float(data.flat[0])
    cl = classify(data, iso_tf([v], [0.5], value_range=(v - abs(v) / 2 - 1, v + abs(v) / 2 + 1)))
    assert np.all(cl.opacity == 128) and np.all(cl.normal_code == ZERO_NORMAL_CODE)  # rint(0.5 * 255)


@pytest.mark.parametrize("shape", [(3, 3, 3), (3, 500, 7), (10, 10, 3)])
def test_too_thin_volumes_are_refused(shape):
    """A side of 3 voxels leaves 1 after classification's 1-voxel border: no trilinear
    cell.  prepare says so (it was a ValueError from inside the octree)."""
    with pytest.raises(VolumeError, match="at least 4 voxels"):
        prepare(Volume(np.zeros(shape, np.uint8), name="thin"))


@pytest.mark.parametrize("shape", [(4, 4, 4), (4, 500, 7), (200, 200, 200)])
def test_small_thin_and_large_volumes(shape):
    """From the smallest volume prepare accepts (a 2^3 working volume) through a thin slab
    to 200^3 (8 M voxels, the largest that prepares and renders in a few seconds here;
    512^3 is 17x more), against the reference on a small image."""
    x = np.indices(shape).astype(np.float32)
    c = (np.asarray(shape, np.float32) - 1)[:, None, None, None] / 2
    r = np.sqrt((((x - c) / np.maximum(c, 1)) ** 2).sum(0))
    data = np.clip(255 * (1.2 - r), 0, 255).astype(np.uint8)
    scene = prepare(Volume(data, name=f"ball {shape}"))
    cam = orthographic(scene.shape, 90, -36, size=24)
    dense = render(scene, cam, DENSE)
    ref = render_reference(scene, cam)
    assert in_range(dense.rgba, cam)
    assert np.max(np.abs(dense.rgba - ref)) <= tolerance(cam)
    assert np.array_equal(render(scene, cam).rgba[..., 3] > 0, ref[..., 3] > 0) or shape == (200, 200, 200)


DTYPES = [
    np.uint8,
    np.int8,
    np.uint16,
    np.int16,
    np.uint32,
    np.int32,
    np.uint64,
    np.int64,
    np.float16,
    np.float32,
    np.float64,
    np.bool_,
]


@pytest.mark.parametrize("dtype", DTYPES, ids=lambda d: np.dtype(d).name)
def test_values_at_the_limits_of_every_dtype(dtype):
    """A ball of the dtype's largest value in its smallest (float: -max ... max, the whole
    range): the default transfer function maps that onto 0 ... 255, so opacity, normals
    and the image equal the 8-bit ball's.  (16-bit data classified to nothing: its squared
    gradients overflowed int32; float64 beyond float32's range and float32 above ~1e19
    garbled normals; float64 spanning its whole range gave an infinite ramp.)"""
    base = prepare(Volume(_sphere(np.uint8), name="8-bit ball"))
    data = _sphere(np.uint8) > 0 if dtype is np.bool_ else _sphere(dtype)
    scene = prepare(Volume(data, name=f"{np.dtype(dtype).name} ball"))
    for k in ("opacity", "normal_code"):
        assert np.array_equal(getattr(scene.classified, k), getattr(base.classified, k)), k
    cam = axis_camera((0.3, 0.2, 1))
    frame = render(scene, cam)
    assert np.isfinite(frame.rgba).all() and frame.rgba[..., 3].max() > 0.5
    assert np.array_equal(frame.rgba, render(base, cam).rgba)


@pytest.mark.parametrize(
    "dtype, k",
    [
        (np.float32, 70),
        (np.float32, 120),
        (np.float32, -100),
        (np.float64, 200),
        (np.float64, 1000),
        (np.float64, -1050),
    ],
)
def test_scaled_float_data_classifies_like_the_original(dtype, k):
    """Data times 2^k (exact) with its transfer function times 2^k: the same opacities,
    normal codes and colour indices, far beyond float32's range (classify scales float data
    outside 2^-60 ... 2^62 by a power of two first)."""
    from volren.classify import _scaled_tf

    v = _sphere(np.float32, 0, 200) + np.random.default_rng(5).random(SHAPE, np.float32) * 50
    ref = classify(v, ct_tf_for(v))
    a = np.ldexp(v.astype(dtype), k)
    with np.errstate(over="ignore"):  # the squared threshold saturates at float64's max for 2^2000
        tf = _scaled_tf(ct_tf_for(v), k)
    got = classify(a, tf if abs(k) < 500 else ct_tf_for(a))
    for name in ("opacity", "normal_code", "colour_index"):
        assert np.array_equal(getattr(got, name), getattr(ref, name)), name
