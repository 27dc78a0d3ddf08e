"""Cameras: where each pixel's ray starts, where it goes, and which samples it takes.

A :class:`Camera` is plain host data (NumPy float64).  Pixel ``(i, j)`` (column ``i``,
row ``j``, row 0 at the top of the saved image) has its ray start on the image plane at
``origin + i * u + j * v`` (volume coordinates, voxel units of the *working* volume, see
:mod:`volren.classify`).  An orthographic ray goes along ``w``; a perspective ray goes
from ``eye`` through that plane point.  Sample ``k`` (an integer, ``0 <= k <= kmax``) lies
at ``start + k * step * dir`` with ``dir`` of unit length, so sample positions are fixed
in image space and do not move when the ray is clipped to the volume box.

Rows of ``rotation`` are the image axes (x right, y down, z into the screen) expressed
in volume space: ``p_volume = p_image @ rotation + translation`` for the orthographic
cameras, which is the C reference's row-vector convention (docs/c-reference.md, "The view") and its 4 x 4
``matrix``.

Which settings recompile: the image size (``width``, ``height``) is static for the
kernels; everything else here is a traced value, so a rotation sequence compiles once.
The rays themselves (their set-up and their clip to the volume box) are :mod:`volren.rays`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .errors import CameraError, CameraTypeError, positive_int_env

# Below this extent (voxels) along an axis over the whole ray, the C reference treats the
# ray as parallel to that axis's slab (docs/c-reference.md, "Rays and samples").
PARALLEL_EPS = 1e-5

# Bounds on one frame's work, checked when a camera is made (before any kernel runs):
# samples per ray (kmax + 1; the kernels index samples in int32) and pixels per image.
# The environment variables lift them (up to the int32 range for samples).
MAX_SAMPLES_PER_RAY = 1 << 20
MAX_PIXELS = 1 << 26  # 8192 x 8192: about 1.6 GiB of image and counters
_INT32_MAX = (1 << 31) - 1


def _limit(env: str, default: int) -> int:
    return positive_int_env(env, default, CameraError)


def max_samples_per_ray() -> int:
    """The bound on samples per ray: :data:`MAX_SAMPLES_PER_RAY` or $VOLREN_MAX_SAMPLES_PER_RAY."""
    return min(_limit("VOLREN_MAX_SAMPLES_PER_RAY", MAX_SAMPLES_PER_RAY), _INT32_MAX)


def max_pixels() -> int:
    """The bound on pixels per image: :data:`MAX_PIXELS` or $VOLREN_MAX_PIXELS."""
    return _limit("VOLREN_MAX_PIXELS", MAX_PIXELS)


def _check_size(size, what: str = "image size") -> int:
    """An image side: an integer of at least 2 pixels."""
    if isinstance(size, (bool, np.bool_)) or not isinstance(size, (int, np.integer)):
        raise CameraTypeError(f"impossible camera: {what} must be an integer, got {size!r}")
    if size < 2:
        raise CameraError(f"impossible camera: {what} {size} (need at least 2 pixels a side)")
    return int(size)


def _check_number(x, what: str) -> float:
    """A finite real number (not a bool or a string)."""
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, float, np.integer, np.floating)):
        raise CameraTypeError(f"impossible camera: {what} must be a number, got {x!r}")
    if not math.isfinite(x):
        raise CameraError(f"impossible camera: {what} must be finite, got {x!r}")
    return float(x)


@dataclass(frozen=True)
class Camera:
    """One view of a working volume of shape ``volume_shape`` (voxels, x, y, z)."""

    width: int
    height: int
    origin: np.ndarray  # (3,) plane point of pixel (0, 0)
    u: np.ndarray  # (3,) plane offset per pixel column
    v: np.ndarray  # (3,) plane offset per pixel row
    w: np.ndarray  # (3,) unit view direction (orthographic rays; perspective optical axis)
    rotation: np.ndarray  # (3, 3) rows: image x, y, z axes in volume space
    matrix: np.ndarray  # (4, 4) row-vector image -> volume transform (orthographic)
    volume_shape: tuple[int, int, int]
    step: float = 1.0  # sample spacing along the ray (voxels)
    depth: float = 0.0  # ray length from the image plane (voxels); kmax = floor(depth / step)
    perspective: bool = False
    eye: np.ndarray | None = None  # (3,) centre of projection (perspective)

    def __post_init__(self):
        for name in ("width", "height"):
            n = getattr(self, name)
            if isinstance(n, (bool, np.bool_)) or not isinstance(n, (int, np.integer)):
                raise CameraTypeError(f"impossible camera: {name} must be an integer, got {n!r}")
        if self.width < 1 or self.height < 1:
            raise CameraError(f"impossible camera: image size {self.width} x {self.height}")
        limit = max_pixels()
        if self.width * self.height > limit:
            raise CameraError(
                f"impossible camera: an image of {self.width} x {self.height} pixels exceeds the "
                f"limit of {limit} pixels (set VOLREN_MAX_PIXELS to lift it)"
            )
        for name in ("step", "depth"):
            x = getattr(self, name)
            if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, float, np.integer, np.floating)):
                raise CameraTypeError(f"impossible camera: {name} must be a number, got {x!r}")
        if not (np.isfinite(self.step) and self.step > 0):
            raise CameraError(f"impossible camera: sample step {self.step!r} must be a positive number")
        if not (np.isfinite(self.depth) and self.depth > 0):
            raise CameraError(f"impossible camera: ray depth {self.depth!r} must be positive")
        samples = math.floor(self.depth / self.step + 1e-9) + 1  # a float quotient: never overflows
        limit = max_samples_per_ray()
        if samples > limit:
            raise CameraError(
                f"impossible camera: step {self.step:g} takes {samples:.4g} samples per ray "
                f"(ray depth {self.depth:g} voxels), above the limit of {limit}; use a larger "
                f"step (or set VOLREN_MAX_SAMPLES_PER_RAY to lift the limit, at most {_INT32_MAX})"
            )
        for name in ("origin", "u", "v", "w"):
            a = np.asarray(getattr(self, name), dtype=np.float64)
            if a.shape != (3,) or not np.all(np.isfinite(a)):
                raise CameraError(f"impossible camera: {name} = {a!r} is not a finite 3-vector")
        if abs(np.linalg.norm(self.w) - 1) > 1e-9:
            raise CameraError("impossible camera: view direction w must have unit length")
        if self.perspective and (self.eye is None or not np.all(np.isfinite(self.eye))):
            raise CameraError("impossible camera: a perspective camera needs a finite eye point")

    @property
    def kmax(self) -> int:
        """Largest sample index along a ray (samples are 0 ... kmax)."""
        return int(math.floor(self.depth / self.step + 1e-9))

    @property
    def n_pixels(self) -> int:
        return self.width * self.height

    def with_step(self, step: float) -> Camera:
        return replace(self, step=float(step))

    def params(self) -> dict:
        """The camera as a dict of arrays, the traced inputs of the kernels (no Python flags)."""
        eye = self.eye if self.perspective else np.zeros(3)
        return dict(
            origin=np.asarray(self.origin, np.float64),
            u=np.asarray(self.u, np.float64),
            v=np.asarray(self.v, np.float64),
            w=np.asarray(self.w, np.float64),
            eye=np.asarray(eye, np.float64),
            persp=np.float64(self.perspective),
            step=np.float64(self.step),
            kmax=np.int32(self.kmax),
        )


def rot_x(deg: float) -> np.ndarray:
    """Rotation about x in the row-vector convention: rows (1,0,0), (0,c,s), (0,-s,c)."""
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[1, 0, 0], [0, c, s], [0, -s, c]], dtype=np.float64)


def rot_y(deg: float) -> np.ndarray:
    """Rotation about y in the row-vector convention: rows (c,0,-s), (0,1,0), (s,0,c)."""
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, 0, -s], [0, 1, 0], [s, 0, c]], dtype=np.float64)


def _affine(rotation: np.ndarray, pre: np.ndarray, post: np.ndarray) -> np.ndarray:
    """4 x 4 row-vector matrix of p -> (p + pre) @ rotation + post."""
    m = np.eye(4)
    m[:3, :3] = rotation
    m[3, :3] = pre @ rotation + post
    return m


def reference_rotation(angle_x: float, angle_y: float) -> np.ndarray:
    """The C reference's rotation chain: about x by +30, about y by -angle_y, about x by -angle_x."""
    return rot_x(30.0) @ rot_y(-angle_y) @ rot_x(-angle_x)


