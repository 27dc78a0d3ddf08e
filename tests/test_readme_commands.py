"""Every command line README.md and docs/*.md show works (issue 21, item 6).

The shell blocks of the README and the docs hold two kinds of line: commands (``volren render INPUT -o
OUT.png``, ``dashsim fit --memory dash HEAD.npz HEAD_TRACE.npz --json COSTS.json``) and,
indented below a command, its options in brackets.  Each command line runs, in process,
with its placeholders made concrete (a small volume, the session's work records, files in
a scratch folder); each options line, added to its command, parses with the command's own
parser (running each would recompile the kernel for every option set).  A README line
that names an unknown placeholder fails the test, so a new one must be given a value here.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from conftest import have_data

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
PROGRAMS = ("volren", "dashsim", ".venv/bin/volren", ".venv/bin/dashsim")
CASE = "head-scaleddown4" if have_data("head-scaleddown4.den") else "orientation"


def _blocks() -> list[str]:
    return [b for page in PAGES for b in re.findall(r"```(?:bash)?\n(.*?)```", page.read_text(), flags=re.S)]


def readme_commands() -> list[tuple[str, list[str]]]:
    """(command line, [its options lines]) for every volren / dashsim line of the README and
    the docs."""
    out: list[tuple[str, list[str]]] = []
    for block in _blocks():
        for raw in block.splitlines():
            line = raw.split("#", 1)[0].rstrip()
            if not line.strip():
                continue
            words = line.split()
            if raw[:1].isspace() and line.strip().startswith("[") and out:
                out[-1][1].append(line.strip())
            elif words[0] in PROGRAMS:
                out.append((line.strip(), []))
    return out


@pytest.fixture(scope="module")
def head_records(tmp_path_factory):
    """The records ``dashsim fit --memory`` is for: the head's nonadaptive TileWork and
    adaptive AdaptiveTrace with access traces, in C-reference geometry: the quick
    reproduction's head (head-scaleddown2, 186 x 186; a head the fit's targets still fit),
    from the records folder the report tests share (``$VOLREN_RECORDS``)."""
    if not have_data("head-scaleddown2.den"):
        pytest.skip("shared data head-scaleddown2 is absent")
    import os

    from repro.records import Records
    from repro.setting import setting

    rec = Records(
        setting(quick=True), os.environ.get("VOLREN_RECORDS") or tmp_path_factory.mktemp("records"), progress=False
    )
    for mode in ("nonadaptive", "adaptive"):
        rec.work("head", mode)  # rendered if not yet
    return {"frame": rec.path("head", "nonadaptive"), "trace": rec.path("head", "adaptive")}


def _placeholders(tmp: Path, records: dict, head: dict) -> dict[str, str]:
    return {
        "INPUT": CASE,
        "OUT.png": str(tmp / "out.png"),
        "OUT.gif": str(tmp / "out.gif"),
        "STATS.json": str(tmp / "stats.json"),
        "FRAME.npz": str(tmp / "frame.npz"),
        "OUT.json": str(tmp / "out.json"),
        "COSTS.json": str(tmp / "costs.json"),
        "WORK.npz": str(records["frame"]),
        "HEAD.npz": str(head["frame"]),
        "HEAD_TRACE.npz": str(head["trace"]),
        "head.png": str(tmp / "head.png"),
        "head.json": str(tmp / "head.json"),
        "N": "32",
        "AX": "90",
        "AY": "-36",
        "K": "1",
        "F": "10",
        "T": "16",
        "W": "4",
        "S": "1",
        "R": "1.5",
        "NAME": "viridis",
        "SX": "1",
        "SY": "1",
        "SZ": "2",
        "LOW": "95",
        "HIGH": "135",
        "V[:OPACITY]": "100:0.5",
        "X": "8",
        "Y": "8",
        "Z": "4",
        "HOST:PORT": "localhost:1234",
        "I": "0",
    }


def _argv(text: str, values: dict[str, str]) -> list[str]:
    """A README line as an argv: brackets dropped, the first of each ``a|b`` alternative
    (and of a `` | `` choice between options), ``...`` dropped, placeholders replaced."""
    text = text.split(" | ")[0]
    text = re.sub(r"\[(--\w[\w-]*)", r"\1", text).replace("]", " ")
    out = []
    for w in shlex.split(text):
        w = w.lstrip("[")
        if w in ("...", ""):
            continue
        if w in values:
            out.append(values[w])
            continue
        if "|" in w:
            w = w.split("|")[0]
        if re.fullmatch(r"[A-Z][A-Z_0-9.\[\]:]*", w):
            raise AssertionError(f"README placeholder {w!r} has no value in tests/test_readme_commands.py")
        out.append(w)
    return out


def _main(program: str):
    from dashsim.cli import main as dash_main
    from volren.cli import main as volren_main

    return dash_main if program.endswith("dashsim") else volren_main


def _parser(program: str):
    from dashsim.cli import build_parser as dash_parser
    from volren.cli import build_parser as volren_parser

    return dash_parser() if program.endswith("dashsim") else volren_parser()


def test_the_readme_shows_both_programs_and_their_options():
    cmds = readme_commands()
    progs = {Path(c.split()[0]).name for c, _ in cmds}
    assert progs == {"volren", "dashsim"}
    assert sum(len(o) for _, o in cmds) >= 8  # the option synopsis lines


@pytest.mark.slow
def test_every_readme_command_line_runs(tmp_path, monkeypatch, capsys, records, head_records):
    """Each command as the README writes it (a line with its options in brackets: with
    and without them), exit status 0; each options line parses."""
    monkeypatch.chdir(tmp_path)
    values = _placeholders(tmp_path, records, head_records)
    ran = 0
    for command, options in readme_commands():
        base = _argv(command, values)
        program, args = base[0], base[1:]
        for opt in options:  # the command with one options line: parses
            try:
                _parser(program).parse_args(args + _argv(opt, values))
            except SystemExit as e:
                raise AssertionError(
                    f"README: {command!r} {opt!r} does not parse: {capsys.readouterr().err.strip()}"
                ) from e
        bare = re.sub(r"\s*\[.*\]", "", command)
        for line in dict.fromkeys((bare, command)):
            argv = _argv(line, values)[1:]
            rc = _main(program)(argv)
            err = capsys.readouterr().err
            assert rc == 0, f"README: {line!r} -> exit {rc}: {err.strip()}"
            ran += 1
    assert ran >= 7  # six command lines, the fit with and without its options
    assert (tmp_path / "costs.json").is_file()  # dashsim fit --memory ... --json COSTS.json wrote it
