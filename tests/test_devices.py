"""Importing volren has no side effect on XLA; use_cpu_devices asks for devices explicitly."""

import os
import subprocess
import sys

import pytest

from volren import devices


def _run(code: str, env_extra=None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", devices.ENV)}
    env.update(env_extra or {})
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)


def test_import_leaves_xla_flags_alone():
    r = _run("import os, volren; print(repr(os.environ.get('XLA_FLAGS'))); import jax; print(len(jax.devices()))")
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["None", "1"]


def test_use_cpu_devices_before_jax_starts():
    r = _run("import volren; volren.use_cpu_devices(3); import jax; print(len(jax.devices()))")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "3"


def test_use_cpu_devices_replaces_a_count_already_in_xla_flags():
    r = _run(
        "import os, volren; volren.use_cpu_devices(2); print(os.environ['XLA_FLAGS'])",
        {"XLA_FLAGS": "--xla_force_host_platform_device_count=5 --xla_cpu_enable_fast_math=false"},
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["--xla_cpu_enable_fast_math=false", "--xla_force_host_platform_device_count=2"]


def test_use_cpu_devices_too_late_warns():
    r = _run("import warnings, volren, jax; jax.devices(); warnings.simplefilter('error'); volren.use_cpu_devices(4)")
    assert r.returncode != 0 and "came after JAX started its backends" in r.stderr


@pytest.mark.parametrize("value", ["abc", "-1", "0", "2.5"])
def test_bad_environment_count_is_a_clear_error(value, monkeypatch):
    monkeypatch.setenv(devices.ENV, value)
    with pytest.raises(ValueError, match=devices.ENV):
        devices.default_count()


@pytest.mark.parametrize("n", [0, -2, 1.5, True, "2"])
def test_bad_count_argument(n):
    with pytest.raises(ValueError, match="positive integer"):
        devices.use_cpu_devices(n)


def test_compilation_cache_dir(monkeypatch, tmp_path):
    from volren.devices import compilation_cache_dir

    for off in ("off", "0", "", "no"):
        monkeypatch.setenv("VOLREN_CACHE_DIR", off)
        assert compilation_cache_dir() is None
    monkeypatch.setenv("VOLREN_CACHE_DIR", str(tmp_path / "c"))
    assert compilation_cache_dir() == tmp_path / "c"
    monkeypatch.delenv("VOLREN_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compilation_cache_dir() == tmp_path / "xdg" / "volren" / "jax"


def test_compilation_cache_fills_in_a_fresh_process(tmp_path):
    import subprocess
    import sys

    code = (
        "import volren, jax, jax.numpy as jnp\n"
        "print(volren.use_compilation_cache())\n"
        "jax.jit(lambda x: jnp.sin(x) * 2 + 1)(jnp.arange(5.0)).block_until_ready()\n"
    )
    env = dict(os.environ, VOLREN_CACHE_DIR=str(tmp_path / "cache"))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == str(tmp_path / "cache")
    assert any((tmp_path / "cache").iterdir())
