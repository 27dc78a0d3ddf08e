"""The adaptive frame as one ray queue per device, the corner dependencies resolved inside it.

:func:`render_adaptive_frame` traces every refinement level of adaptive image sampling in
one loop per device.  The queue starts with the corners of the top level's regions (side
``wmax``); from time to time a *round* (:func:`decide`) looks at the device's regions whose
four corner rays have all finished, decides which split (the colour rule of
:class:`volren.kernels.SplitRule`) and appends the new corners of their children (the
centre and edge midpoints not traced yet) to the same queue, so the pool keeps running
while finer levels are still being discovered: it never drains between levels, and no
device waits for another (each owns whole bands of tile rows with a halo row,
:mod:`volren.kernels.bands`; no collective at all).

Set-up only for the rays that enter the queue: a ray's start, direction and clipped sample
range are computed when it is appended, in chunks of :data:`volren.kernels.types.SETUP_CHUNK`, and stored at its
queue position; pixels the frame never traces cost nothing but the final fill (on the
host).

Two pools (:func:`_run`): ``Config.slots`` rays at ``Config.packet`` samples an iteration
while the queue holds work for them, ``1/TAIL_SHRINK`` of that at ``TAIL_PACKET`` times
longer packets while it does not (the waits of the dependent levels and the longest rays'
tail): an iteration costs in proportion to its slots, not to its live rays.  The inner
loop marches one pool until a round is due; the outer loop runs the round and picks the
pool for what is left, moving the live rays into it.  A round is due when at least
``1/EXPAND_IDLE`` of the slots would idle and ``1/EXPAND_NEW`` of a pool's worth of rays
finished since the last one, or when the pool is about to shrink or run dry.

Which rays are traced, their values and the splits depend only on traced values, never on
when a round runs, which pool or device traced a ray, or in what order: the frame is the
same as :func:`volren.adaptive.render_adaptive_levels`' (tested), and ``view.tile_order``
does not apply (rays enter in pixel order, chunk by chunk).

Static: :class:`volren.kernels.Config` (``wmax``, ``band_tiles``, ``slots``, ``packet``);
traced: the view and the rule.
"""

from __future__ import annotations

from dataclasses import replace
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .bands import Bands, bands, default_band_tiles
from .layout import _device, _on_devices, prefix_count
from .march import (
    Frustum,
    Pool,
    empty_pool,
    frustum,
    locate_packet,
    march_constants,
    pre_leap,
    setup_rays,
    step,
    take_rays,
)
from .nonadaptive import _rgba
from .splits import LayoutArrays, chunk_size, decide, examined, gather_list, list_size, want_points
from .types import (
    POOL_QUANTUM,
    ROW_EARLY,
    TAIL_PACKET,
    TAIL_SHRINK,
    AdaptiveOutput,
    Config,
    March,
    Packet,
    SceneArrays,
    SplitRule,
    View,
    f32,
    pool_size,
)

# A round of split decisions runs once 1/EXPAND_IDLE of the slots would idle ...
EXPAND_IDLE = 8
# ... and 1/EXPAND_NEW of a pool's worth of rays finished since the last round (or when the
# pool is about to shrink or run dry).  A round costs about a millisecond on XLA:CPU (its
# ~500 operations), an iteration a few tenths: rounds are kept few (bench/README.md).
EXPAND_NEW = 1
# outputs that are rows of each device's own layout (concatenated over devices)
ADAPTIVE_LOCAL = ("counters", "rgba", "traced", "hit", "tile_sums", "regions", "splits", "iterations", "rounds")


def layout_of(cfg: Config) -> Bands:
    """The band layout of an adaptive kernel's configuration."""
    k = cfg.band_tiles or default_band_tiles(cfg.height, cfg.tile, cfg.n_dev)
    return bands(cfg.width, cfg.height, cfg.tile, cfg.n_dev, k, cfg.wmax)


