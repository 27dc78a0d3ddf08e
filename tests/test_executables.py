"""The kernels' executables kept whole on disk (volren.kernels.executables): a new process
loads them instead of tracing and compiling, gets the same frames bit for bit, and an
entry that is damaged, from another key or not serializable is never used."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import need_data
from volren.kernels import executables


@pytest.fixture
def store(tmp_path, monkeypatch):
    """An empty store in ``tmp_path`` for this test (and nothing loaded in the process)."""
    monkeypatch.setattr(executables, "folder", lambda: tmp_path)
    monkeypatch.setattr(executables, "_loaded", {})
    monkeypatch.setattr(executables, "counts", dict.fromkeys(executables.counts, 0))
    return tmp_path


# (no sort: once a sort has run in a process, XLA:CPU compiles later sorts with a comparator
# that does not serialize; test_a_kernel_that_does_not_serialize... covers that case)
_kernel = jax.jit(lambda x, y: jnp.cumsum(x * y) - jnp.max(x))
ARGS = (np.linspace(3.0, -1.0, 97, dtype=np.float32), np.float32(1.5))


def _forget(store):
    executables._loaded.clear()


def test_a_stored_executable_is_loaded_and_computes_the_same(store):
    want = np.asarray(_kernel(*ARGS))
    np.testing.assert_array_equal(np.asarray(executables.run("k", _kernel, ARGS)), want)
    assert executables.counts == {"loaded": 0, "compiled": 1, "stored": 1, "rejected": 0}
    assert len(list(store.iterdir())) == 1
    np.testing.assert_array_equal(np.asarray(executables.run("k", _kernel, ARGS)), want)  # in memory
    _forget(store)
    np.testing.assert_array_equal(np.asarray(executables.run("k", _kernel, ARGS)), want)  # from disk
    assert executables.counts == {"loaded": 1, "compiled": 1, "stored": 1, "rejected": 0}


def test_other_shapes_and_names_are_other_entries(store):
    executables.run("k", _kernel, ARGS)
    executables.run("k", _kernel, (ARGS[0][:50], ARGS[1]))
    executables.run("other", _kernel, ARGS)
    assert executables.counts["compiled"] == 3 and len(list(store.iterdir())) == 3


@pytest.mark.parametrize("damage", ["truncate", "garbage", "empty", "other key"])
def test_a_damaged_entry_is_compiled_again_and_replaced(store, damage):
    want = np.asarray(_kernel(*ARGS))
    executables.run("k", _kernel, ARGS)
    [entry] = list(store.iterdir())
    data = entry.read_bytes()
    if damage == "truncate":
        entry.write_bytes(data[: len(data) // 2])
    elif damage == "garbage":
        entry.write_bytes(data[:-100] + bytes(100))
    elif damage == "empty":
        entry.write_bytes(b"")
    else:  # another key's text inside the same file name
        i = data.index(b"'k'")
        entry.write_bytes(data[:i] + b"'q'" + data[i + 3 :])
    _forget(store)
    np.testing.assert_array_equal(np.asarray(executables.run("k", _kernel, ARGS)), want)
    assert executables.counts["compiled"] == 2 and executables.counts["loaded"] == 0
    _forget(store)
    np.testing.assert_array_equal(np.asarray(executables.run("k", _kernel, ARGS)), want)
    assert executables.counts["loaded"] == 1  # the entry was written again, whole


def test_a_kernel_that_does_not_serialize_is_jitted_from_then_on(store, monkeypatch):
    monkeypatch.setattr(executables, "_serialize", lambda compiled: None)
    want = np.asarray(_kernel(*ARGS))
    np.testing.assert_array_equal(np.asarray(executables.run("k", _kernel, ARGS)), want)
    assert executables.counts == {"loaded": 0, "compiled": 1, "stored": 0, "rejected": 1}
    _forget(store)
    np.testing.assert_array_equal(np.asarray(executables.run("k", _kernel, ARGS)), want)
    assert executables.counts["compiled"] == 1  # the verdict on disk: the plain jitted kernel


def test_no_store_without_the_compilation_cache(monkeypatch):
    monkeypatch.setattr(executables, "folder", lambda: None)
    before = dict(executables.counts)
    np.testing.assert_array_equal(np.asarray(executables.run("k", _kernel, ARGS)), np.asarray(_kernel(*ARGS)))
    assert executables.counts == before


_PROCESS = """
import json, sys, numpy as np, volren
volren.use_cpu_devices(2); volren.use_compilation_cache()
from volren import AdaptiveOptions, orthographic, prepare, render, render_adaptive
from volren.kernels import executables
from volren.volume import dataset
scene = prepare(dataset("head-scaleddown4"))
cam = orthographic(scene.shape, 90, -36)
f, a = render(scene, cam), render_adaptive(scene, cam, adaptive=AdaptiveOptions())
np.savez(sys.argv[1], rgba=f.rgba, counters=np.asarray(f.counters), samples=f.work.samples,
         argba=a.rgba, traced=a.trace.traced, asamples=a.work.samples)
print(json.dumps(executables.counts))
"""


@need_data("head-scaleddown4.den")
def test_a_new_process_loads_the_kernels_and_renders_the_same_frames(tmp_path):
    from volren import AdaptiveOptions, orthographic, prepare, render, render_adaptive
    from volren.volume import dataset

    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env["VOLREN_CACHE_DIR"] = str(tmp_path / "cache")

    def process(i):
        r = subprocess.run(
            [sys.executable, "-c", _PROCESS, str(tmp_path / f"{i}.npz")],
            capture_output=True,
            text=True,
            env=env,
            timeout=600,
        )
        assert r.returncode == 0, r.stderr[-3000:]
        return json.loads(r.stdout.strip().splitlines()[-1])

    first, second = process(0), process(1)
    # the box clip, the frame and the adaptive kernel
    assert first == {"loaded": 0, "compiled": 3, "stored": 3, "rejected": 0}
    assert second == {"loaded": 3, "compiled": 0, "stored": 0, "rejected": 0}
    scene = prepare(dataset("head-scaleddown4"))  # and this process, without the store
    cam = orthographic(scene.shape, 90, -36)
    f, a = render(scene, cam), render_adaptive(scene, cam, adaptive=AdaptiveOptions())
    here = dict(
        rgba=f.rgba,
        counters=np.asarray(f.counters),
        samples=f.work.samples,
        argba=a.rgba,
        traced=a.trace.traced,
        asamples=a.work.samples,
    )
    for i in range(2):
        with np.load(tmp_path / f"{i}.npz") as got:
            for k, v in here.items():
                np.testing.assert_array_equal(got[k], v, err_msg=f"process {i}: {k}")