def _diagonal(volume_shape) -> float:
    n = np.asarray(volume_shape, dtype=np.float64)
    return float(np.linalg.norm(n - 1))


def reference_side(volume_shape) -> int:
    """The C reference's image side, round(|n - 1|) + 1 for the working volume."""
    return int(math.floor(_diagonal(volume_shape) + 0.5)) + 1


def orthographic(
    volume_shape,
    angle_x: float = 90.0,
    angle_y: float = -36.0,
    *,
    size: int | None = None,
    rotation: np.ndarray | None = None,
    step: float = 1.0,
) -> Camera:
    """The paper's orthographic view, in the C reference's geometry (docs/c-reference.md, "The view").

    The image plane is a square of side ``round(D) + 1`` pixels at 1 voxel per pixel,
    D the working volume's diagonal, centred on the volume; rays run ``round(D)`` voxels
    deep.  ``size`` renders the same extent with ``size`` pixels a side (spacing
    ``round(D) / (size - 1)``).  ``rotation`` (3 x 3, rows = image axes in volume space)
    replaces the angle chain.
    """
    volume_shape = tuple(int(s) for s in volume_shape)
    if min(volume_shape) < 2:
        raise CameraError(f"impossible camera: volume shape {volume_shape} has a side below 2 voxels")
    if rotation is None:
        angle_x, angle_y = _check_number(angle_x, "angle_x"), _check_number(angle_y, "angle_y")
    if size is not None:
        size = _check_size(size)
    d = _diagonal(volume_shape)
    side = reference_side(volume_shape)
    rot = reference_rotation(angle_x, angle_y) if rotation is None else np.asarray(rotation, np.float64)
    if rot.shape != (3, 3) or not np.allclose(rot @ rot.T, np.eye(3), atol=1e-9):
        raise CameraError("impossible camera: rotation must be an orthonormal 3 x 3 matrix")
    half = np.asarray(volume_shape, np.float64) / 2 - 0.5  # (n - 1) / 2
    m = _affine(rot, np.full(3, -d / 2), half)
    n_pix = side if size is None else int(size)
    if n_pix < 2:
        raise CameraError(f"impossible camera: image size {n_pix} (need at least 2 pixels a side)")
    spacing = (side - 1) / (n_pix - 1)
    origin = m[3, :3]
    return Camera(
        width=n_pix,
        height=n_pix,
        origin=origin,
        u=rot[0] * spacing,
        v=rot[1] * spacing,
        w=rot[2].copy(),
        rotation=rot,
        matrix=m,
        volume_shape=volume_shape,
        step=float(step),
        depth=float(side - 1),
    )


