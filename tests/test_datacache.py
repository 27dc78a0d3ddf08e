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
    assert len(list(cache.glob("x-*.npz"))) == 1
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
    (entry,) = cache.glob("x-*.npz")
    entry.write_bytes(entry.read_bytes()[:20])  # truncated
    got = datacache.cached_array("x", "v1", [src], lambda: np.zeros(5))
    assert np.array_equal(got, np.zeros(5))


def test_off(monkeypatch, tmp_path):
    monkeypatch.setenv(datacache.CACHE_ENV, "off")
    assert datacache.dataset_cache_dir() is None
    assert np.array_equal(datacache.cached_array("x", "v1", [], lambda: np.ones(2)), np.ones(2))


def _entry(cache, tmp_path, arr):
    src = tmp_path / "src.bin"
    src.write_bytes(b"abc")
    datacache.cached_array("x", "v1", [src], lambda: arr)
    (entry,) = cache.glob("x-*.npz")
    return src, entry


@pytest.mark.parametrize(
    "damage", ["empty", "npy of another shape", "npz without meta", "other key", "flipped byte", "not an archive"]
)
def test_every_damaged_or_replaced_entry_is_rebuilt(cache, tmp_path, damage):
    """An entry must be the one made for its key: shape, dtype, checksum and key are checked
    (an empty entry raised EOFError; a valid .npy of the wrong shape was used as it was)."""
    good = np.arange(64 * 4, dtype=np.uint8).reshape(8, 8, 4)
    src, entry = _entry(cache, tmp_path, good)
    if damage == "empty":
        entry.write_bytes(b"")
    elif damage == "npy of another shape":
        with open(entry, "wb") as f:
            np.save(f, good[:4])
    elif damage == "npz without meta":
        with open(entry, "wb") as f:
            np.savez(f, data=good[:4])
    elif damage == "other key":  # another entry's file copied onto this one's name
        datacache.cached_array("y", "v1", [src], lambda: good[:4])
        (other,) = cache.glob("y-*.npz")
        entry.write_bytes(other.read_bytes())
    elif damage == "flipped byte":
        b = bytearray(entry.read_bytes())
        b[-300] ^= 0xFF  # inside the stored array (the archive is uncompressed)
        entry.write_bytes(bytes(b))
    else:
        entry.write_text("hello")
    calls = []
    got = datacache.cached_array("x", "v1", [src], lambda: calls.append(1) or good)
    assert calls == [1] and got.shape == good.shape and np.array_equal(got, good)
    again = datacache.cached_array("x", "v1", [src], lambda: calls.append(1) or good)
    assert calls == [1] and np.array_equal(again, good)  # the rebuilt entry replaced the damaged one


def test_an_entry_of_another_shape_than_the_caller_needs_is_rebuilt(cache, tmp_path):
    src = tmp_path / "src.bin"
    src.write_bytes(b"abc")
    datacache.cached_array("x", "v1", [src], lambda: np.zeros((2, 3)))
    got = datacache.cached_array("x", "v1", [src], lambda: np.ones((4, 3)), shape=(4, 3))
    assert got.shape == (4, 3)
