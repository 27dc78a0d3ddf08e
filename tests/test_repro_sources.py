"""The records' cache key (``repro.records.source_hash``) covers all the source that makes a
record, and nothing that only reads or reports one.

Each test hashes a copy of the tree's three packages, changes one byte of one file and
hashes again: a change to the record contract in dashsim (its schema, the TileWork reader
volren's writer shares), to the kernel or to the record maker must give a new key (the
report renders its records again); a change to the simulator, the command line or the
report's text must not (the records on disk stay valid).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from repro.records import record_sources, source_hash

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def tree(tmp_path):
    for pkg in ("volren", "dashsim", "repro"):
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    return tmp_path


def _hash(root: Path) -> str:
    return source_hash.__wrapped__(root)  # not the cached value: the files change under it


def _touch(path: Path) -> None:
    """Change one byte: a comment's last character (the module still imports)."""
    data = path.read_bytes()
    path.write_bytes(data + b"#")


@pytest.mark.parametrize(
    "name",
    [
        "dashsim/schema.py",
        "dashsim/work.py",
        "dashsim/accesses.py",
        "dashsim/files.py",
        "volren/kernels/march.py",
        "volren/access_trace.py",
        "repro/records.py",
        "repro/setting.py",
    ],
)
def test_a_change_to_record_making_source_changes_the_key(tree, name):
    before = _hash(tree)
    _touch(tree / name)
    assert _hash(tree) != before, f"{name} makes records but is not in the key"


@pytest.mark.parametrize(
    "name",
    [
        "dashsim/memory.py",
        "dashsim/cli.py",
        "dashsim/__init__.py",
        "volren/cli/parser.py",
        "repro/notes.py",
        "repro/tables.py",
    ],
)
def test_a_change_elsewhere_keeps_the_key(tree, name):
    before = _hash(tree)
    _touch(tree / name)
    assert _hash(tree) == before, f"{name} makes no record but is in the key"


def test_the_checkout_and_a_copy_of_it_hash_alike(tree):
    assert _hash(tree) == source_hash()
    names = {p.relative_to(ROOT).as_posix() for p in record_sources()}
    assert "dashsim/schema.py" in names and "volren/kernels/types.py" in names
    assert not any(n.startswith("volren/cli/") for n in names)
