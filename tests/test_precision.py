"""GPU-safe arithmetic: the matrix products behind the kernels' counts, ranks and block clip
ask for float32 precision, so TF32 cannot change them.

At JAX's default precision recent NVIDIA GPUs compute float32 matmuls in TF32 (operands
rounded to a 10-bit mantissa).  The CPU never does, so :func:`tf32_matmuls` emulates it:
under ``jax.default_matmul_precision("tensorfloat32")`` (which also keys JAX's trace caches
apart, so nothing traced outside is reused) every ``dot_general`` that does not ask for
``Precision.HIGHEST`` has its float32 operands rounded to TF32 first.
"""

import contextlib
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax
from jax._src.lax.lax import dot_general_p

import volren
from conftest import need_data
from volren import kernels as K
from volren.kernels import blocks, layout, march
from volren.kernels.exact import exact_matmul
from volren.rendering import kernel_inputs

HIGHEST = lax.Precision.HIGHEST


def tf32(x):
    """float32 rounded to the nearest TF32 value (ties to even): the 13 low mantissa bits zero."""
    b = lax.bitcast_convert_type(x, jnp.uint32)
    b = (b + jnp.uint32(0xFFF) + ((b >> 13) & jnp.uint32(1))) & jnp.uint32(0xFFFFE000)
    return lax.bitcast_convert_type(b, jnp.float32)


@contextlib.contextmanager
def tf32_matmuls():
    """Trace with TF32 products wherever a ``dot_general`` does not ask for HIGHEST."""
    bind = dot_general_p.bind

    def rounded(lhs, rhs, **params):
        if params.get("precision") != (HIGHEST, HIGHEST) and lhs.dtype == jnp.float32:
            lhs, rhs = tf32(lhs), tf32(rhs.astype(jnp.float32))
        return bind(lhs, rhs, **params)

    dot_general_p.bind = rounded
    try:
        with jax.default_matmul_precision("tensorfloat32"):
            yield
    finally:
        del dot_general_p.bind  # the class's method again


def fresh(f, *static):
    """``jax.jit`` of a new function each call: tests that patch a helper must not reuse a
    trace cached (under the same matmul precision) with the other helper."""
    return jax.jit(lambda *a: f(*a, *static))


def _masks(n):
    rng = np.random.default_rng(n)
    ones = np.ones(n, bool)
    ones[0] = False  # running totals 4,095, 8,191 ...: not TF32 numbers
    return [rng.random(n) < 0.5, rng.random(n) < 0.97, ones]


def test_emulation_rounds_default_products_only():
    x = jnp.asarray([[1.0 + 2.0**-12]], jnp.float32)
    with tf32_matmuls():
        plain = fresh(lambda a: a @ a)(x)
        exact = fresh(exact_matmul)(x, x)
    assert float(plain[0, 0]) == 1.0 and exact[0, 0] == np.float32(x[0, 0]) * np.float32(x[0, 0]) > 1.0


@pytest.mark.parametrize("n", [4096, 8192])
def test_tf32_breaks_a_plain_triangular_prefix_count(n, monkeypatch):
    """The emulation can fail the test: the same blocked count with default-precision
    products is exact up to 4,096 elements; from 8,192 on it is wrong once a block of
    4,096 holds an odd count above 2,048 (TF32 holds 11 significant bits)."""
    monkeypatch.setattr(layout, "exact_matmul", jnp.matmul)
    with tf32_matmuls():
        got = [np.asarray(fresh(K.prefix_count)(jnp.asarray(m))) for m in _masks(n)]
    ok = [np.array_equal(g, np.cumsum(m)) for g, m in zip(got, _masks(n))]
    assert all(ok) if n <= 4096 else not ok[-1]  # the last mask's first block counts 4,095


@pytest.mark.parametrize("n", [8192, 16384, 70001, 1 << 20])
def test_prefix_count_and_compact_are_exact_under_tf32(n):
    with tf32_matmuls():
        count = fresh(K.prefix_count)
        comp = fresh(K.compact, -1)
        for m in _masks(n):
            assert np.array_equal(np.asarray(count(jnp.asarray(m))), np.cumsum(m))
            values = np.arange(n, dtype=np.int32)
            out, k = comp(jnp.asarray(m), jnp.asarray(values))
            want = np.concatenate([values[m], np.full(n - m.sum(), -1, np.int32)])
            assert int(k) == m.sum() and np.array_equal(np.asarray(out), want)


def _default_precision(a, b, xp=jnp):
    """``exact_matmul``'s signature at JAX's default precision (TF32 where enabled)."""
    return jnp.matmul(a, b)