def look_at(
    volume_shape,
    eye,
    target=None,
    up=(0.0, 0.0, 1.0),
    *,
    fov: float = 30.0,
    size: int = 256,
    perspective: bool = True,
    step: float = 1.0,
) -> Camera:
    """A camera at ``eye`` looking at ``target`` (default: the volume centre).

    Perspective: vertical field of view ``fov`` degrees.  Orthographic: the image spans the
    volume's diagonal.  Rays run from the image plane (through the target, perpendicular to
    the view direction for orthographic; at the eye for perspective) to past the far side of
    the volume.
    """
    volume_shape = tuple(int(s) for s in volume_shape)
    n = np.asarray(volume_shape, np.float64)
    centre = (n - 1) / 2
    eye = np.asarray(eye, np.float64)
    target = centre if target is None else np.asarray(target, np.float64)
    for name, a in (("eye", eye), ("target", target), ("up", np.asarray(up, np.float64))):
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            raise CameraError(f"impossible camera: {name} {a} is not a finite 3-vector")
    size = _check_size(size)
    fov = _check_number(fov, "field of view")
    fwd = target - eye
    if np.linalg.norm(fwd) < 1e-9:
        raise CameraError(f"impossible camera: eye {eye} coincides with the target {target}")
    fwd /= np.linalg.norm(fwd)
    up = np.asarray(up, np.float64)
    right = np.cross(fwd, up)
    if np.linalg.norm(right) < 1e-9:
        raise CameraError("impossible camera: the up vector is parallel to the view direction")
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    rot = np.stack([right, down, fwd])
    if not 0 < fov < 179:
        raise CameraError(f"impossible camera: field of view {fov} degrees")
    diag = _diagonal(volume_shape)
    if perspective:
        half = math.tan(math.radians(fov) / 2)  # plane at distance 1 from the eye
        spacing = 2 * half / (size - 1)
        origin = eye + fwd - right * half - down * half
        depth = np.linalg.norm(target - eye) + diag
        m = _affine(rot, np.zeros(3), eye)
        return Camera(
            width=size,
            height=size,
            origin=origin,
            u=right * spacing,
            v=down * spacing,
            w=fwd,
            rotation=rot,
            matrix=m,
            volume_shape=volume_shape,
            step=float(step),
            depth=float(depth),
            perspective=True,
            eye=eye,
        )
    spacing = diag / (size - 1)
    plane_centre = target - fwd * (diag / 2)
    origin = plane_centre - (right + down) * (diag / 2)
    m = _affine(rot * np.array([[spacing], [spacing], [1.0]]), np.zeros(3), origin)
    return Camera(
        width=size,
        height=size,
        origin=origin,
        u=right * spacing,
        v=down * spacing,
        w=fwd,
        rotation=rot,
        matrix=m,
        volume_shape=volume_shape,
        step=float(step),
        depth=float(diag),
    )


