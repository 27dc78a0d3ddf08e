"""The host replay of the kernel's march, in NumPy: which cells and samples each ray reaches.

:func:`replay` marches the rays of a frame as the kernel does (its float32 arithmetic as
XLA's CPU backend compiles it: ``a * b + c`` contracted into one fused multiply-add, the
same clamp, corner cell, empty-cube leaps with ``LEAP_EPS`` and per-tile sample range of
the projected occupied blocks), and returns per ray the events of its march and its sample,
visit and leap counts, which must equal the kernel's counters.  :mod:`volren.access_trace`
turns the events into the C program's memory reads.

The geometry is the kernel's own code run over NumPy (``xp=np``), not a copy of it: the
ray set-up (:func:`volren.rays.pixel_rays`, :func:`volren.kernels.march.clip_to_tiles`,
:func:`~volren.kernels.march.tile_frustum`), the block projection
(:func:`volren.kernels.blocks.project_blocks`), the sample positions, corner cells and
leaps (:func:`~volren.kernels.march.sample_positions`,
:func:`volren.kernels.sampling.corner_cell`, :func:`~volren.kernels.march.leap_to`), with
XLA:CPU's roundings where NumPy's differ (:mod:`volren.kernels.exact`: the fused
multiply-adds, the dot products, the saturating int32 conversion).  What is the replay's
own: the loop over the rays (a ray at a time per step, no pool) and the events it records.
"""

from __future__ import annotations

import numpy as np

from .kernels.blocks import DUMMY_LIMIT, block_footprint, project_blocks
from .kernels.exact import madd
from .kernels.march import clip_to_tiles, descents, leap_to, sample_positions, tile_frustum
from .kernels.sampling import corner_cell
from .rays import pixel_rays