def _frame_rays(scene, cam):
    k = kernel_inputs(scene, cam, volren.RenderOptions(tile=8))
    fr = fresh(march.frustum, k.cfg)(k.scene, k.view)
    rays = fresh(march.frame_rays, k.cfg)(k.scene, k.view)
    return {
        "kmin": fr.kmin,
        "kmax": fr.kmax,
        "overflow": fr.overflow,
        "k0": rays.k0,
        "k1": rays.k1,
        "candidate": rays.candidate,
        "tiles_seen": rays.tiles_seen,
    }


def _differ(a, b):
    return [k for k in a if np.asarray(a[k]).tobytes() != np.asarray(b[k]).tobytes()]


@need_data("head-scaleddown2.den")
@pytest.mark.parametrize("angles", [(90.0, -36.0), (63.0, 20.0)])
def test_block_clip_is_unchanged_under_tf32(head2_cref, angles, monkeypatch):
    """Every ray's sample range after the block clip (which blocks it can enter), each
    tile's range and the tiles that see a block are bit-identical with TF32 products;
    with default-precision products instead they are not (the emulation bites)."""
    cam = volren.orthographic(head2_cref.shape, *angles)
    ref = _frame_rays(head2_cref, cam)
    with tf32_matmuls():
        assert _differ(ref, _frame_rays(head2_cref, cam)) == []
        monkeypatch.setattr(blocks, "exact_matmul", _default_precision)
        assert {"kmin", "k0"} <= set(_differ(ref, _frame_rays(head2_cref, cam)))


def _dots(jaxpr):
    """Every dot_general equation in ``jaxpr`` and the jaxprs nested in its equations."""
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "dot_general":
            yield eqn
        for p in eqn.params.values():
            for sub in p if isinstance(p, (tuple, list)) else (p,):
                sub = getattr(sub, "jaxpr", sub)  # a ClosedJaxpr's own jaxpr
                if hasattr(sub, "eqns"):
                    yield from _dots(sub)


def _inexact(eqn):
    """A float product that does not ask for float32 precision (TF32 on a GPU)."""
    floats = any(jnp.issubdtype(v.aval.dtype, jnp.floating) for v in eqn.invars)
    return floats and eqn.params["precision"] != (HIGHEST, HIGHEST)


@need_data("head-scaleddown2.den")
def test_every_kernel_product_asks_for_float32(head2_cref, monkeypatch):
    """The traced kernels (nonadaptive and adaptive, orthographic and perspective) hold no
    float product at default precision: a new matmul anywhere in them must say HIGHEST."""
    seen = []
    orig = K.render_adaptive_frame

    class Seen(Exception):
        pass

    def spy(scene, view, rule, cfg):  # the adaptive frame's kernel inputs, as render_adaptive builds them
        seen.append((scene, view, rule, cfg))
        raise Seen

    monkeypatch.setattr(K, "render_adaptive_frame", spy)
    with pytest.raises(Seen):
        volren.render_adaptive(
            head2_cref, volren.orthographic(head2_cref.shape, 90.0, -36.0), volren.RenderOptions(tile=8)
        )
    scene, view, rule, cfg = seen[0]
    jaxprs = [jax.make_jaxpr(partial(orig, cfg=cfg))(scene, view, rule)]
    n = np.asarray(head2_cref.shape, float)
    for cam in (
        volren.orthographic(head2_cref.shape, 90.0, -36.0),
        volren.camera.look_at(head2_cref.shape, eye=(n - 1) / 2 + np.array([0, -2.5 * n[0], 0]), size=32, fov=35),
    ):
        k = kernel_inputs(head2_cref, cam, volren.RenderOptions(tile=8))
        jaxprs.append(jax.make_jaxpr(partial(K.render_frame, cfg=k.cfg))(k.scene, k.view, k.pixel_mask))
    dots = [e for j in jaxprs for e in _dots(j.jaxpr)]
    assert dots  # the walk reaches the kernels' products (prefix counts, block projection)
    assert [str(e) for e in dots if _inexact(e)] == []
    # the check bites: the block projection's 5 products at default precision fail it
    # (traced from the unjitted function: a cached trace of the kernel would hide the patch)
    monkeypatch.setattr(blocks, "exact_matmul", _default_precision)
    plain = jax.make_jaxpr(partial(K.render_frame.__wrapped__, cfg=k.cfg))(k.scene, k.view, k.pixel_mask)
    assert sum(map(_inexact, _dots(plain.jaxpr))) == 5
