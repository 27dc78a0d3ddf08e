"""JIT-compiled ray-marching kernels: octree leaps, trilinear resampling, compositing.

One call renders one frame (:func:`render_frame`, or :func:`render_adaptive_frame` for
adaptive sampling, all refinement levels in the same call).  The rays of the frame's tiles
(those not skipped before the kernel) form a queue in tile order; a pool of ``slots`` rays
marches in one ``lax.while_loop``.  Each iteration every live slot first takes up to
``pre_leaps`` leap-only sub-steps (one octree look-up each), then one step, which is either

* a **leap**: the sample's level-0 octree cell lies in an empty octree cube (one lookup
  in :attr:`volren.octree.Octree.empty_level` gives the largest such cube, the result of
  the paper's descent from the root); the ray jumps to its first sample past that cube, or
* a **sample**: 8 packed voxels are gathered, opacity and shade trilinearly interpolated
  and composited front to back; the ray stops once its opacity passes the cutoff.

A slot whose ray has finished writes the ray's colour and counters and takes the next
ray of the queue in the same iteration, so the pool stays full until the queue drains
(no padding to the slowest ray of a batch); once the queue is empty and few slots are
live, they move into a pool ``TAIL_SHRINK`` times smaller for the longest rays' tail.  The
next sample of every slot is located at the end of an iteration and carried in the loop
state, so the gathers read materialised arrays.  Every ray is computed by the same
element-wise operations whatever slot or iteration it lands in, so the image does not
depend on tile order, tile size or pool size.

Static (recompiles): image width and height, tile size, pool size (``slots``), the volume
shape, octree depth, whether colour is gathered, the projected block size and footprint,
``pre_leaps`` and (adaptive) ``wmax``.  Traced (no recompilation): the camera,
shading table, colour table, cutoff, clamp, depth cue, the octree switch, the tile order
the tile mask, the pixel mask and the adaptive threshold and comparison.

Packed voxel layout (uint32, x fastest, index ``(z * my + y) * mx + x``): bits 0-7
opacity (0-255), bits 8-20 the 13-bit normal code, bits 21-28 the colour index.
"""

from __future__ import annotations

from functools import partial
from functools import reduce as functools_reduce

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.sharding import Mesh, PartitionSpec as P

from .camera import pixel_rays

# A leap lands on ceil(exit - LEAP_EPS): a sample this close before the cube's exit face
# is visited once more rather than risk skipping one just past it (float32 positions of
# a few hundred voxels carry ~1e-4 of error).
LEAP_EPS = 2e-3
# Once the queue is empty and at most 1/TAIL_SHRINK of the pool is live, the live rays
# move to a pool that much smaller.
TAIL_SHRINK = 8


