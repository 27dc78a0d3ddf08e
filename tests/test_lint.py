"""The tree passes ruff's linter and is as its formatter writes it (pyproject.toml's [tool.ruff]);
skipped without ruff."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_check_passes():
    pytest.importorskip("ruff")
    # --no-cache: the test writes nothing into the checkout
    cmd = [sys.executable, "-m", "ruff", "check", "--no-cache", "--output-format", "concise", "."]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, f"ruff check found problems:\n{res.stdout}{res.stderr}"


def test_ruff_format_leaves_the_tree_as_it_is():
    pytest.importorskip("ruff")
    cmd = [sys.executable, "-m", "ruff", "format", "--check", "--no-cache", "."]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, f"ruff format would rewrite (run `ruff format .`):\n{res.stdout}{res.stderr}"
