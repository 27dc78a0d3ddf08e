"""volren's own record readers (TileWork.load, AdaptiveTrace.load) against crafted records:
one corrupted field gives a VolrenError naming the file, or a record that loads (issue 21's
property tests, the volren side; dashsim's readers: tests/test_dashsim_records.py)."""

from __future__ import annotations

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from test_dashsim_records import CORRUPTIONS, saved_with_corrupt_field  # noqa: E402
from volren.adaptive import AdaptiveTrace  # noqa: E402
from volren.errors import VolrenError  # noqa: E402
from volren.tilework import TileWork  # noqa: E402

READERS = {"frame": TileWork.load, "trace": AdaptiveTrace.load}


@pytest.fixture(scope="module")
def arrays(records):
    """The session's head-scaleddown4 records as dicts of arrays (without their access
    traces: volren's readers do not read them)."""
    out = {}
    for kind in READERS:
        with np.load(records[kind]) as z:
            out[kind] = {k: z[k] for k in z.files if not k.startswith("acc_")}
    return out


def test_the_valid_records_load(arrays, tmp_path):
    for kind, read in READERS.items():
        np.savez(tmp_path / f"{kind}.npz", **arrays[kind])
        read(tmp_path / f"{kind}.npz")


@settings(max_examples=40)
@given(
    kind=st.sampled_from(sorted(READERS)),
    key_index=st.integers(0, 10**6),
    how=st.sampled_from(CORRUPTIONS),
    seed=st.integers(0, 2**32 - 1),
)
def test_any_corrupt_field_is_refused_or_loads(arrays, tmp_path_factory, kind, key_index, how, seed):
    keys = sorted(arrays[kind])
    path = saved_with_corrupt_field(
        arrays[kind], keys[key_index % len(keys)], how, seed, tmp_path_factory.mktemp("vprop")
    )
    try:
        READERS[kind](path)
    except VolrenError as exc:
        assert str(path) in str(exc) and "\n" not in str(exc).strip()


@pytest.mark.parametrize("kind", sorted(READERS))
def test_a_corrupt_compressed_member_is_one_line_naming_the_file(arrays, tmp_path, kind):
    """A member whose deflate stream is damaged raises zlib.error inside NumPy: the same
    one-line RecordError as any other unreadable record (it was a bare zlib.error)."""
    import struct
    import zipfile

    from volren.errors import RecordError

    path = tmp_path / f"{kind}.npz"
    np.savez_compressed(path, **arrays[kind])
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as zf:
        info = max(zf.infolist(), key=lambda i: i.compress_size)
    n, e = struct.unpack("<HH", data[info.header_offset + 26 : info.header_offset + 30])
    start = info.header_offset + 30 + n + e  # the member's compressed bytes
    data[start : start + 16] = b"\xff" * 16  # (an invalid deflate block type)
    path.write_bytes(bytes(data))
    with pytest.raises(RecordError) as exc:
        READERS[kind](path)
    assert str(path) in str(exc.value) and "\n" not in str(exc.value)
