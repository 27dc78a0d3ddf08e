"""The on-disk cache of derived data sets (volren.datacache)."""

import os

import numpy as np
import pytest

from volren import datacache


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv(datacache.CACHE_ENV, str(tmp_path / "cache"))
    return tmp_path / "cache"


def test_builds_once_then_reads(cache, tmp_path):
    src = tmp_path / "src.bin"
    src.write_bytes(b"abc")
    calls = []

    def build():
        calls.append(1)
        return np.arange(12, dtype=np.uint8).reshape(3, 4)

    a = datacache.cached_array("x", "v1", [src], build)
    b = datacache.cached_array("x", "v1", [src], build)
    assert len(calls) == 1 and a.dtype == b.dtype and np.array_equal(a, b)
    assert len(list(cache.glob("x-*.npy"))) == 1
    assert not list(cache.glob(".*tmp*"))  # written atomically, no temporary left


def test_changed_source_or_version_is_a_new_entry(cache, tmp_path):
    src = tmp_path / "src.bin"
    src.write_bytes(b"abc")
    n = []
    build = lambda: np.full(3, len(n.append(0) or n), np.int32)  # noqa: E731  counts builds
    datacache.cached_array("x", "v1", [src], build)
    datacache.cached_array("x", "v2", [src], build)
    src.write_bytes(b"abcd")
    os.utime(src, ns=(1, 1))
    datacache.cached_array("x", "v1", [src], build)
    assert len(n) == 3


def test_damaged_entry_is_rebuilt(cache, tmp_path):
    src = tmp_path / "src.bin"
    src.write_bytes(b"abc")
    datacache.cached_array("x", "v1", [src], lambda: np.ones(5))
    (entry,) = cache.glob("x-*.npy")
    entry.write_bytes(entry.read_bytes()[:20])  # truncated
    got = datacache.cached_array("x", "v1", [src], lambda: np.zeros(5))
    assert np.array_equal(got, np.zeros(5))


def test_off(monkeypatch, tmp_path):
    monkeypatch.setenv(datacache.CACHE_ENV, "off")
    assert datacache.dataset_cache_dir() is None
    assert np.array_equal(datacache.cached_array("x", "v1", [], lambda: np.ones(2)), np.ones(2))
