"""The host replay of the kernel's march, in NumPy: which cells and samples each ray reaches.

:func:`replay` marches the rays of a frame as the kernel does (its float32 arithmetic as
XLA's CPU backend compiles it: ``a * b + c`` contracted into one fused multiply-add, the
same clamp, corner cell, empty-cube leaps with ``LEAP_EPS`` and per-tile sample range of
the projected occupied blocks), and returns per ray the events of its march and its sample,
visit and leap counts, which must equal the kernel's counters.  :mod:`volren.access_trace`
turns the events into the C program's memory reads.
"""

from __future__ import annotations

import numpy as np

from .kernels import LEAP_EPS

CORNERS = tuple((dz, dy, dx) for dz in (0, 1) for dy in (0, 1) for dx in (0, 1))  # the kernel's order


# -- float32 arithmetic as XLA's CPU backend compiles it -----------------------------------
def _fma(a, b, c):
    """float32 ``a * b + c`` with one rounding (XLA contracts it into a fused multiply-add).

    The product of two float32 is exact in float64, so only the sum rounds twice (to
    float64, then float32); that differs from one rounding only on exact float32 ties
    of the float64 sum, which a test of the kernel's counters would show.
    """
    return (np.asarray(a, np.float64) * np.asarray(b, np.float64) + np.asarray(c, np.float64)).astype(np.float32)


def _dot3(rel, u):
    """``rel @ u`` over the last axis (3) as XLA computes it: a chain of fused multiply-adds."""
    return _fma(rel[..., 2], u[2], _fma(rel[..., 1], u[1], rel[..., 0] * u[0]))