def reference_sequence(
    volume_shape, frames: int, angle_x: float = 90.0, angle_y: float = -36.0, delta: float = 3.0, **kw
) -> list[Camera]:
    """The C reference's default run: 3 sequences of ``frames`` frames each.

    Within a sequence the first frame keeps the angles and each later one adds ``delta``
    degrees, about x in the first sequence and about y in the second; the third changes
    nothing (the reference's z rotation is disabled).  :func:`iter_reference_sequence`
    makes the same cameras one at a time.
    """
    return list(iter_reference_sequence(volume_shape, frames, angle_x, angle_y, delta, **kw))


def reference_angles(frames: int, angle_x: float = 90.0, angle_y: float = -36.0, delta: float = 3.0):
    """The ``(angle_x, angle_y)`` of each frame of :func:`reference_sequence`, lazily."""
    if isinstance(frames, bool) or not isinstance(frames, (int, np.integer)) or frames < 1:
        raise CameraError(f"frames must be an integer >= 1, got {frames!r}")
    for seq in range(3):
        for f in range(frames):
            yield (angle_x + (delta * f if seq == 0 else 0.0), angle_y + (delta * f if seq == 1 else 0.0))


def iter_reference_sequence(
    volume_shape, frames: int, angle_x: float = 90.0, angle_y: float = -36.0, delta: float = 3.0, **kw
):
    """The cameras of :func:`reference_sequence`, made one at a time (a long sequence
    starts at once and holds one camera).  The first camera is checked at the call."""
    angles = reference_angles(frames, angle_x, angle_y, delta)
    first = orthographic(volume_shape, *next(angles), **kw)

    def cameras():
        yield first
        for ax, ay in angles:
            yield orthographic(volume_shape, ax, ay, **kw)

    return cameras()


def rotation_sequence(
    volume_shape, frames: int, angle_x: float = 90.0, angle_y: float = -36.0, delta: float = 3.0, axis: str = "y", **kw
) -> list[Camera]:
    """``frames`` orthographic views turning by ``delta`` degrees a frame about x or y."""
    if frames < 1:
        raise CameraError(f"frames must be >= 1, got {frames}")
    if axis not in ("x", "y"):
        raise CameraError(f"rotation axis must be 'x' or 'y', got {axis!r}")
    return [
        orthographic(
            volume_shape,
            angle_x + (delta * f if axis == "x" else 0.0),
            angle_y + (delta * f if axis == "y" else 0.0),
            **kw,
        )
        for f in range(frames)
    ]
