"""Build the notebooks from their sources, ``notebooks/src/NAME.py``; run them to fill the outputs.

    .venv/bin/python notebooks/build_notebooks.py [02 ...]         # rewrite notebooks/*.ipynb (outputs dropped)
    .venv/bin/python notebooks/build_notebooks.py --keep-outputs    # cells' text only, outputs kept
    .venv/bin/jupyter nbconvert --to notebook --execute --inplace notebooks/0*.ipynb   # full run

A source is a jupytext percent file: ``# %%`` starts a code cell, ``# %% [markdown]`` a
Markdown cell whose lines are commented out. They are plain Python, so ruff reads them
(pyproject.toml's per-file ignores say which notebook habits it allows). Edit the cells
there, not in Jupyter, so that the sources stay reviewable; tests/test_notebook_sources.py
checks that every committed notebook has its source's cells.

The notebooks are committed with the outputs of a full run.  ``VOLREN_QUICK=1`` gives the
CI setting (``.ci/run`` runs them so with nbmake).  ``--keep-outputs`` is for an edit that
changes no output (a comment, an unused import): it rewrites each committed notebook's cells
from its source and keeps their outputs, and refuses when the cells no longer pair up.
"""

from __future__ import annotations

from pathlib import Path

import nbformat

HERE = Path(__file__).resolve().parent
SRC = HERE / "src"
METADATA = {
    "kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"},
    "language_info": {"name": "python"},
}


def sources() -> dict[str, Path]:
    """Each notebook's name (``01_tour.ipynb``) and its source."""
    return {p.with_suffix(".ipynb").name: p for p in sorted(SRC.glob("*.py"))}


def notebook(src: Path) -> nbformat.NotebookNode:
    """The notebook of a source: its cells without outputs, the kernel's metadata."""
    import jupytext  # (the test extra)

    book = jupytext.read(src, fmt="py:percent")
    out = nbformat.v4.new_notebook()
    out.cells = [
        nbformat.v4.new_markdown_cell(c.source) if c.cell_type == "markdown" else nbformat.v4.new_code_cell(c.source)
        for c in book.cells
    ]
    out.metadata.update(METADATA)
    return out


def with_outputs(book: nbformat.NotebookNode, committed: nbformat.NotebookNode, name: str):
    """``committed`` with ``book``'s cell sources (the same cells, the same types, in order):
    its outputs, cell ids and metadata kept."""
    if [c.cell_type for c in book.cells] != [c.cell_type for c in committed.cells]:
        raise SystemExit(f"{name}: its cells no longer pair with the committed ones; rebuild and run it")
    for new, old in zip(book.cells, committed.cells):
        old.source = new.source
    return committed


def main(argv=None) -> None:
    """Write every notebook, or those whose names start with one of ``argv``."""
    import sys

    args = sys.argv[1:] if argv is None else list(argv)
    keep = "--keep-outputs" in args
    want = [a for a in args if a != "--keep-outputs"]
    for name, src in sources().items():
        if want and not any(name.startswith(w) for w in want):
            continue
        book = notebook(src)
        if keep:
            book = with_outputs(book, nbformat.read(HERE / name, as_version=4), name)
        nbformat.write(book, HERE / name)
        print("wrote", HERE / name)


if __name__ == "__main__":
    main()