def tile_pixels(width: int, height: int, tile: int) -> np.ndarray:
    """(tiles, tile*tile) int32 pixel indices of each tile in scan-line order.

    Pixels of edge tiles that fall outside the image hold ``width * height``.
    """
    ty, tx = -(-height // tile), -(-width // tile)
    r = np.arange(tile)
    rows = (np.arange(ty)[:, None, None, None] * tile + r[None, None, :, None])  # ty,1,t,1
    cols = (np.arange(tx)[None, :, None, None] * tile + r[None, None, None, :])  # 1,tx,1,t
    rows, cols = np.broadcast_arrays(rows, cols)
    pix = np.where((rows < height) & (cols < width), rows * width + cols, width * height)
    return pix.reshape(ty * tx, tile * tile).astype(np.int32)


# Trilinear corners (dz, dy, dx), in the order of _corner_offsets and _weights.
CORNERS = tuple((dz, dy, dx) for dz in (0, 1) for dy in (0, 1) for dx in (0, 1))


def _corner_offsets(mx: int, my: int) -> np.ndarray:
    return np.array([dz * mx * my + dy * mx + dx for dz, dy, dx in CORNERS], np.int32)


def corner_weights(fr):
    """Trilinear weights of the 8 corners, in CORNERS order, for fractions (fx, fy, fz)."""
    wx = (1.0 - fr[0], fr[0])
    wy = (1.0 - fr[1], fr[1])
    wz = (1.0 - fr[2], fr[2])
    return [wz[dz] * wy[dy] * wx[dx] for dz, dy, dx in CORNERS]


def corner_cell(points, clamp_hi, vol_shape):
    """Clamp sample points (per-axis arrays) and find their corner cell and fractions.

    Coordinates are clamped to ``[0, clamp_hi]``; the corner cell is ``min(floor, n - 2)``
    so a point on a far face interpolates exactly (fraction 1).  Returns the clamped
    points, the cell (per-axis int32) and the fractions.
    """
    pc = [jnp.clip(points[ax], 0.0, clamp_hi[ax]) for ax in range(3)]
    i0 = [jnp.minimum(jnp.floor(pc[ax]).astype(jnp.int32), vol_shape[ax] - 2) for ax in range(3)]
    fr = [pc[ax] - i0[ax].astype(pc[ax].dtype) for ax in range(3)]
    return pc, i0, fr


def trilinear(values, shape, points):
    """Trilinear interpolation of a flat (x fastest) float field at points (B, 3).

    The same clamp, corner and weight rules as the kernels (:func:`corner_cell`,
    :func:`corner_weights`), with the clamp at the box ``[0, n-1]``.
    """
    mx, my, mz = shape
    pts = [points[:, ax] for ax in range(3)]
    _, i0, fr = corner_cell(pts, [mx - 1.0, my - 1.0, mz - 1.0], shape)
    base = (i0[2] * my + i0[1]) * mx + i0[0]
    out = 0.0
    for w, off in zip(corner_weights(fr), _corner_offsets(mx, my)):
        out = out + w * values[base + int(off)]
    return out


def block_footprint(block_size: int, pixel_spacing: float, tile: int) -> int:
    """Tiles a side that the projection of one occupied block can touch (static)."""
    extent = block_size * np.sqrt(3.0) / pixel_spacing  # widest projection, pixels
    return int(np.ceil(extent / tile)) + 1


def _project_blocks(blocks, block_size, cam, vol_shape, width, height, tile, footprint):
    """Per tile, the sample range ``[kmin, kmax]`` that can meet an occupied block.

    Orthographic views only (the caller ignores the result for perspective ones).  Each
    occupied block (its box ``[lo, lo + block_size]`` clipped to the volume) is projected
    through its 8 corners; the tiles its pixel bounding box touches take the min / max of
    the corners' sample depths.  Tiles no block touches get ``kmin = +inf``.
    """
    f32 = jnp.float32
    ty, tx = -(-height // tile), -(-width // tile)
    hi = jnp.asarray([s - 1 for s in vol_shape], f32)
    cs = jnp.asarray(CORNERS, f32)[:, ::-1] * block_size  # (8, 3) as (dx, dy, dz)
    corners = jnp.minimum(blocks.astype(f32)[:, None, :] + cs[None], hi)  # (nb, 8, 3)
    origin, u, v, w = (jnp.asarray(cam[k], f32) for k in ("origin", "u", "v", "w"))
    rel = corners - origin
    ci = rel @ u / jnp.dot(u, u)
    cj = rel @ v / jnp.dot(v, v)
    ck = rel @ w / jnp.asarray(cam["step"], f32)
    tx0 = jnp.floor(jnp.ceil(jnp.min(ci, 1) - 1e-3) / tile).astype(jnp.int32)
    tx1 = jnp.floor(jnp.floor(jnp.max(ci, 1) + 1e-3) / tile).astype(jnp.int32)
    ty0 = jnp.floor(jnp.ceil(jnp.min(cj, 1) - 1e-3) / tile).astype(jnp.int32)
    ty1 = jnp.floor(jnp.floor(jnp.max(cj, 1) + 1e-3) / tile).astype(jnp.int32)
    kmin, kmax = jnp.min(ck, 1), jnp.max(ck, 1)
    a = jnp.arange(footprint, dtype=jnp.int32)
    yy = ty0[:, None, None] + a[None, :, None]
    xx = tx0[:, None, None] + a[None, None, :]
    ok = (yy <= ty1[:, None, None]) & (xx <= tx1[:, None, None]) & (yy >= 0) & (xx >= 0) \
        & (yy < ty) & (xx < tx)
    idx = jnp.where(ok, yy * tx + xx, ty * tx).reshape(-1)
    shape = (blocks.shape[0], footprint, footprint)
    lo = jnp.full(ty * tx, jnp.inf, f32).at[idx].min(
        jnp.broadcast_to(kmin[:, None, None], shape).reshape(-1), mode="drop")
    hi_k = jnp.full(ty * tx, -jnp.inf, f32).at[idx].max(
        jnp.broadcast_to(kmax[:, None, None], shape).reshape(-1), mode="drop")
    # a block wider than the static footprint would be cut off: report it, trace all
    overflow = jnp.any((ty1 - ty0 >= footprint) | (tx1 - tx0 >= footprint))
    return lo, hi_k, overflow


def _tracer(packed, empty_level, colour_lut, blocks, cam, table, opts, tile_order, tile_mask, *,
            width, height, tile, vol_shape, top, coloured, block_size, footprint, pre_leaps):
    """The frame's per-pixel set-up, and ``run(pixel_mask, out, slots)`` that traces rays.

    Traced inside the jitted entry points.  ``run`` queues the wanted rays of
    ``pixel_mask`` (bool (npix,)) in tile order, marches them in a pool of ``slots`` and
    writes each finished ray's row into ``out`` (float32 (npix, 8): c_ray (0-255 scale) x 3,
    opacity, samples, cells visited, cells skipped, stopped early); it returns
    ``(out, iterations)``.
    """
    mx, my, mz = vol_shape
    cx, cy = mx - 1, my - 1
    npix = width * height
    f32 = jnp.float32
    n_chan = 3 if coloured else 1

    # -- ray setup for every pixel, and the queue of rays worth tracing -------------------
    j, i = jnp.divmod(jnp.arange(npix, dtype=jnp.int32), width)
    start, direc, k0, k1 = pixel_rays(cam, i, j, vol_shape, jnp, f32)
    # per-axis rows (structure of arrays) for the refill's gathers
    start, direc = [start[:, ax] for ax in range(3)], [direc[:, ax] for ax in range(3)]
    hit = k0 <= k1
    tiles_x = -(-width // tile)
    pix_tile = (j // tile) * tiles_x + i // tile
    # tiles that see no occupied block are not traced; the others start and end their
    # rays at the first and last sample that can meet one (orthographic views)
    kmin_t, kmax_t, overflow = _project_blocks(blocks, block_size, cam, vol_shape, width, height,
                                               tile, footprint)
    use_blocks = jnp.asarray(opts["skip_tiles"], bool) & (jnp.asarray(cam["persp"]) == 0) & ~overflow
    sees = jnp.where(use_blocks, kmin_t <= kmax_t, True)
    k0 = jnp.where(use_blocks, jnp.maximum(k0, jnp.ceil(kmin_t[pix_tile] - LEAP_EPS).astype(jnp.int32)), k0)
    k1 = jnp.where(use_blocks, jnp.minimum(k1, jnp.floor(kmax_t[pix_tile] + LEAP_EPS).astype(jnp.int32)), k1)
    candidate = hit & sees[pix_tile] & (k0 <= k1)  # rays worth tracing, in any tile
    wanted = candidate & tile_mask[pix_tile]
    step = jnp.asarray(cam["step"], f32)
    cutoff = jnp.asarray(opts["cutoff"], f32)
    use_octree = jnp.asarray(opts["octree"], bool)
    clamp_hi = jnp.asarray(opts["clamp"], f32)
    cue_k = jnp.asarray(opts["cue"], f32) * step / jnp.asarray(opts["cue_depth"], f32)
    colour_lut = colour_lut.T  # per-channel rows gather faster than (256, 3) rows
    # Opacity per unit length is defined at 1-voxel spacing: correct it for other steps.
    unit_step = step == 1


    def run(pixel_mask, out, slots):
        order = jnp.asarray(tile_pixels(width, height, tile))[tile_order].reshape(-1)
        want = wanted & pixel_mask
        valid = (order < npix) & want[jnp.minimum(order, npix - 1)]
        # compact the wanted rays, keeping tile order (a prefix sum and a scatter: cheaper
        # than jnp.nonzero on CPU)
        rank = lax.associative_scan(jnp.add, valid.astype(jnp.int32)) - 1
        n_queue = rank[-1] + 1
        queue = jnp.zeros(order.shape[0], jnp.int32).at[jnp.where(valid, rank, order.shape[0])].set(
            order, mode="drop")

        def refill(s):
            rid = s["rid"]
            empty = rid >= npix
            rank = jnp.cumsum(empty, dtype=jnp.int32) - 1
            qi = s["qptr"] + rank
            take = empty & (qi < n_queue)
            new = queue[jnp.minimum(qi, queue.shape[0] - 1)]
            s = dict(s)
            s["rid"] = jnp.where(take, new, rid)
            s["k"] = jnp.where(take, k0[new], s["k"])
            s["k1"] = jnp.where(take, k1[new], s["k1"])
            for ax in range(3):
                s["o%d" % ax] = jnp.where(take, start[ax].at[new].get(mode="promise_in_bounds"), s["o%d" % ax])
                s["d%d" % ax] = jnp.where(take, direc[ax].at[new].get(mode="promise_in_bounds"), s["d%d" % ax])
            for ch in range(n_chan):
                s["c%d" % ch] = jnp.where(take, 0.0, s["c%d" % ch])
            s["a"] = jnp.where(take, 0.0, s["a"])
            for name in ("ns", "nv", "nk"):
                s[name] = jnp.where(take, 0, s[name])
            s["qptr"] = s["qptr"] + jnp.sum(take, dtype=jnp.int32)
            # Materialise the refilled state: otherwise XLA fuses the refill into every
            # consumer below and recomputes it once per gathered corner.
            return lax.optimization_barrier(s)

        def locate(s):
            """Sample position of each slot, its corner cell and the octree's verdict there."""
            k = s["k"]
            kf = k.astype(f32)
            ks = kf * step
            p = [s["o%d" % ax] + ks * s["d%d" % ax] for ax in range(3)]
            pc, i0, fr = corner_cell(p, clamp_hi, vol_shape)
            cell = (i0[2] * cy + i0[1]) * cx + i0[0]
            lvl = jnp.where(use_octree, empty_level.at[cell].get(mode="promise_in_bounds").astype(jnp.int32), -1)
            return k, kf, p, fr, i0, lvl

        def leap_to(s, k, kf, p, i0, lvl):
            """First sample index past the empty cube of level ``lvl`` that holds cell ``i0``."""
            lv = jnp.maximum(lvl, 0)
            size = (1 << lv).astype(f32)
            t_exit = jnp.inf
            for ax in range(3):
                d = s["d%d" % ax]
                lo = ((i0[ax] >> lv) << lv).astype(f32)
                bound = jnp.where(d > 0, lo + size, lo)
                tiny = jnp.abs(d) < 1e-12
                t_exit = jnp.minimum(t_exit, jnp.where(tiny, jnp.inf, (bound - p[ax]) / jnp.where(tiny, 1.0, d)))
            k_exit = kf + t_exit / step
            return jnp.maximum(k + 1, jnp.ceil(k_exit - LEAP_EPS).astype(jnp.int32))

        def visit(s, live, lvl):
            """Count one octree descent per live slot (see TileWork.cells_visited)."""
            visits = jnp.where(lvl >= 0, top - lvl + 1, top + 1)
            s["nv"] = s["nv"] + jnp.where(live & use_octree, visits, 0)
            s["nk"] = s["nk"] + (live & (lvl >= 0)).astype(jnp.int32)

        def pre_leap(s):
            """A cheap step that only leaps: slots in empty space advance, others wait."""
            s = dict(s)
            live = (s["rid"] < npix) & (s["k"] <= s["k1"])
            k, kf, p, _, i0, lvl = locate(s)
            leap = live & (lvl >= 0)
            s["k"] = jnp.where(leap, leap_to(s, k, kf, p, i0, lvl), k)
            visit(s, leap, lvl)
            return s

        def prepare(s):
            """Refill, leap-only sub-steps, then locate the next sample of every slot.

            The located sample (cell, fractions, octree level) is loop-carried state, so the
            gathers of the next iteration read materialised arrays: computed in the same
            iteration, XLA would fuse the whole chain of producers (refill, leaps) into each
            of the 8 gathers and recompute it per corner.
            """
            s = refill(s)
            for _ in range(pre_leaps):
                s = pre_leap(s)
            k, kf, p, fr, i0, lvl = locate(s)
            s = dict(s)
            s["lvl"] = lvl
            s["base"] = (i0[2] * my + i0[1]) * mx + i0[0]
            for ax in range(3):
                s["p%d" % ax], s["fr%d" % ax], s["i%d" % ax] = p[ax], fr[ax], i0[ax]
            return s

        def march(s):
            live = (s["rid"] < npix) & (s["k"] <= s["k1"])
            k, lvl, base = s["k"], s["lvl"], s["base"]
            kf = k.astype(f32)
            p = [s["p%d" % ax] for ax in range(3)]
            fr = [s["fr%d" % ax] for ax in range(3)]
            i0 = [s["i%d" % ax] for ax in range(3)]
            leap = live & (lvl >= 0)
            sample = live & (lvl < 0)

            # trilinear resampling of opacity and shade (x colour): 8 gathers of (B,)
            a_s = 0.0
            c_acc = [0.0] * n_chan
            for w, off in zip(corner_weights(fr), _corner_offsets(mx, my)):
                v = packed.at[base + int(off)].get(mode="promise_in_bounds")
                wa = w * (v & 255).astype(f32)
                a_s = a_s + wa
                ws = wa * table.at[(v >> 8) & 8191].get(mode="promise_in_bounds")
                if coloured:
                    ci = (v >> 21) & 255
                    for ch in range(3):
                        c_acc[ch] = c_acc[ch] + ws * colour_lut[ch][ci]
                else:
                    c_acc[0] = c_acc[0] + ws
            a_s = a_s / 255.0
            cue_f = (1.0 - cue_k * kf) / 255.0
            c_s = [c * cue_f for c in c_acc]
            def corrected(a):  # opacity for a step other than 1 voxel, and the colour factor
                a_corr = 1.0 - jnp.power(jnp.clip(1.0 - a, 0.0, 1.0), step)
                return a_corr, jnp.where(a > 0, a_corr / jnp.where(a > 0, a, 1.0), 0.0)

            # a branch on the traced step, so the power is not paid at the default 1 voxel
            a_s, scale = lax.cond(unit_step, lambda a: (a, jnp.ones_like(a)), corrected, a_s)

            trans = 1.0 - s["a"]
            s = dict(s)
            for ch in range(n_chan):
                s["c%d" % ch] = jnp.where(sample, s["c%d" % ch] + c_s[ch] * scale * trans, s["c%d" % ch])
            a = jnp.where(sample, s["a"] + a_s * trans, s["a"])
            k_new = jnp.where(leap, leap_to(s, k, kf, p, i0, lvl), jnp.where(sample, k + 1, k))
            visit(s, live, lvl)
            live = s["rid"] < npix
            s["a"], s["k"] = a, k_new
            s["ns"] = s["ns"] + sample.astype(jnp.int32)

            done = live & ((k_new > s["k1"]) | (a > cutoff))
            early = done & (a > cutoff) & (k_new <= s["k1"])
            cols = [s["c%d" % (ch if coloured else 0)] for ch in range(3)]
            rows = jnp.stack(cols + [a, s["ns"].astype(f32), s["nv"].astype(f32), s["nk"].astype(f32),
                                     early.astype(f32)], axis=1)
            s["out"] = s["out"].at[jnp.where(done, s["rid"], npix)].set(rows, mode="drop")
            s["rid"] = jnp.where(done, npix, s["rid"])
            s["iters"] = s["iters"] + 1
            return s

        def cond(s):
            return (s["qptr"] < n_queue) | jnp.any(s["rid"] < npix)

        init = dict(
            qptr=jnp.int32(0), iters=jnp.int32(0),
            rid=jnp.full(slots, npix, jnp.int32), k=jnp.zeros(slots, jnp.int32),
            k1=jnp.zeros(slots, jnp.int32), a=jnp.zeros(slots, f32),
            ns=jnp.zeros(slots, jnp.int32), nv=jnp.zeros(slots, jnp.int32), nk=jnp.zeros(slots, jnp.int32),
            out=out)
        for ax in range(3):
            init["o%d" % ax] = jnp.zeros(slots, f32)
            init["d%d" % ax] = jnp.zeros(slots, f32)
        for ch in range(n_chan):
            init["c%d" % ch] = jnp.zeros(slots, f32)
        init["lvl"] = jnp.zeros(slots, jnp.int32)
        init["base"] = jnp.zeros(slots, jnp.int32)
        for ax in range(3):
            init["p%d" % ax] = jnp.zeros(slots, f32)
            init["fr%d" % ax] = jnp.zeros(slots, f32)
            init["i%d" % ax] = jnp.zeros(slots, jnp.int32)
        # Stage 1: the full pool, until the queue is empty and few slots are live.  Then
        # the live slots move into a pool TAIL_SHRINK times smaller that runs the longest
        # rays to their end: tail iterations cost in proportion to the pool, not to the
        # rays still live.
        small = max(1, slots // TAIL_SHRINK)
        n_live = lambda s: jnp.sum(s["rid"] < npix, dtype=jnp.int32)
        stage1 = lambda s: (s["qptr"] < n_queue) | (n_live(s) > small)
        s1 = lax.while_loop(stage1, lambda s: prepare(march(s)), prepare(init))
        if small == slots:
            return s1["out"], s1["iters"]
        keep = jnp.argsort(s1["rid"] >= npix, stable=True)[:small]  # live slots first
        s2 = {k: (v[keep] if getattr(v, "shape", ()) == (slots,) else v) for k, v in s1.items()}
        final = lax.while_loop(cond, lambda s: prepare(march(s)), s2)
        return final["out"], final["iters"]

    setup = dict(hit=hit, candidate=candidate, pix_tile=pix_tile, tiles_seen=sees, block_overflow=overflow)
    return setup, run


@partial(jax.jit, static_argnames=("width", "height", "tile", "slots", "vol_shape", "top",
                                   "coloured", "block_size", "footprint", "pre_leaps", "n_dev"))
def render_frame(packed, empty_level, colour_lut, blocks, cam, table, opts, tile_order, tile_mask,
                 pixel_mask, *,
                 width, height, tile, slots, vol_shape, top, coloured, block_size, footprint,
                 pre_leaps=1, n_dev=1):
    """Render one frame.

    Args:
      packed: uint32 (mx*my*mz,) packed voxels (see module docstring).
      empty_level: int8 ((mx-1)*(my-1)*(mz-1),) per level-0 cell, x fastest.
      colour_lut: float32 (256, 3) base colour per colour index.
      cam: dict of traced camera params (:meth:`volren.camera.Camera.params`).
      table: float32 (8192,) shade per normal code (0-255 scale), for this view.
      opts: dict of traced scalars: ``cutoff`` (stop when opacity > cutoff), ``octree``
        (bool), ``clamp`` (3,) upper clamp of sample coordinates, ``cue`` depth-cue
        strength, ``cue_depth`` depth (voxels) at which the cue reaches ``1 - cue``,
        ``skip_tiles``, ``round8``.
      tile_order: int32 (tiles,) order in which tiles enter the queue.
      tile_mask: bool (tiles,) tiles to trace; rays of the others are not traced.
      pixel_mask: bool (height * width,) pixels to trace (adaptive sampling traces a few
        per refinement level); the others keep the background.
      n_dev: devices that share the frame (``shard_map``, inputs replicated, e.g. committed
        with a replicated ``NamedSharding``): device ``d`` traces the tiles
        ``t % n_dev == d`` with its own pool of ``slots``; the rows are summed at the end.

    Returns dict: ``rgba`` float32 (height, width, 4) premultiplied linear colour and
    opacity (colour on the 0-1 scale), ``counters`` int32 (height, width, 4) per pixel
    (samples, cells visited, cells skipped, stopped early), ``hit`` bool (height, width)
    traced rays that meet the volume box, ``traced`` bool (height, width), ``tile_sums``
    int32 (tiles_y, tiles_x, 5) the counters and hits per tile, ``iterations`` int32.
    """
    kw = dict(width=width, height=height, tile=tile, slots=slots, vol_shape=vol_shape, top=top,
              coloured=coloured, block_size=block_size, footprint=footprint, pre_leaps=pre_leaps)
    args = (packed, empty_level, colour_lut, blocks, cam, table, opts, tile_order, tile_mask, pixel_mask)
    return _on_devices(_frame, args, n_dev, kw)


def _on_devices(body, args, n_dev, kw):
    """``body(*args, part=..., **kw)`` on one device, or on the first ``n_dev`` at once.

    With several devices the body runs under ``shard_map`` with every input and output
    replicated; ``part = n_dev`` tells it to trace its share of the tiles and sum rows.
    """
    if n_dev == 1:
        return body(*args, part=None, **kw)
    mesh = Mesh(np.array(jax.devices()[:n_dev]), ("d",))
    return jax.shard_map(partial(body, part=n_dev, **kw), mesh=mesh, in_specs=P(), out_specs=P(),
                         check_vma=False)(*args)


def _share(tile_mask, part):
    """This device's tiles (every ``part``-th one), or all of ``tile_mask`` (part None)."""
    if part is None:
        return tile_mask
    return tile_mask & (jnp.arange(tile_mask.shape[0]) % part == lax.axis_index("d"))


def _frame(packed, empty_level, colour_lut, blocks, cam, table, opts, tile_order, tile_mask, pixel_mask,
           *, part, width, height, tile, slots, vol_shape, top, coloured, block_size, footprint,
           pre_leaps):
    """The body of :func:`render_frame` (``part``: devices sharing it, or None)."""
    setup, run = _tracer(packed, empty_level, colour_lut, blocks, cam, table, opts, tile_order,
                         _share(tile_mask, part), width=width, height=height, tile=tile,
                         vol_shape=vol_shape, top=top, coloured=coloured, block_size=block_size,
                         footprint=footprint, pre_leaps=pre_leaps)
    npix = width * height
    out, iters = run(pixel_mask, jnp.zeros((npix, 8), jnp.float32), slots)
    if part is not None:  # the devices' rows are disjoint: their sum is every traced row
        out = lax.psum(out, "d")
        iters = lax.pmax(iters, "d")
    in_tiles = tile_mask[setup["pix_tile"]]
    traced = setup["candidate"] & in_tiles & pixel_mask  # every wanted ray was traced
    rgba = _rgba(out, opts)
    hit = setup["hit"] & pixel_mask & in_tiles
    counters = out[:, 4:8].astype(jnp.int32)
    per_tile = jnp.concatenate([counters, hit[:, None].astype(jnp.int32)], axis=1)
    return dict(rgba=rgba.reshape(height, width, 4), counters=counters.reshape(height, width, 4),
                hit=hit.reshape(height, width), traced=traced.reshape(height, width),
                tile_sums=tile_sums(per_tile.reshape(height, width, 5), tile),
                iterations=iters, tiles_seen=setup["tiles_seen"], block_overflow=setup["block_overflow"])


def _rgba(out, opts):
    """(npix, 4) colour on 0-1 and opacity from the rows of ``out``; ``opts["round8"]``:
    colour rounded to 8 bits as the C reference stores round(c_ray)."""
    c = out[:, :3]
    c = jnp.where(jnp.asarray(opts["round8"], bool), jnp.floor(c + 0.5), c)
    return jnp.concatenate([c / 255.0, out[:, 3:4]], axis=1)


def tile_sums(a, tile: int):
    """Sum an (h, w, C) array over tile x tile squares -> (tiles_y, tiles_x, C)."""
    h, w, c = a.shape
    ty, tx = -(-h // tile), -(-w // tile)
    a = jnp.pad(a, ((0, ty * tile - h), (0, tx * tile - w), (0, 0)))
    return a.reshape(ty, tile, tx, tile, c).sum(axis=(1, 3))


def _region_grid(height: int, width: int, b: int) -> tuple[int, int]:
    """Regions of side ``b`` that start inside the image: (rows, columns)."""
    return -(-height // b), -(-width // b)


@partial(jax.jit, static_argnames=("width", "height", "tile", "slots", "vol_shape", "top",
                                   "coloured", "block_size", "footprint", "pre_leaps", "wmax",
                                   "n_dev"))
def render_adaptive_frame(packed, empty_level, colour_lut, blocks, cam, table, opts, tile_order,
                          tile_mask, adapt, *, width, height, tile, slots, vol_shape, top, coloured,
                          block_size, footprint, pre_leaps, wmax, n_dev=1):
    """Adaptive image sampling in one call: every refinement level on the device.

    Level by level (region side ``b = wmax ... 1``) it traces, in one pass of the ray
    pool, the corners of the level's regions not traced yet, then decides on the device
    which regions split (colour difference of their in-image corners, max over channels
    of max - min on the 0-255 scale, against ``adapt["threshold"]``; ``adapt["ge"]`` for
    ``>=``; ``adapt["round8"]`` compares 8-bit values; threshold <= 0 splits all).  The
    same rules as :func:`volren.adaptive.render_adaptive_levels`, which drives
    :func:`render_frame` from the host one level at a time and is its reference.

    With ``n_dev > 1`` the frame runs on the first ``n_dev`` devices at once (``shard_map``;
    inputs replicated, e.g. committed with a replicated ``NamedSharding``): device ``d``
    traces the wanted pixels of tiles ``t % n_dev == d``, and after each level the devices
    sum their disjoint rows, so every device takes the same split decisions.

    Returns dict: ``out`` float32 (npix, 8) rows of traced pixels (see ``_tracer``),
    ``traced`` bool (npix,), ``level`` int8 (npix,) the level that traced each pixel (-1
    none), ``hit`` bool (npix,), ``regions`` and ``splits``: per level, bool grids of the
    regions examined and of those that split, ``iterations`` per level.
    """
    kw = dict(width=width, height=height, tile=tile, slots=slots, vol_shape=vol_shape, top=top,
              coloured=coloured, block_size=block_size, footprint=footprint, pre_leaps=pre_leaps,
              wmax=wmax)
    args = (packed, empty_level, colour_lut, blocks, cam, table, opts, tile_order, tile_mask, adapt)
    return _on_devices(_adaptive_levels, args, n_dev, kw)


def _adaptive_levels(packed, empty_level, colour_lut, blocks, cam, table, opts, tile_order, tile_mask,
                     adapt, *, part, width, height, tile, slots, vol_shape, top, coloured, block_size,
                     footprint, pre_leaps, wmax):
    """The body of :func:`render_adaptive_frame` (``part``: devices sharing it, or None)."""
    tile_mask = _share(tile_mask, part)
    setup, run = _tracer(packed, empty_level, colour_lut, blocks, cam, table, opts, tile_order, tile_mask,
                         width=width, height=height, tile=tile, vol_shape=vol_shape, top=top,
                         coloured=coloured, block_size=block_size, footprint=footprint,
                         pre_leaps=pre_leaps)
    npix = width * height
    out = jnp.zeros((npix, 8), jnp.float32)
    traced = jnp.zeros(npix, bool)
    level_of = jnp.full(npix, -1, jnp.int8)
    thr = jnp.asarray(adapt["threshold"], jnp.float32)
    ge = jnp.asarray(adapt["ge"], bool)
    round8 = jnp.asarray(adapt["round8"], bool)
    b, level = wmax, 0
    regions = jnp.ones(_region_grid(height, width, b), bool)
    region_list, split_list, iters = [], [], []
    while True:
        ry, rx = regions.shape
        # corners (ry + 1, rx + 1): those of any examined region around them
        pad = jnp.pad(regions, 1)
        corner = pad[:-1, :-1] | pad[:-1, 1:] | pad[1:, :-1] | pad[1:, 1:]
        mask = jnp.zeros((height, width), bool).at[::b, ::b].set(corner[:ry, :rx]).reshape(-1)
        mask = mask & ~traced
        if part is None:
            out, it = run(mask, out, slots)
        else:  # the devices' rows are disjoint: their sum is every traced row
            rows, it = run(mask, jnp.zeros_like(out), slots)
            out = out + lax.psum(rows, "d")
            it = lax.pmax(it, "d")
        traced = traced | mask
        level_of = jnp.where(mask, jnp.int8(level), level_of)
        iters.append(it)
        region_list.append(regions)
        if b == 1:
            split_list.append(jnp.zeros_like(regions))
            break
        v = out[:, :3].reshape(height, width, 3)[::b, ::b]  # (ry, rx, 3): corner values, 0-255
        v = jnp.where(round8, jnp.floor(v + 0.5), v)
        # corners past the image edge are left out: pad with +-inf for the max and the min
        lo_pad = jnp.pad(v, ((0, 1), (0, 1), (0, 0)), constant_values=jnp.inf)
        hi_pad = jnp.pad(v, ((0, 1), (0, 1), (0, 0)), constant_values=-jnp.inf)
        quad = lambda a: (a[:-1, :-1], a[:-1, 1:], a[1:, :-1], a[1:, 1:])
        hi = functools_reduce(jnp.maximum, quad(hi_pad))
        lo = functools_reduce(jnp.minimum, quad(lo_pad))
        diff = jnp.max(hi - lo, axis=-1)
        split = regions & ((thr <= 0) | jnp.where(ge, diff >= thr, diff > thr))
        split_list.append(split)
        b //= 2
        level += 1
        nry, nrx = _region_grid(height, width, b)
        regions = jnp.repeat(jnp.repeat(split, 2, axis=0), 2, axis=1)[:nry, :nrx]
    rgba = _rgba(out, opts)  # as render_frame's
    return dict(out=out, rgba=rgba, traced=traced, level=level_of, hit=setup["hit"], regions=tuple(region_list),
                splits=tuple(split_list), iterations=jnp.stack(iters))