def _ray_setup(scene, cam, options, tile: int):
    """Per pixel (scan-line order): start (P, 3), direction (P, 3) float32, the traced
    sample range k0, k1 int32 after block clipping, and ``candidate`` (rays the kernel
    traces).  The kernel's ray set-up (:func:`volren.camera.pixel_rays`) and
    ``_project_blocks`` in NumPy float32."""
    from .camera import box_samples, clip_to_box
    from .scene import BLOCK_LEVEL

    f32 = np.float32
    p = {k: np.asarray(v, f32) for k, v in cam.params().items() if k != "kmax"}
    kmax = np.int32(cam.kmax)
    w, h = cam.width, cam.height
    npix = w * h
    j, i = np.divmod(np.arange(npix, dtype=np.int32), w)
    fi, fj = i.astype(f32), j.astype(f32)
    start = np.stack([_fma(fj, p["v"][a], _fma(fi, p["u"][a], p["origin"][a])) for a in range(3)], axis=1)
    if cam.perspective:
        toward = start - p["eye"]
        norm = np.sqrt(_fma(toward[:, 2], toward[:, 2], _fma(toward[:, 1], toward[:, 1],
                                                             toward[:, 0] * toward[:, 0])))[:, None]
        d = (toward / np.where(norm > 0, norm, f32(1))).astype(f32)
    else:
        d = np.broadcast_to(p["w"], start.shape).astype(f32)
    step = p["step"]
    k0, k1 = clip_to_box(start, d, step, kmax, scene.shape, np)
    if scene.rules.host_clip:  # the kernel's default mode: the box decided in float64
        k0, k1 = box_samples(cam)
    hit = k0 <= k1
    tiles_x, tiles_y = -(-w // tile), -(-h // tile)
    pix_tile = (j // tile) * tiles_x + i // tile
    use_blocks = bool(options.skip_tiles) and not cam.perspective
    if use_blocks:
        kmin_t, kmax_t, overflow = _project_blocks(scene, p, tile, tiles_x, tiles_y, BLOCK_LEVEL, cam)
        use_blocks = not overflow
    if use_blocks:
        sees = kmin_t <= kmax_t
        lo = np.where(sees, kmin_t, 0)[pix_tile]
        hi = np.where(sees, kmax_t, 0)[pix_tile]
        k0 = np.maximum(k0, np.ceil(lo - f32(LEAP_EPS)).astype(np.int32))
        k1 = np.minimum(k1, np.floor(hi + f32(LEAP_EPS)).astype(np.int32))
        candidate = hit & sees[pix_tile] & (k0 <= k1)
    else:
        candidate = hit & (k0 <= k1)
    return start, d, k0.astype(np.int32), k1.astype(np.int32), candidate


def _project_blocks(scene, p, tile, tiles_x, tiles_y, block_level, cam):
    """Per tile the sample range that can meet an occupied block (the kernel's projection)."""
    f32 = np.float32
    tree = scene.octree
    level = min(block_level, tree.top)
    bs = 1 << level
    blocks = np.argwhere(tree.levels[level]).astype(np.int32) << level
    if len(blocks) == 0:
        return np.full(tiles_x * tiles_y, np.inf, f32), np.full(tiles_x * tiles_y, -np.inf, f32), False
    spacing = float(np.linalg.norm(cam.u))
    footprint = int(np.ceil(bs * np.sqrt(3.0) / max(spacing, 1e-6) / tile)) + 1
    hi = np.asarray([s - 1 for s in scene.shape], f32)
    cs = np.asarray(CORNERS, f32)[:, ::-1] * f32(bs)
    corners = np.minimum(blocks.astype(f32)[:, None, :] + cs[None], hi)
    rel = (corners - p["origin"]).astype(f32)
    u, v, w = p["u"], p["v"], p["w"]
    ci = _dot3(rel, u) / _dot3(u[None], u)[0]
    cj = _dot3(rel, v) / _dot3(v[None], v)[0]
    ck = _dot3(rel, w) / p["step"]
    t = f32(tile)
    tx0 = np.floor(np.ceil(ci.min(1) - f32(1e-3)) / t).astype(np.int32)
    tx1 = np.floor(np.floor(ci.max(1) + f32(1e-3)) / t).astype(np.int32)
    ty0 = np.floor(np.ceil(cj.min(1) - f32(1e-3)) / t).astype(np.int32)
    ty1 = np.floor(np.floor(cj.max(1) + f32(1e-3)) / t).astype(np.int32)
    kmin, kmax = ck.min(1), ck.max(1)
    overflow = bool(np.any((ty1 - ty0 >= footprint) | (tx1 - tx0 >= footprint)))
    a = np.arange(footprint, dtype=np.int32)
    yy = ty0[:, None, None] + a[None, :, None]
    xx = tx0[:, None, None] + a[None, None, :]
    ok = (yy <= ty1[:, None, None]) & (xx <= tx1[:, None, None]) & (yy >= 0) & (xx >= 0) \
        & (yy < tiles_y) & (xx < tiles_x)
    idx = np.broadcast_to(yy * tiles_x + xx, ok.shape)[ok]
    nb = np.broadcast_to(np.arange(len(blocks))[:, None, None], ok.shape)[ok]
    lo = np.full(tiles_x * tiles_y, np.inf, f32)
    hik = np.full(tiles_x * tiles_y, -np.inf, f32)
    np.minimum.at(lo, idx, kmin[nb])
    np.maximum.at(hik, idx, kmax[nb])
    return lo, hik, overflow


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
    start, d, k0, k1, cand = _ray_setup(scene, cam, options, tile)
    if early is None:
        flag, limit = np.zeros(R, bool), np.zeros(R, np.int64)
    else:
        flag, limit = np.asarray(early[0], bool), np.asarray(early[1], np.int64)
    f32 = np.float32
    mx, my, mz = scene.shape
    n = np.array([mx, my, mz])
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
        kf = k.astype(f32)
        ks = kf * step
        pos = [_fma(ks, dd[:, ax], o[:, ax]) for ax in range(3)]
        i0 = [np.minimum(np.floor(np.clip(pos[ax], f32(0), clamp[ax])).astype(np.int64), n[ax] - 2)
              for ax in range(3)]
        if use_octree:
            lvl = empty[(i0[2] * cy + i0[1]) * cx + i0[0]].astype(np.int64)
        else:
            lvl = np.full(len(idx), -1, np.int64)
        ev_ray.append(live[idx].astype(np.int32))
        ev_cell.append(np.stack(i0, axis=1).astype(np.int32))
        ev_lvl.append(lvl.astype(np.int8))
        ev_k.append(k.astype(np.int32))
        if use_octree:
            nv[idx] += np.where(lvl >= 0, top - lvl + 1, top + 1)
        leap = lvl >= 0
        nk[idx] += leap
        ns[idx] += ~leap
        # the leap: first sample index past the empty cube of level lvl holding the cell
        lv = np.maximum(lvl, 0)
        size = (1 << lv).astype(f32)
        t_exit = np.full(len(idx), np.inf, f32)
        for ax in range(3):
            dax = dd[:, ax]
            lo = ((i0[ax] >> lv) << lv).astype(f32)
            bound = np.where(dax > 0, lo + size, lo)
            tiny = np.abs(dax) < f32(1e-12)
            t = np.where(tiny, f32(np.inf), (bound - pos[ax]) / np.where(tiny, f32(1), dax))
            t_exit = np.minimum(t_exit, t)
        k_exit = kf + t_exit / step
        with np.errstate(invalid="ignore"):
            jump = np.ceil(k_exit - f32(LEAP_EPS))
        jump = np.where(np.isfinite(jump), jump, 2.0**31 - 1).astype(np.int64)
        knew = np.where(leap, np.maximum(k + 1, jump), k + 1)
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
    return dict(pixels=pixels, ray=ray[order], cell=cat(ev_cell, (0, 3)), level=cat(ev_lvl, (0,)).astype(np.int8),
                k=cat(ev_k, (0,)),
                samples=out_ns, cells_visited=out_nv, cells_skipped=out_nk, top=top, octree=use_octree)
