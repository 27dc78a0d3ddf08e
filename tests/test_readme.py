"""README.md's python snippets run as written (in a scratch folder: they write files)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tests.conftest import have_data

README = Path(__file__).resolve().parents[1] / "README.md"


def snippets() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_has_snippets():
    assert snippets()


@pytest.mark.slow
@pytest.mark.skipif(not have_data("head-scaleddown2.den"), reason="the snippets read head-scaleddown2")
@pytest.mark.parametrize("i", range(len(snippets())))
def test_readme_snippet_runs(i, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code = snippets()[i]
    exec(compile(code, f"README.md python snippet {i + 1}", "exec"), {"__name__": "__readme__"})
    if "head.png" in code:
        assert (tmp_path / "head.png").is_file()
