"""The ray pool's steps (volren.kernels), called on hand-made pools of a few slots.

Each step is a module-level function of named structures, so its effect on a small pool
can be worked out by hand: the packet chain (samples, leaps, early termination, the last
sample), retiring finished rays into output rows, and refilling free slots from the queue.
"""

import jax.numpy as jnp
import numpy as np

from volren import kernels as K

NPIX = 10
CFG = K.Config(
    width=5,
    height=2,
    tile=8,
    slots=3,
    vol_shape=(4, 4, 4),
    top=2,
    coloured=False,
    block_size=8,
    footprint=2,
    pre_leaps=1,
    packet=4,
)


def _march(cutoff=0.95, octree=True):
    z = jnp.zeros(1)
    return K.March(
        packed=z,
        empty_level=z,
        values=z,
        colour_rows=(z, z, z),
        table=z,
        step=jnp.float32(1),
        cutoff=jnp.float32(cutoff),
        use_octree=jnp.bool_(octree),
        clamp_hi=jnp.zeros(3),
        cue_k=jnp.float32(0),
        unit_step=jnp.bool_(True),
        a_max=jnp.float32(1),
    )


def _pool(rid, k, k1):
    p = K.empty_pool(3, 1, jnp.zeros((NPIX, 8), jnp.float32))
    return p._replace(rid=jnp.asarray(rid, jnp.int32), k=jnp.asarray(k, jnp.int32), k1=jnp.asarray(k1, jnp.int32))


def _packet(k, lvl, target):
    """Lanes (K, S) of slots starting at ``k``, with the given verdicts and leap targets."""
    kk = jnp.asarray(k, jnp.int32)[None, :] + jnp.arange(4, dtype=jnp.int32)[:, None]
    zeros = jnp.zeros((4, 3), jnp.float32)
    return K.Packet(
        kk=kk,
        kf=kk.astype(jnp.float32),
        base=jnp.zeros((4, 3), jnp.int32),
        fr=(zeros, zeros, zeros),
        lvl=jnp.asarray(lvl, jnp.int32).T,
        target=jnp.asarray(target, jnp.int32).T,
    )


def _composite(a_s, c_s):
    """Front-to-back compositing of a ray's samples in float32, one after the other."""
    a = c = np.float32(0)
    for x, y in zip(a_s, c_s):
        t = np.float32(1) - a
        c = np.float32(c + np.float32(y * t))
        a = np.float32(a + np.float32(x * t))
    return a, c


def test_packet_chain_by_hand():
    # slot 0: four samples, none past the cutoff; slot 1: sample, leap over lane 2 (an
    # empty level-1 cube: 2 nodes examined), then a sample past the cutoff (stopped early);
    # slot 2: free.
    pool = _pool([4, 7, NPIX], [0, 5, 0], [10, 20, 0])
    pk = _packet(
        [0, 5, 0], lvl=[[-1, -1, -1, -1], [-1, 1, -1, -1], [-1] * 4], target=[[1, 2, 3, 4], [6, 8, 8, 9], [1, 2, 3, 4]]
    )
    a_s = jnp.asarray([[0.5, 0.5, 0.5, 0.5], [0.9, 0.3, 0.7, 0.9], [0.5] * 4], jnp.float32).T
    c_s = [jnp.asarray([[10, 20, 30, 40], [50, 1, 2, 60], [0] * 4], jnp.float32).T]
    out, done, early = K.advance(pool, pk, a_s, c_s, _march(), CFG)
    assert out.k.tolist() == [4, 9, 0]
    assert out.ns.tolist() == [4, 2, 0]
    assert out.nv.tolist() == [4 * 3, 3 + 2 + 3, 0]  # top + 1 per occupied cell, top - L + 1 per leap
    assert out.nk.tolist() == [0, 1, 0]
    assert done.tolist() == [False, True, False] and early.tolist() == [False, True, False]
    for slot, (av, cv) in enumerate([((0.5,) * 4, (10, 20, 30, 40)), ((0.9, 0.9), (50, 60))]):
        a, c = _composite(np.float32(av), np.float32(cv))
        assert out.a[slot] == a and out.c[0][slot] == c
    assert out.a[2] == 0 and out.c[0][2] == 0


def test_chain_stops_at_the_last_sample_and_when_the_octree_is_off():
    pool = _pool([1, 2, 3], [0, 0, 0], [1, 10, 10])
    pk = _packet([0, 0, 0], lvl=[[-1] * 4, [-1] * 4, [-1] * 4], target=[[1, 2, 3, 4]] * 3)
    a_s = jnp.full((4, 3), 0.1, jnp.float32)
    c_s = [jnp.ones((4, 3), jnp.float32)]
    out, done, early = K.advance(pool, pk, a_s, c_s, _march(octree=False), CFG)
    assert out.ns.tolist() == [2, 4, 4] and out.k.tolist() == [2, 4, 4]
    assert done.tolist() == [True, False, False] and not early.any()
    assert out.nv.tolist() == [0, 0, 0]  # no octree: no nodes examined


def test_retire_writes_rows_and_frees_slots():
    pool = _pool([4, 7, NPIX], [3, 9, 0], [10, 20, 0])
    pool = pool._replace(
        a=jnp.asarray([0.5, 0.96, 0], jnp.float32),
        c=(jnp.asarray([12.5, 7, 0], jnp.float32),),
        ns=jnp.asarray([3, 2, 0], jnp.int32),
        nv=jnp.asarray([9, 8, 0], jnp.int32),
        nk=jnp.asarray([0, 1, 0], jnp.int32),
    )
    out = K.retire(pool, jnp.asarray([False, True, False]), jnp.asarray([False, True, False]), CFG)
    assert out.rid.tolist() == [4, NPIX, NPIX] and int(out.iters) == 1
    rows = np.asarray(out.out)
    assert rows[7].tolist() == [7, 7, 7, np.float32(0.96), 2, 8, 1, 1]
    assert not np.delete(rows, 7, axis=0).any()


def test_refill_takes_the_queue_in_slot_order():
    f = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
    ar = jnp.arange(NPIX)
    rays = K.Rays(
        start=(f(ar), f(ar + 100), f(ar + 200)),
        direc=(f(ar * 0 + 1), f(ar * 0), f(ar * 0)),
        k0=jnp.asarray(ar, jnp.int32),
        k1=jnp.asarray(ar + 5, jnp.int32),
        hit=ar >= 0,
        candidate=ar >= 0,
        pixel=jnp.asarray(ar, jnp.int32),
        pix_tile=jnp.zeros(NPIX, jnp.int32),
        tiles_seen=jnp.ones(1, bool),
        overflow=jnp.bool_(False),
    )
    queue = K.Queue(rays=jnp.asarray([6, 2, 9, 0, 0, 0, 0, 0, 0, 0], jnp.int32), n=jnp.int32(3))
    pool = _pool([NPIX, 5, NPIX], [0, 7, 0], [0, 9, 0])._replace(a=f([0.3, 0.4, 0.5]))
    out = K.refill(pool, rays, queue)
    assert out.rid.tolist() == [6, 5, 2] and int(out.qptr) == 2
    assert out.k.tolist() == [6, 7, 2] and out.k1.tolist() == [11, 9, 7]
    assert out.o[1].tolist() == [106, 0, 102] and out.a.tolist() == [0, np.float32(0.4), 0]
    again = K.refill(out._replace(rid=jnp.asarray([NPIX, NPIX, 2], jnp.int32)), rays, queue)
    assert again.rid.tolist() == [9, NPIX, 2] and int(again.qptr) == 3  # the queue ran dry