class Work(NamedTuple):
    """The adaptive loop's own state beside the pool (Q = n_local + a set-up chunk queue
    entries: every wanted pixel enters the queue once)."""

    qpix: jax.Array  # int32 (Q,) the queued ray's local pixel (every wanted pixel, once)
    qhit: jax.Array  # bool (Q,) it meets the volume box
    qo: tuple[jax.Array, ...]  # 3 x float32 (Q,) its start
    qd: tuple[jax.Array, ...]  # 3 x float32 (Q,) its direction
    qk0: jax.Array  # int32 (Q,) its first sample
    qk1: jax.Array  # int32 (Q,) its last sample
    qn: jax.Array  # int32 () entries in the queue (the pool's qptr: entries taken)
    decided: tuple[jax.Array, ...]  # per level but the last: bool (NB, RY, RX) regions whose split is decided
    split: tuple[jax.Array, ...]  # per level but the last: bool (NB, RY, RX) regions that split
    since: jax.Array  # int32 () rays finished since the last round
    rounds: jax.Array  # int32 () rounds of split decisions


# What a round reads: (rule, band layout (splits.LayoutArrays), pixels, view, frustum).
RoundContext = tuple[SplitRule, LayoutArrays, jax.Array, View, Frustum]
# The outer loop's state in _run: (rows, big pool, its packet, small pool, its packet, work,
# the big pool runs, iterations); the pools without their rows (out=None).
RunState = tuple[jax.Array, Pool, Packet, Pool, Packet, Work, jax.Array, jax.Array]


