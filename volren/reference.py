"""The yardstick: a float64 NumPy ray caster with none of the optimizations.

No octree, no early ray termination, no tile skipping: every ray that meets the volume
box takes every sample from its entry to its exit, at a fixed spacing that may be finer
than the renderer's (opacity corrected for the spacing, ``a' = 1 - (1 - a)^step``, so
that the result converges to the continuous emission-absorption integral as the step
shrinks).  It reads the same prepared scene (classification, normal codes, colour table)
and the same per-view shading table as the renderer, so a difference between the two
measures the kernels (resampling, compositing, skipping), not the preprocessing.

Sample positions, clamping and depth cue follow the same rules as the kernels: sample
``k`` at ``start + k * step * dir`` for integer ``k`` inside the box, coordinates clamped
to ``[0, n - 1]`` (the C reference's ``n - 1 - 1e-5 - 1/255`` in that mode), corner cell
``min(floor, n - 2)``.
"""

from __future__ import annotations

import numpy as np

from .camera import Camera
from .rays import ray_setup
from .rendering import view_table
from .scene import Scene


def _trilinear_fields(scene: Scene, table: np.ndarray):
    """Per-voxel float64 fields: opacity (0-1) and premultiplied shaded colour (0-255 scale)."""
    cl = scene.classified
    op = cl.opacity.astype(np.float64) / 255.0
    shade = np.asarray(table, np.float64)[cl.normal_code]
    col = np.asarray(cl.colour_lut, np.float64)[cl.colour_index]  # (mx, my, mz, 3)
    return op, (op * shade)[..., None] * col


def render_reference(
    scene: Scene, camera: Camera, *, step: float | None = None, depth_cue: float = 0.6, chunk: int = 4096
) -> np.ndarray:
    """Render ``camera``'s view of ``scene`` in float64; returns RGBA (h, w, 4) float64.

    ``step``: sample spacing (voxels), default the camera's.  Colour on the 0-1 scale,
    premultiplied, over black; alpha is the accumulated opacity.
    """
    if step is not None:
        camera = camera.with_step(step)
    step = camera.step
    op, pc = _trilinear_fields(scene, view_table(scene, camera))
    n = np.asarray(scene.shape)
    hi = n - 1.0 - scene.rules.clamp
    start, direc, k0, k1 = ray_setup(camera, np)
    out = np.zeros((camera.n_pixels, 4))
    rays = np.flatnonzero(k0 <= k1)
    unit = np.isclose(step, 1.0)
    for lo in range(0, len(rays), chunk):
        r = rays[lo : lo + chunk]
        o, d, ka, kb = start[r], direc[r], k0[r], k1[r]
        c = np.zeros((len(r), 3))
        a = np.zeros(len(r))
        for k in range(int(ka.min()), int(kb.max()) + 1):
            m = (ka <= k) & (k <= kb)
            if not m.any():
                continue
            p = np.clip(o[m] + (k * step) * d[m], 0.0, hi)
            i0 = np.minimum(np.floor(p).astype(np.int64), n - 2)
            f = p - i0
            a_s = np.zeros(m.sum())
            c_s = np.zeros((m.sum(), 3))
            for dz in (0, 1):
                for dy in (0, 1):
                    for dx in (0, 1):
                        w = (
                            np.where(dx, f[:, 0], 1 - f[:, 0])
                            * np.where(dy, f[:, 1], 1 - f[:, 1])
                            * np.where(dz, f[:, 2], 1 - f[:, 2])
                        )
                        ix, iy, iz = i0[:, 0] + dx, i0[:, 1] + dy, i0[:, 2] + dz
                        a_s += w * op[ix, iy, iz]
                        c_s += w[:, None] * pc[ix, iy, iz]
            c_s *= 1.0 - depth_cue * (k * step) / camera.depth  # depth cue
            if not unit:
                a_corr = 1.0 - (1.0 - np.clip(a_s, 0.0, 1.0)) ** step
                c_s *= np.where(a_s > 0, a_corr / np.where(a_s > 0, a_s, 1.0), 0.0)[:, None]
                a_s = a_corr
            t = 1.0 - a[m]
            c[m] += c_s * t[:, None]
            a[m] += a_s * t
        out[r, :3] = c / 255.0
        out[r, 3] = a
    return out.reshape(camera.height, camera.width, 4)


def render_mip_reference(scene: Scene, camera: Camera) -> np.ndarray:
    """Maximum-intensity projection in float64: per pixel, the largest trilinear value of
    the scene's ``values`` (0-255) over every sample of the ray inside the box, on the
    0-1 scale; returns grey RGBA (h, w, 4) float64, alpha 1 where the ray meets the box."""
    mx, my, mz = scene.shape
    vals = np.asarray(scene.arrays.values, np.float64).reshape(mz, my, mx).transpose(2, 1, 0)
    n = np.asarray(scene.shape)
    start, direc, k0, k1 = ray_setup(camera, np)
    best = np.full(camera.n_pixels, -np.inf)
    for k in range(int(k0.min(initial=0)), int(k1.max(initial=-1)) + 1):
        m = (k0 <= k) & (k <= k1)
        if not m.any():
            continue
        p = np.clip(start[m] + (k * camera.step) * direc[m], 0.0, n - 1.0)
        i0 = np.minimum(np.floor(p).astype(np.int64), n - 2)
        f = p - i0
        v = np.zeros(m.sum())
        for dz in (0, 1):
            for dy in (0, 1):
                for dx in (0, 1):
                    w = (
                        np.where(dx, f[:, 0], 1 - f[:, 0])
                        * np.where(dy, f[:, 1], 1 - f[:, 1])
                        * np.where(dz, f[:, 2], 1 - f[:, 2])
                    )
                    v += w * vals[i0[:, 0] + dx, i0[:, 1] + dy, i0[:, 2] + dz]
        best[m] = np.maximum(best[m], v)
    hit = np.isfinite(best)
    out = np.zeros((camera.n_pixels, 4))
    out[hit, :3] = best[hit, None] / 255.0
    out[hit, 3] = 1.0
    return out.reshape(camera.height, camera.width, 4)