def kernel_rays(scene, cam, options, tile: int):
    """Per pixel (scan-line order): start (P, 3), direction (P, 3) float32, the traced
    sample range k0, k1 int32 after block clipping, and ``candidate`` (rays the kernel
    traces).  The kernel's own ray set-up and block projection, in NumPy float32
    (:func:`volren.rays.pixel_rays` with XLA:CPU's fused multiply-adds,
    :func:`volren.kernels.blocks.project_blocks`, :func:`volren.kernels.march.clip_to_tiles`)."""
    from .rays import box_samples

    f32 = np.float32
    p = cam.params()
    w, h = cam.width, cam.height
    npix = w * h
    pixel = np.arange(npix, dtype=np.int32)
    j, i = np.divmod(pixel, w)
    start, d, k0, k1 = pixel_rays(p, i, j, scene.shape, np, f32, madd)
    if scene.rules.host_clip:  # the kernel's default mode: the box decided in float64
        k0, k1 = box_samples(cam)
    tiles_x, tiles_y = -(-w // tile), -(-h // tile)
    n_tiles = tiles_x * tiles_y
    if options.skip_tiles and not cam.perspective:  # (the kernel ignores the projection otherwise)
        blocks = np.asarray(scene.arrays.blocks)
        footprint = block_footprint(scene.block_size, max(float(np.linalg.norm(cam.u)), 1e-6), tile)
        p32 = {k: np.asarray(v, f32) for k, v in p.items()}
        kmin, kmax, overflow = project_blocks(
            blocks[blocks[:, 0] > DUMMY_LIMIT], scene.block_size, p32, scene.shape, w, h, tile, footprint, np
        )
    else:
        kmin, kmax, overflow = np.zeros(n_tiles, f32), np.zeros(n_tiles, f32), np.asarray(False)
    fr = tile_frustum(kmin, kmax, overflow, options.skip_tiles, p["persp"], np)
    # (tiles that see no block: no ray of theirs is traced; 0, as NumPy warns on casting inf)
    kmin, kmax = np.where(fr.sees, fr.kmin, 0), np.where(fr.sees, fr.kmax, 0)
    k0, k1, hit, pix_tile = clip_to_tiles(k0, k1, pixel < npix, i, j, kmin, kmax, fr.use_blocks, w, tile, n_tiles, np)
    candidate = hit & fr.sees[pix_tile] & (k0 <= k1)
    return start, d, k0.astype(np.int32), k1.astype(np.int32), candidate


def tile_order(width: int, height: int, tile: int) -> np.ndarray:
    """All pixels ``y * width + x`` in tile order (tiles in scan-line order, rows within)."""
    j, i = np.divmod(np.arange(width * height), width)
    tiles_x = -(-width // tile)
    key = ((j // tile) * tiles_x + i // tile) * (tile * tile) + (j % tile) * tile + (i % tile)
    return np.argsort(key, kind="stable").astype(np.int32)


# -- the march -------------------------------------------------------------------------------
def replay(scene, camera, options=None, pixels=None, early=None):
    """March the rays of ``pixels`` as the kernel does; returns the events of each ray.

    ``pixels`` int (R,) flat pixel indices (default: all, in tile order); ``early`` bool
    (R,) the kernel's ``stopped early`` counter per ray (a ray with it stops after the
    sample count given in ``early_samples``; pass ``(flags, samples)``).  Returns a dict:
    per event (one per position a ray reached, in march order within each ray) ``ray``
    int32, ``cell`` int32 (E, 3) the corner cell (x, y, z), ``level`` int8 (the empty
    cube's level, -1 occupied: a sample), ``k`` int32 (the sample index of the position),
    and per ray ``samples``, ``cells_visited``, ``cells_skipped`` int32 (R,).
    """
    from .rendering import RenderOptions

    options = options or RenderOptions()
    cam = options.camera_for(camera)
    tile = int(options.tile)
    if pixels is None:
        pixels = tile_order(cam.width, cam.height, tile)
    pixels = np.asarray(pixels, np.int64)
    R = len(pixels)
    start, d, k0, k1, cand = kernel_rays(scene, cam, options, tile)
    if early is None:
        flag, limit = np.zeros(R, bool), np.zeros(R, np.int64)
    else:
        flag, limit = np.asarray(early[0], bool), np.asarray(early[1], np.int64)
    f32 = np.float32
    mx, my, _ = scene.shape
    cx, cy = mx - 1, my - 1
    clamp = scene.rules.limit(scene.shape)
    top = scene.octree.top
    use_octree = bool(options.octree)
    empty = np.ascontiguousarray(np.asarray(scene.octree.empty_level).transpose(2, 1, 0)).reshape(-1)
    step = f32(cam.step)

    live = np.flatnonzero(cand[pixels])  # rays (indices into pixels) the kernel traces
    pix = pixels[live]
    o = start[pix]
    dd = d[pix]
    k = k0[pix].astype(np.int64)
    kend = k1[pix].astype(np.int64)
    fl, lim = flag[live], limit[live]
    ns = np.zeros(len(live), np.int64)
    nv = np.zeros(len(live), np.int64)
    nk = np.zeros(len(live), np.int64)
    ev_ray, ev_cell, ev_lvl, ev_k = [], [], [], []
    idx = np.arange(len(live))
    while len(idx):
        d_axes = [dd[:, ax] for ax in range(3)]
        kf, pos = sample_positions(k, [o[:, ax] for ax in range(3)], d_axes, step, madd)
        _, i0, _ = corner_cell(pos, clamp, scene.shape, np)
        if use_octree:
            lvl = empty[(i0[2] * cy + i0[1]) * cx + i0[0]].astype(np.int64)
        else:
            lvl = np.full(len(idx), -1, np.int64)
        ev_ray.append(live[idx].astype(np.int32))
        ev_cell.append(np.stack(i0, axis=1).astype(np.int32))
        ev_lvl.append(lvl.astype(np.int8))
        ev_k.append(k.astype(np.int32))
        if use_octree:
            nv[idx] += descents(lvl, top, np)
        leap = lvl >= 0
        nk[idx] += leap
        ns[idx] += ~leap
        # the leap: first sample index past the empty cube of level lvl holding the cell
        knew = np.where(leap, leap_to(k, kf, pos, i0, lvl, d_axes, step, np), k + 1)
        done = (knew > kend) | (~leap & fl & (ns[idx] >= lim))
        keep = ~done
        idx, o, dd, k, kend, fl, lim = idx[keep], o[keep], dd[keep], knew[keep], kend[keep], fl[keep], lim[keep]
    out_ns = np.zeros(R, np.int32)
    out_nv = np.zeros(R, np.int32)
    out_nk = np.zeros(R, np.int32)
    out_ns[live], out_nv[live], out_nk[live] = ns, nv, nk
    ray = np.concatenate(ev_ray) if ev_ray else np.zeros(0, np.int32)
    order = np.argsort(ray, kind="stable")  # per ray, in march (iteration) order
    cat = lambda a, shape: np.concatenate(a)[order] if a else np.zeros(shape, np.int32)  # noqa: E731
    return dict(
        pixels=pixels,
        ray=ray[order],
        cell=cat(ev_cell, (0, 3)),
        level=cat(ev_lvl, (0,)).astype(np.int8),
        k=cat(ev_k, (0,)),
        samples=out_ns,
        cells_visited=out_nv,
        cells_skipped=out_nk,
        top=top,
        octree=use_octree,
    )