def enqueue(work: Work, idx: jax.Array, n: jax.Array, pixel: jax.Array, view: View, fr: Frustum, cfg: Config) -> Work:
    """Append the local pixels ``idx[:n]`` (int32 (M,), M a multiple of the chunk) to the
    queue, set up chunk by chunk: each chunk sorted (neighbouring slots then trace
    neighbouring rays, whose samples gather neighbouring voxels: in the order of the list,
    group by group, the gathers cost ~40% more) and written at the queue's end as it is.

    A ray that can meet no occupied block enters the queue with an empty sample range
    (``k1 = -1``): the pool retires it in its first iteration with zero colour and
    counters, as if it had never been traced (cheaper than keeping it out: a scatter per
    array)."""
    ch = chunk_size(idx.shape[0])
    lane = jnp.arange(ch, dtype=jnp.int32)
    n_local = pixel.shape[0]

    def chunk(c: jax.Array, w: Work) -> Work:
        valid = c * ch + lane < n
        sl = jnp.sort(jnp.where(valid, lax.dynamic_slice_in_dim(idx, c * ch, ch), n_local))
        pix = jnp.where(valid, pixel[jnp.minimum(sl, n_local - 1)], cfg.npix)
        start, direc, k0, k1, hit, pix_tile = setup_rays(pix, view, fr, cfg)
        cand = hit & fr.sees[pix_tile] & (k0 <= k1) & view.tile_mask[pix_tile]
        put = lambda q, v: lax.dynamic_update_slice_in_dim(q, v, w.qn, 0)  # noqa: E731
        return w._replace(
            qpix=put(w.qpix, sl),
            qhit=put(w.qhit, hit & valid),
            qo=tuple(put(q, v) for q, v in zip(w.qo, start)),
            qd=tuple(put(q, v) for q, v in zip(w.qd, direc)),
            qk0=put(w.qk0, k0),
            qk1=put(w.qk1, jnp.where(cand, k1, -1)),
            qn=w.qn + jnp.minimum(n - c * ch, ch),
        )

    return lax.fori_loop(0, (n + ch - 1) // ch, chunk, work)


def expand(out: jax.Array, work: Work, ctx: RoundContext, cfg: Config) -> Work:
    """A round (:func:`decide`), its new corners appended to the queue (:func:`enqueue`)."""
    rule, layout, pixel, view, fr = ctx
    decided, split, idx, n = decide(out, (work.decided, work.split), work.rounds, rule, layout, cfg)
    work = work._replace(decided=decided, split=split, since=jnp.int32(0), rounds=work.rounds + 1)
    return enqueue(work, idx, n, pixel, view, fr, cfg)


def refill(pool: Pool, work: Work) -> Pool:
    """Free slots take the next queue entries (in slot order), their state reset
    (:func:`volren.kernels.refill`, with the rays' set-up read from the queue)."""
    npix = pool.out.shape[0]
    free = pool.rid >= npix
    qi = pool.qptr + prefix_count(free) - 1
    take = free & (qi < work.qn)
    at = jnp.minimum(qi, work.qpix.shape[0] - 1)
    get = lambda a: a.at[at].get(mode="promise_in_bounds")  # noqa: E731
    pool = take_rays(
        pool, take, get(work.qpix), get(work.qk0), get(work.qk1), [get(q) for q in work.qo], [get(q) for q in work.qd]
    )
    return lax.optimization_barrier(pool)


def _prepare(pool: Pool, work: Work, m: March, cfg: Config) -> tuple[Pool, Packet]:
    pool = refill(pool, work)
    for _ in range(cfg.pre_leaps):
        pool = pre_leap(pool, m, cfg)
    return pool, locate_packet(pool, m, cfg)


def _live(pool: Pool) -> jax.Array:
    return jnp.sum(pool.rid < pool.out.shape[0], dtype=jnp.int32)


def _march(st: tuple[Pool, Packet, Work], m: March, cfg: Config) -> tuple[Pool, Packet, Work]:
    """One iteration of a pool (:func:`volren.kernels.march.step`), refilled from the queue."""
    pool, pk, work = st
    pool, done = step(pool, pk, m, cfg)
    work = work._replace(since=work.since + jnp.sum(done, dtype=jnp.int32))
    return (*_prepare(pool, work, m, cfg), work)


def _more(pool: Pool, work: Work) -> jax.Array:
    return (work.qn > pool.qptr) | (_live(pool) > 0)


def _due(pool: Pool, work: Work, exit_live: int) -> jax.Array:
    """A round is due: the pool is short of work and enough rays finished since the last
    one, or the queue is empty and at most ``exit_live`` slots are live, with rays
    finished since."""
    slots = pool.rid.shape[0]
    live = _live(pool)
    left = work.qn - pool.qptr
    short = (slots - live - left) * EXPAND_IDLE >= slots
    enough = work.since * EXPAND_NEW >= slots
    ending = (left == 0) & (live <= exit_live)
    return (work.since > 0) & ((short & enough) | ending)


def _moved(src: Pool, dst: Pool) -> Pool:
    """``dst`` (empty) holding the live slots of ``src`` (at most as many as ``dst`` has
    slots), the queue pointer and iteration count of ``src``."""
    ns, nd = src.rid.shape[0], dst.rid.shape[0]
    if nd < ns:
        # the live slots first, in order (a running count: an argsort took ~0.2 ms a round)
        live = src.rid < src.out.shape[0]
        keep = (
            jnp.zeros(nd, jnp.int32)
            .at[jnp.where(live, prefix_count(live) - 1, nd)]
            .set(jnp.arange(ns, dtype=jnp.int32), mode="drop")
        )
        taken = jnp.arange(nd) < jnp.sum(live, dtype=jnp.int32)
        slot = lambda s, d: jnp.where(taken, s[keep], d)  # noqa: E731
    else:
        slot = lambda s, d: jnp.concatenate([s, d[ns:]])  # noqa: E731
    moved = jax.tree.map(lambda s, d: slot(s, d) if getattr(s, "shape", ()) == (ns,) else d, src, dst)
    return moved._replace(qptr=src.qptr, iters=src.iters, out=src.out)


def _run(
    out: jax.Array, work: Work, m: March, cfg: Config, ctx: RoundContext, slots: int
) -> tuple[jax.Array, Work, jax.Array]:
    """March the queue to its end with two pools: ``slots`` rays at ``cfg.packet`` samples
    an iteration while the queue holds enough work for them, and ``slots /
    TAIL_SHRINK`` rays at ``TAIL_PACKET`` times longer packets while it does not (the
    dependent levels' waits and the longest rays' tail: an iteration costs in proportion
    to its slots, not to its live rays).  Between runs of a pool, a round of split
    decisions (:func:`expand`) and the choice of pool for what is left.  Returns ``(out,
    work, iterations)``."""
    small = pool_size(slots // TAIL_SHRINK) if slots > POOL_QUANTUM else slots
    tail = replace(cfg, packet=cfg.packet * TAIL_PACKET)
    expands = len(ctx[1][0]) > 0  # (wmax 1: one level, nothing splits)
    big0 = empty_pool(slots, cfg.channels, out)
    small0 = empty_pool(small, cfg.channels, out)
    strip = lambda p: p._replace(out=None)  # noqa: E731  (the rows travel apart, once)

    def inner(
        pool: Pool, pk: Packet, work: Work, out: jax.Array, active: jax.Array, c: Config, exit_live: int
    ) -> tuple[Pool, Packet, Work, jax.Array]:
        st = (pool._replace(out=out), pk, work)
        go = lambda s: active & _more(s[0], s[2]) & ~(expands & _due(s[0], s[2], exit_live))  # noqa: E731
        pool, pk, work = lax.while_loop(go, lambda s: _march(s, m, c), st)
        return strip(pool), pk, work, pool.out

    def body(state: RunState) -> RunState:
        out, big, bpk, sml, spk, work, use_big, iters = state
        big, bpk, work, out = inner(big, bpk, work, out, use_big, cfg, small)
        sml, spk, work, out = inner(sml, spk, work, out, ~use_big, tail, 0)
        if expands:
            work = expand(out, work, ctx, cfg)
        iters = iters + big.iters + sml.iters
        big, sml = big._replace(out=out, iters=jnp.int32(0)), sml._replace(out=out, iters=jnp.int32(0))
        live = jnp.where(use_big, _live(big), _live(sml))
        qptr = jnp.where(use_big, big.qptr, sml.qptr)
        want_big = (work.qn - qptr) + live > small
        # the pool for what is left holds the live rays of the one that ran (the other one
        # stays empty); only it is refilled.  (Under conditionals: a round's operations,
        # not its array sizes, are its cost on XLA:CPU.)
        withrows = lambda p: p._replace(out=out)  # noqa: E731

        def switch(b: Pool, s: Pool) -> tuple[Pool, Pool]:
            b, s = withrows(b), withrows(s)
            return lax.cond(
                use_big,
                lambda: (strip(big0._replace(qptr=b.qptr)), strip(_moved(b, s))),
                lambda: (strip(_moved(s, b)), strip(small0._replace(qptr=s.qptr))),
            )

        big, sml = lax.cond(want_big != use_big, switch, lambda b, s: (b, s), strip(big), strip(sml))

        def refill_big(b: Pool, s: Pool) -> tuple[Pool, Packet, Pool, Packet]:
            b, pk = _prepare(withrows(b), work, m, cfg)
            return strip(b), pk, s, spk

        def refill_small(b: Pool, s: Pool) -> tuple[Pool, Packet, Pool, Packet]:
            s, pk = _prepare(withrows(s), work, m, tail)
            return b, bpk, strip(s), pk

        big, bpk, sml, spk = lax.cond(want_big, refill_big, refill_small, big, sml)
        return out, big, bpk, sml, spk, work, want_big, iters

    big, bpk = _prepare(big0, work, m, cfg)
    sml, spk = small0, locate_packet(small0, m, tail)
    state = (big.out, strip(big), bpk, strip(sml), spk, work, jnp.asarray(True), jnp.int32(0))

    def cond(s: RunState) -> jax.Array:
        out, big, _, sml, _, work, use_big, _ = s
        live = jnp.where(use_big, _live(big._replace(out=out)), _live(sml._replace(out=out)))
        qptr = jnp.where(use_big, big.qptr, sml.qptr)
        return (work.qn > qptr) | (live > 0) | (expands & (work.since > 0))

    out, big, _, sml, _, work, _, iters = lax.while_loop(cond, body, state)
    return out, work, iters + big.iters + sml.iters


@partial(jax.jit, static_argnames=("cfg",))
def render_adaptive_frame(scene: SceneArrays, view: View, rule: SplitRule, cfg: Config) -> AdaptiveOutput:
    """Adaptive image sampling in one call: one ray queue per device (module docstring).

    With ``cfg.n_dev > 1`` device ``d`` owns the bands ``g % n_dev == d`` of
    :func:`layout_of` (each with its halo row) and refines them alone: no collective.

    Returns an :class:`~volren.kernels.types.AdaptiveOutput` (rows of the devices' band
    layouts concatenated; :meth:`volren.kernels.bands.Bands.owner_index` and ``halo_index``
    put them in image order).
    """
    return _on_devices(_adaptive, (scene, view, rule), cfg, ADAPTIVE_LOCAL)


def _adaptive(scene: SceneArrays, view: View, rule: SplitRule, *, cfg: Config, part: int | None) -> AdaptiveOutput:
    """The body of :func:`render_adaptive_frame` (``part``: devices sharing it, or None)."""
    bd = layout_of(cfg)
    dev = _device(part)
    n_local = bd.n_local
    pixel = jnp.asarray(bd.pixel)[dev]
    fr = frustum(scene, view, cfg)
    m = march_constants(scene, view)
    levels = bd.levels
    # per level but the last: its regions, their corners and their children's new corners
    points = tuple(jnp.asarray(p)[dev] for p in want_points(bd))
    layout = (
        [
            tuple(jnp.asarray(getattr(lv, k))[dev] for k in ("regions", "corners", "mid_v", "mid_h", "centre"))
            for lv in levels[:-1]
        ],
        points,
    )
    zeros_like_regions = [jnp.zeros(lv.regions.shape[1:], bool) for lv in levels]
    q = n_local + chunk_size(n_local)  # (a chunk is written whole at the queue's end)
    z = lambda dt: jnp.zeros(q, dt)  # noqa: E731
    work = Work(
        qpix=z(jnp.int32),
        qhit=z(bool),
        qo=(z(f32),) * 3,
        qd=(z(f32),) * 3,
        qk0=z(jnp.int32),
        qk1=z(jnp.int32),
        qn=jnp.int32(0),
        decided=tuple(zeros_like_regions[:-1]),
        split=tuple(zeros_like_regions[:-1]),
        since=jnp.int32(0),
        rounds=jnp.int32(0),
    )
    top = jnp.asarray(levels[0].corners)[dev].reshape(-1)
    idx, n = gather_list([(top < n_local, top)], list_size(top.shape[0]), n_local)
    work = enqueue(work, idx, n, pixel, view, fr, cfg)
    out = jnp.zeros((n_local, 8), f32).at[:, ROW_EARLY].set(-1.0)  # >= 0 there: the ray is finished

    ctx = (rule, layout, pixel, view, fr)
    out, work, iters = _run(out, work, m, cfg, ctx, cfg.slots)
    counters = jnp.concatenate([out[:, 4:ROW_EARLY], jnp.maximum(out[:, ROW_EARLY, None], 0.0)], axis=1).astype(
        jnp.int32
    )
    rgba = _rgba(out, view)
    # every queue entry is a traced pixel (entries past qn hold n_local: dropped)
    put = jnp.where(jnp.arange(q) < work.qn, work.qpix, n_local)
    traced = jnp.zeros(n_local, bool).at[put].set(True, mode="drop")
    hit = jnp.zeros(n_local, bool).at[put].set(work.qhit, mode="drop")
    nb, bh, row, t = bd.nb, bd.band_h, bd.row, cfg.tile
    own = lambda a: a.reshape((nb, bh + 1, row) + a.shape[1:])[:, :bh]  # noqa: E731
    per_tile = lambda a: a.reshape((nb, bd.band_tiles, t, bd.tiles_x, t) + a.shape[3:]).sum(axis=(2, 4))  # noqa
    nt = nb * bd.band_tiles * bd.tiles_x
    sums = [per_tile(own(counters)).reshape(nt, 4)]
    sums += [per_tile(own(f.astype(jnp.int32))).reshape(nt, 1) for f in (hit, traced)]
    regions = [jnp.asarray(lv.regions)[dev] for lv in levels]
    pending = [regions[0]] + [examined(s, r) for s, r in zip(work.split, regions[1:])]
    splits = work.split + (jnp.zeros_like(pending[-1]),)
    return AdaptiveOutput(
        counters=counters,
        rgba=rgba,
        traced=traced,
        hit=hit,
        tile_sums=jnp.concatenate(sums, axis=1),
        regions=tuple(pending),
        splits=splits,
        iterations=iters[None],
        rounds=work.rounds[None],
    )


def merge_halo(bd: Bands, traced: np.ndarray, *rows: np.ndarray) -> tuple[np.ndarray, ...]:
    """The devices' rows (``n_dev * n_local``, as returned) -> image order (npix,) each,
    every logical ray once: a pixel traced only as the halo of the band above takes that
    band's row.  Returns ``(traced, rows..., halo_only)`` (``halo_only``: image indices of
    those pixels)."""
    h_rows, h_pix = bd.halo_index()
    t = bd.own_rows(traced)
    extra = np.asarray(traced)[h_rows] & ~t[h_pix]
    src, dst = h_rows[extra], h_pix[extra]
    t[dst] = True
    res = []
    for r in rows:
        r = np.asarray(r)
        img = bd.own_rows(r)
        img[dst] = r[src]
        res.append(img)
    return (t, *res, dst)
