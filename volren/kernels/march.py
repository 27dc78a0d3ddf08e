"""The ray pool: per-frame ray set-up, the queue, and the ``lax.while_loop`` that marches
slots of rays through octree leaps and packets of samples (see :mod:`volren.kernels`)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace
from types import ModuleType
from typing import Any, NamedTuple, TypeVar

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ..rays import pixel_ray_axes, plain_madd
from .blocks import project_blocks
from .box import row_stride
from .exact import as_int32
from .layout import _device, compact, local_layout, prefix_count, tile_order_pixels
from .sampling import corner_cell, resample
from .types import (
    LEAP_EPS,
    POOL_QUANTUM,
    TAIL_PACKET,
    TAIL_SHRINK,
    Config,
    March,
    Packet,
    SceneArrays,
    View,
    f32,
    pool_size,
)

T = TypeVar("T")


# -- per-frame set-up -------------------------------------------------------------------------
class Rays(NamedTuple):
    """This device's pixels' rays, set up once per frame (NL = Config.n_local pixels in the
    device's tile-major layout, :func:`local_layout`)."""

    start: tuple[jax.Array, ...]  # 3 x float32 (NL,) ray start per axis (structure of arrays)
    direc: tuple[jax.Array, ...]  # 3 x float32 (NL,) unit direction
    k0: jax.Array  # int32 (NL,) first sample worth taking (box and blocks)
    k1: jax.Array  # int32 (NL,) last one
    hit: jax.Array  # bool (NL,) the ray meets the volume box (False past the image edge)
    candidate: jax.Array  # bool (NL,) worth tracing: meets the box and an occupied block
    pixel: jax.Array  # int32 (NL,) the pixel's index in the image (npix past its edge)
    pix_tile: jax.Array  # int32 (NL,) the pixel's tile (clamped to the last one past the end)
    tiles_seen: jax.Array  # bool (tiles,) tiles that see an occupied block (every device: all)
    overflow: jax.Array  # bool () a block's projection was wider than Config.footprint


class Frustum(NamedTuple):
    """The frame's per-tile block clip (:func:`volren.kernels.blocks.project_blocks`)."""

    kmin: jax.Array  # float32 (tiles,) first sample that can meet an occupied block
    kmax: jax.Array  # float32 (tiles,) last one
    use_blocks: jax.Array  # bool () the clip applies (orthographic, tiles skipped, no overflow)
    sees: jax.Array  # bool (tiles,) the tile sees an occupied block (or blocks are not used)
    overflow: jax.Array  # bool () a block's projection was wider than Config.footprint


def frustum(scene: SceneArrays, view: View, cfg: Config) -> Frustum:
    """The occupied blocks projected per tile, once per frame."""
    kmin, kmax, overflow = project_blocks(
        scene.blocks, cfg.block_size, view.cam._asdict(), cfg.vol_shape, cfg.width, cfg.height, cfg.tile, cfg.footprint
    )
    return tile_frustum(kmin, kmax, overflow, view.skip_tiles, view.cam.persp)


def tile_frustum(kmin: Any, kmax: Any, overflow: Any, skip_tiles: Any, persp: Any, xp: ModuleType = jnp) -> Frustum:
    """The :class:`Frustum` of a block projection (:func:`project_blocks`' ``kmin, kmax,
    overflow``) for a view that skips tiles or not, orthographic (``persp`` 0) or not."""
    use_blocks = xp.asarray(skip_tiles, bool) & (xp.asarray(persp) == 0) & ~overflow
    return Frustum(kmin, kmax, use_blocks, xp.where(use_blocks, kmin <= kmax, True), overflow)


def _known(view: View) -> jax.Array:
    """Always true at run time, unknown to the compiler: what :func:`fence` needs."""
    return jnp.asarray(view.cam.kmax, jnp.int32) > jnp.iinfo(jnp.int32).min


def setup_rays(
    pixel: jax.Array, view: View, fr: Frustum, cfg: Config
) -> tuple[tuple[jax.Array, ...], tuple[jax.Array, ...], jax.Array, jax.Array, jax.Array, jax.Array]:
    """The rays of image pixels ``pixel`` (int32 (P,), ``npix``: none), clipped to the box
    and (orthographic views) to the blocks: ``(start, direc, k0, k1, hit, pix_tile)``
    (``hit``: the ray meets the box).  The one ray set-up of both kernels."""
    width, tile = cfg.width, cfg.tile
    inside = pixel < cfg.npix
    j, i = jnp.divmod(pixel, width)
    # materialised once: XLA would otherwise recompute the whole clip (~180 operations a
    # pixel, divisions included) inside each of its consumers below
    start, direc, k0, k1 = fence(pixel_ray_axes(view.cam._asdict(), i, j, cfg.vol_shape, jnp, f32), _known(view))
    host = jnp.asarray(view.host_clip, bool)
    at = jnp.minimum(j, cfg.height - 1) * row_stride(width) + i  # (past the image: its last row)
    kb1 = view.k_box[1][at]
    k0 = jnp.where(host, jnp.where(kb1 < 0, 0, view.k_box[0][at]), k0)  # (a miss: k0 = 0, as the host's)
    k1 = jnp.where(host, kb1, k1)
    return (
        start,
        direc,
        *clip_to_tiles(k0, k1, inside, i, j, fr.kmin, fr.kmax, fr.use_blocks, width, tile, cfg.n_tiles),
    )


def clip_to_tiles(
    k0: Any,
    k1: Any,
    inside: Any,
    i: Any,
    j: Any,
    kmin: Any,
    kmax: Any,
    use_blocks: Any,
    width: int,
    tile: int,
    n_tiles: int,
    xp: ModuleType = jnp,
) -> tuple[Any, Any, Any, Any]:
    """Rays of pixels ``(i, j)`` with box clip ``k0, k1`` (int32) cut, where ``use_blocks``,
    to their tile's block range ``[kmin, kmax]`` (:class:`Frustum`): ``(k0, k1, hit,
    pix_tile)``, ``hit``: ``inside`` (bool, the pixel lies in the image) and the ray meets
    the box.  The kernel's, and in NumPy the host replay's (:mod:`volren.replay`)."""
    hit = inside & (k0 <= k1)
    tiles_x = -(-width // tile)
    pix_tile = xp.minimum((j // tile) * tiles_x + i // tile, n_tiles - 1)
    k0 = xp.where(use_blocks, xp.maximum(k0, xp.ceil(kmin[pix_tile] - LEAP_EPS).astype(xp.int32)), k0)
    k1 = xp.where(use_blocks, xp.minimum(k1, xp.floor(kmax[pix_tile] + LEAP_EPS).astype(xp.int32)), k1)
    return k0, k1, hit, pix_tile


def frame_rays(scene: SceneArrays, view: View, cfg: Config, part: int | None = None) -> Rays:
    """Rays of this device's pixels, clipped to the box and (orthographic views) to the blocks."""
    pixel = jnp.asarray(local_layout(cfg.width, cfg.height, cfg.tile, cfg.n_dev))[_device(part)]
    fr = frustum(scene, view, cfg)
    start, direc, k0, k1, hit, pix_tile = setup_rays(pixel, view, fr, cfg)
    k0, k1, hit = fence((k0, k1, hit), _known(view))
    return Rays(
        start=start,
        direc=direc,
        k0=k0,
        k1=k1,
        hit=hit,
        candidate=hit & fr.sees[pix_tile] & (k0 <= k1),
        pixel=pixel,
        pix_tile=pix_tile,
        tiles_seen=fr.sees,
        overflow=fr.overflow,
    )


class Queue(NamedTuple):
    """The rays to trace, in tile order: local pixel indices, the first ``n`` valid."""

    rays: jax.Array  # int32 (n_local,)
    n: jax.Array  # int32 ()


def make_queue(
    rays: Rays, view: View, cfg: Config, tile_mask: jax.Array, pixel_mask: jax.Array, part: int | None = None
) -> Queue:
    """Queue this device's candidate rays of ``tile_mask`` (bool (tiles,)) and
    ``pixel_mask`` (bool (n_local,), the device's layout), in the order of ``view.tile_order``."""
    t2 = cfg.tile * cfg.tile
    local = tile_order_pixels(view, cfg, np.arange(t2), part)
    want = rays.candidate & tile_mask[rays.pix_tile] & pixel_mask
    n_local = cfg.n_local
    valid = (local < n_local) & want[jnp.minimum(local, n_local - 1)]
    queue, n = compact(valid, local, 0)
    return Queue(queue, n)


def march_constants(scene: SceneArrays, view: View) -> March:
    step = jnp.asarray(view.cam.step, f32)
    lut = scene.colour_lut.T
    return March(
        packed=scene.packed,
        empty_level=scene.empty_level,
        values=scene.values,
        colour_rows=(lut[0], lut[1], lut[2]),
        table=jnp.asarray(view.table),
        step=step,
        cutoff=jnp.asarray(view.cutoff, f32),
        use_octree=jnp.asarray(view.octree, bool),
        clamp_hi=jnp.asarray(view.clamp, f32),
        cue_k=jnp.asarray(view.cue, f32) * step / jnp.asarray(view.cue_depth, f32),
        unit_step=step == 1,
        a_max=jnp.where(jnp.asarray(view.round8, bool), jnp.inf, 1.0).astype(f32),
    )


# -- the ray pool ----------------------------------------------------------------------------
class Pool(NamedTuple):
    """Loop state: the pool's slots (S of them) and the frame's output rows."""

    rid: jax.Array  # int32 (S,) the slot's ray (local pixel index); n_local: the slot is free
    k: jax.Array  # int32 (S,) next sample index to examine
    k1: jax.Array  # int32 (S,) the ray's last sample index
    o: tuple[jax.Array, ...]  # 3 x float32 (S,) ray start
    d: tuple[jax.Array, ...]  # 3 x float32 (S,) unit direction
    c: tuple[jax.Array, ...]  # channels x float32 (S,) accumulated colour, 0-255 scale, premultiplied
    a: jax.Array  # float32 (S,) accumulated opacity
    ns: jax.Array  # int32 (S,) samples interpolated
    nv: jax.Array  # int32 (S,) octree nodes examined
    nk: jax.Array  # int32 (S,) descents ending in an empty node (leaps)
    qptr: jax.Array  # int32 () next queue entry
    iters: jax.Array  # int32 () loop iterations
    out: jax.Array  # float32 (n_local, 8) rows of finished rays (see retire)


def empty_pool(slots: int, channels: int, out: jax.Array) -> Pool:
    z = lambda dt: jnp.zeros(slots, dt)  # noqa: E731
    npix = out.shape[0]
    return Pool(
        rid=jnp.full(slots, npix, jnp.int32),
        k=z(jnp.int32),
        k1=z(jnp.int32),
        o=(z(f32),) * 3,
        d=(z(f32),) * 3,
        c=(z(f32),) * channels,
        a=z(f32),
        ns=z(jnp.int32),
        nv=z(jnp.int32),
        nk=z(jnp.int32),
        qptr=jnp.int32(0),
        iters=jnp.int32(0),
        out=out,
    )


def refill(pool: Pool, rays: Rays, queue: Queue) -> Pool:
    """Free slots take the next rays of the queue (in slot order), their state reset."""
    npix = pool.out.shape[0]
    free = pool.rid >= npix
    rank = prefix_count(free) - 1
    qi = pool.qptr + rank
    take = free & (qi < queue.n)
    new = queue.rays[jnp.minimum(qi, queue.rays.shape[0] - 1)]
    get = lambda a: a.at[new].get(mode="promise_in_bounds")  # noqa: E731
    start = [get(rays.start[ax]) for ax in range(3)]
    direc = [get(rays.direc[ax]) for ax in range(3)]
    # Materialise the refilled state: otherwise XLA fuses the refill into every consumer
    # below and recomputes it once per gathered corner.
    return lax.optimization_barrier(take_rays(pool, take, new, rays.k0[new], rays.k1[new], start, direc))


def take_rays(
    pool: Pool,
    take: jax.Array,
    rid: jax.Array,
    k0: jax.Array,
    k1: jax.Array,
    start: Sequence[jax.Array],
    direc: Sequence[jax.Array],
) -> Pool:
    """The slots ``take`` (bool (S,)) hold the fresh rays ``rid`` (with their sample range
    ``k0 .. k1``, start and direction, each (S,)), their colour, opacity and counters
    zero; the queue pointer moves past them.  (Both kernels' refill.)"""
    pick = lambda fresh, old: jnp.where(take, fresh, old)  # noqa: E731
    zero = lambda old: jnp.where(take, jnp.zeros_like(old), old)  # noqa: E731
    return pool._replace(
        rid=pick(rid, pool.rid),
        k=pick(k0, pool.k),
        k1=pick(k1, pool.k1),
        o=tuple(pick(fresh, o) for fresh, o in zip(start, pool.o)),
        d=tuple(pick(fresh, d) for fresh, d in zip(direc, pool.d)),
        c=tuple(zero(c) for c in pool.c),
        a=zero(pool.a),
        ns=zero(pool.ns),
        nv=zero(pool.nv),
        nk=zero(pool.nk),
        qptr=pool.qptr + jnp.sum(take, dtype=jnp.int32),
    )


def locate(
    k: jax.Array, o: Sequence[jax.Array], d: Sequence[jax.Array], m: March, cfg: Config
) -> tuple[jax.Array, list[jax.Array], list[jax.Array], list[jax.Array], jax.Array]:
    """Sample positions ``o + k * step * d`` (any shape), their corner cells, fractions and
    the octree's verdict: ``(kf, p, fr, i0, lvl)``, ``lvl`` = largest empty level, -1 occupied."""
    mx, my, _ = cfg.vol_shape
    kf, p = sample_positions(k, o, d, m.step)
    _, i0, fr = corner_cell(p, m.clamp_hi, cfg.vol_shape)
    cell = (i0[2] * (my - 1) + i0[1]) * (mx - 1) + i0[0]
    by_slot = cell.ndim == 2 and cfg.wmax > 0
    lvl = jnp.where(m.use_octree, _empty_level(m.empty_level, cell, by_slot).astype(jnp.int32), -1)
    return kf, p, fr, i0, lvl


def _empty_level(empty_level: jax.Array, cell: jax.Array, by_slot: bool) -> jax.Array:
    """``empty_level[cell]``; ``by_slot``: a packet's (K, S) cells read slot by slot, a
    ray's K lanes one after the other (the same values).  Lane by lane, consecutive reads
    are of different rays: neighbouring pixels in the frame, but 2-4 pixels apart or
    scattered in the adaptive kernel, where the look-up cost 3.5 times the frame's a lane
    (slot by slot the adaptive kernel is 8-11% faster, the frame 2% slower:
    bench/log/2026-12-24-gather-order.md)."""
    if by_slot:
        return empty_level.at[cell.T].get(mode="promise_in_bounds").T
    return empty_level.at[cell].get(mode="promise_in_bounds")


def sample_positions(
    k: Any, o: Sequence[Any], d: Sequence[Any], step: Any, madd: Callable[[Any, Any, Any], Any] = plain_madd
) -> tuple[Any, list[Any]]:
    """Sample ``k``'s index as float32 and its position ``o + k * step * d`` per axis:
    ``(kf, p)``.  ``madd(c, a, b)`` computes ``c + a * b``: as written in the kernel (XLA
    contracts it), :func:`volren.kernels.exact.madd` in the host replay."""
    kf = k.astype(f32)
    ks = kf * step
    return kf, [madd(o[ax], ks, d[ax]) for ax in range(3)]


def leap_to(
    k: Any, kf: Any, p: Sequence[Any], i0: Sequence[Any], lvl: Any, d: Sequence[Any], step: Any, xp: ModuleType = jnp
) -> Any:
    """First sample index past the empty cube of level ``lvl`` around cell ``i0`` (>= k + 1).
    (``xp=np``: the host replay's, :mod:`volren.replay`.)"""
    lv = xp.maximum(lvl, 0)
    size = (1 << lv).astype(f32)
    t_exit: Any = xp.inf
    for ax in range(3):
        lo = ((i0[ax] >> lv) << lv).astype(f32)
        bound = xp.where(d[ax] > 0, lo + size, lo)
        tiny = xp.abs(d[ax]) < 1e-12
        t_exit = xp.minimum(t_exit, xp.where(tiny, xp.inf, (bound - p[ax]) / xp.where(tiny, 1.0, d[ax])))
    k_exit = kf + t_exit / step
    return xp.maximum(k + 1, as_int32(xp.ceil(k_exit - LEAP_EPS), xp))


def descents(lvl: Any, top: int, xp: ModuleType = jnp) -> Any:
    """Octree nodes a descent from the root (level ``top``) examines (see
    TileWork.cells_visited).  (``xp=np``: the host replay's, :mod:`volren.replay`.)"""
    return xp.where(lvl >= 0, top - lvl + 1, top + 1)


def pre_leap(pool: Pool, m: March, cfg: Config) -> Pool:
    """A cheap leap-only step: slots whose sample lies in an empty cube leap past it."""
    npix = pool.out.shape[0]
    live = (pool.rid < npix) & (pool.k <= pool.k1)
    kf, p, _, i0, lvl = locate(pool.k, pool.o, pool.d, m, cfg)
    leap = live & (lvl >= 0)
    return pool._replace(
        k=jnp.where(leap, leap_to(pool.k, kf, p, i0, lvl, pool.d, m.step), pool.k),
        nv=pool.nv + jnp.where(leap & m.use_octree, descents(lvl, cfg.top), 0),
        nk=pool.nk + leap.astype(jnp.int32),
    )


def locate_packet(pool: Pool, m: March, cfg: Config) -> Packet:
    """The K lanes of every slot: positions, cells, octree verdicts and leap targets."""
    mx, my, _ = cfg.vol_shape
    kk = pool.k[None, :] + jnp.arange(cfg.packet, dtype=jnp.int32)[:, None]
    o = [a[None, :] for a in pool.o]
    d = [a[None, :] for a in pool.d]
    kf, p, fr, i0, lvl = locate(kk, o, d, m, cfg)
    target = jnp.where(lvl >= 0, leap_to(kk, kf, p, i0, lvl, d, m.step), kk + 1)
    base = (i0[2] * my + i0[1]) * mx + i0[0]
    return Packet(kk=kk, kf=kf, base=base, fr=tuple(fr), lvl=lvl, target=target)


def advance(
    pool: Pool, pk: Packet, a_s: jax.Array, c_s: Sequence[jax.Array], m: March, cfg: Config
) -> tuple[Pool, jax.Array, jax.Array]:
    """Each ray's chain through its packet, lane by lane (see the module docstring).

    Returns the pool and the slots whose ray is done (bool (S,)) and stopped early."""
    npix = pool.out.shape[0]
    alive = pool.rid < npix
    going = alive
    cur, c, a = pool.k, list(pool.c), pool.a
    ns, nv, nk = pool.ns, pool.nv, pool.nk
    for j in range(cfg.packet):
        at = going & (cur == pk.kk[j]) & (cur <= pool.k1)
        lvl = pk.lvl[j]
        samp = at & (lvl < 0)
        if cfg.mip:  # the largest value along the ray; opacity 1 once it has a sample
            c = [jnp.where(samp, jnp.maximum(c[ch], c_s[ch][j]), c[ch]) for ch in range(cfg.channels)]
            a = jnp.where(samp, 1.0, a)
        else:
            trans = 1.0 - a
            c = [jnp.where(samp, c[ch] + c_s[ch][j] * trans, c[ch]) for ch in range(cfg.channels)]
            a = jnp.where(samp, a + a_s[j] * trans, a)
        nv = nv + jnp.where(at & m.use_octree, descents(lvl, cfg.top), 0)
        nk = nk + (at & (lvl >= 0)).astype(jnp.int32)
        ns = ns + samp.astype(jnp.int32)
        cur = jnp.where(at, pk.target[j], cur)
        going = going & ~(samp & (a > m.cutoff))
    stopped = alive & ~going
    done = stopped | (alive & (cur > pool.k1))
    early = stopped & (cur <= pool.k1)
    return pool._replace(k=cur, c=tuple(c), a=a, ns=ns, nv=nv, nk=nk), done, early


def retire(pool: Pool, done: jax.Array, early: jax.Array, cfg: Config) -> Pool:
    """Finished rays write their row of ``out`` -- colour x 3 (0-255 scale), opacity,
    samples, cells visited, cells skipped, stopped early (the columns ``ROW_*`` of
    :mod:`volren.kernels.types`) -- and free their slot."""
    npix = pool.out.shape[0]
    cols = [pool.c[ch if cfg.coloured else 0] for ch in range(3)]
    rows = jnp.stack(
        cols + [pool.a, pool.ns.astype(f32), pool.nv.astype(f32), pool.nk.astype(f32), early.astype(f32)], axis=1
    )
    return pool._replace(
        out=pool.out.at[jnp.where(done, pool.rid, npix)].set(rows, mode="drop"),
        rid=jnp.where(done, npix, pool.rid),
        iters=pool.iters + 1,
    )


def prepare(pool: Pool, rays: Rays, queue: Queue, m: March, cfg: Config) -> tuple[Pool, Packet]:
    """Refill, leap-only steps, then locate the next packet of every slot.

    The packet is loop-carried state, so the next iteration's gathers read materialised
    arrays: computed in the same iteration, XLA would fuse the whole chain of producers
    (refill, leaps, positions) into each of the 8 gathers and recompute it per corner.
    """
    pool = refill(pool, rays, queue)
    for _ in range(cfg.pre_leaps):
        pool = pre_leap(pool, m, cfg)
    return pool, locate_packet(pool, m, cfg)


def fence(tree: T, pred: jax.Array) -> T:
    """``tree`` materialised: the result of a conditional (``pred`` is always true at run
    time but not known to the compiler), so XLA cannot fuse the computation of ``tree``
    into each of its consumers and recompute it there (``optimization_barrier`` does not
    stop that on XLA:CPU)."""
    return lax.cond(pred, lambda t: t, lambda t: jax.tree.map(jnp.zeros_like, t), tree)


def step(pool: Pool, pk: Packet, m: March, cfg: Config) -> tuple[Pool, jax.Array]:
    """Resample and advance the packet, retire finished rays: ``(pool, done)`` (done: bool
    (S,), the slots whose ray finished).  The part of an iteration both kernels share."""
    fenced = pool.iters >= 0
    # the samples feed every lane step of the chain: materialise them once
    a_s, c_s = fence(resample(pk, m, cfg), fenced)
    pool, done, early = advance(pool, pk, a_s, c_s, m, cfg)
    # the chain's results feed both the loop state and retire's rows: materialise them once
    k, c, a, ns, nv, nk, done, early = fence((pool.k, pool.c, pool.a, pool.ns, pool.nv, pool.nk, done, early), fenced)
    pool = pool._replace(k=k, c=c, a=a, ns=ns, nv=nv, nk=nk)
    return retire(pool, done, early, cfg), done


def iteration(state: tuple[Pool, Packet], rays: Rays, queue: Queue, m: March, cfg: Config) -> tuple[Pool, Packet]:
    """One loop iteration on ``(pool, packet)``: :func:`step`, then :func:`prepare` the next
    packet."""
    pool, _ = step(*state, m, cfg)
    return prepare(pool, rays, queue, m, cfg)


def run_pool(
    rays: Rays, queue: Queue, m: March, cfg: Config, out: jax.Array, slots: int
) -> tuple[jax.Array, jax.Array]:
    """March every ray of ``queue`` to its end; their rows land in ``out`` (float32 (n_local, 8)).

    Returns ``(out, iterations)``.  Stage 1 runs the full pool until the queue is empty and
    at most ``slots / TAIL_SHRINK`` slots are live; then the live slots move into a pool
    that much smaller, which runs the longest rays to their end (tail iterations cost in
    proportion to the pool, not to the rays still live)."""
    npix = out.shape[0]  # a slot's rid == this: free
    body = lambda st: iteration(st, rays, queue, m, cfg)  # noqa: E731
    small = pool_size(slots // TAIL_SHRINK) if slots > POOL_QUANTUM else slots
    live = lambda p: jnp.sum(p.rid < npix, dtype=jnp.int32)  # noqa: E731
    state = lax.while_loop(
        lambda st: (st[0].qptr < queue.n) | (live(st[0]) > small),
        body,
        prepare(empty_pool(slots, cfg.channels, out), rays, queue, m, cfg),
    )
    if small == slots:
        return state[0].out, state[0].iters
    pool, _ = state
    keep = jnp.argsort(pool.rid >= npix, stable=True)[:small]  # live slots first
    pool = jax.tree.map(lambda v: v[keep] if getattr(v, "shape", ()) == (slots,) else v, pool)
    # The tail pool is small, so its iterations cost little more with longer packets, and
    # its longest rays then finish in fewer of them.  (A packet is a function of the pool
    # state alone, so it is simply located again at the new length.)
    tail = replace(cfg, packet=cfg.packet * TAIL_PACKET)
    body = lambda st: iteration(st, rays, queue, m, tail)  # noqa: E731
    pool, _ = lax.while_loop(
        lambda st: (st[0].qptr < queue.n) | jnp.any(st[0].rid < npix), body, (pool, locate_packet(pool, m, tail))
    )
    return pool.out, pool.iters
