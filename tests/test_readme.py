"""The python snippets of README.md and docs/*.md run as written (in a scratch folder: they
write files)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tests.conftest import have_data

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def snippets() -> list[tuple[str, str]]:
    """(page, code) of every ```python block of the README and the docs."""
    return [
        (page.relative_to(ROOT).as_posix(), code)
        for page in PAGES
        for code in re.findall(r"```python\n(.*?)```", page.read_text(), flags=re.S)
    ]


def test_readme_has_snippets():
    assert any(page == "README.md" for page, _ in snippets())


@pytest.mark.slow
@pytest.mark.skipif(not have_data("head-scaleddown2.den"), reason="the snippets read head-scaleddown2")
@pytest.mark.parametrize("i", range(len(snippets())))
def test_readme_snippet_runs(i, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    page, code = snippets()[i]
    exec(compile(code, f"{page} python snippet {i + 1}", "exec"), {"__name__": "__readme__"})
    if "head.png" in code:
        assert (tmp_path / "head.png").is_file()
