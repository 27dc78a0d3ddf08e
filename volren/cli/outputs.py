"""What a run writes, and where: image extensions, numbered frame files, the checks made
before any work (a folder that exists, no output that is an input or not a regular file,
no two outputs of a run the same file), and the atomic writers of frames and JSON."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dashsim.files import check_output

from ..atomic import write_bytes
from .errors import CLIError, _user_errors

# Image extensions per mode (volren.images.FORMATS / GRAY8_FORMATS); checked before any work.
IMAGE_EXTS = (".png", ".tif", ".tiff", ".exr", ".gif")
C_REFERENCE_EXTS = (".png", ".tif", ".tiff", ".pgm", ".exr", ".gif")


def frame_paths(output: str | os.PathLike, n: int) -> list[Path]:
    """``OUT_000.ext`` ... for ``n`` frames (more digits past 1000 frames)."""
    return [frame_path(output, i, n) for i in range(n)]


def frame_path(output: str | os.PathLike, i: int, n: int) -> Path:
    """Frame ``i``'s file of ``n`` (:func:`frame_paths`)."""
    out = Path(output)
    digits = max(3, len(str(n - 1)))
    return out.with_name(f"{out.stem}_{i:0{digits}d}{out.suffix}")


@dataclass(frozen=True)
class _Output:
    """One output of a run: a file, or (``n`` not None) the numbered files of ``n`` frames."""

    what: str
    path: Path
    n: int | None = None


def _same_file_key(path: Path) -> str:
    return os.path.normcase(str(path.resolve()))


def _collision(a: _Output, b: _Output) -> str | None:
    """The file that ``a`` and ``b`` would both write, or None."""
    if a.n is not None and b.n is not None:
        # numbered files of the same pattern in the same folder (the extensions differ otherwise)
        if _same_file_key(a.path) == _same_file_key(b.path):
            return str(frame_path(a.path, 0, a.n))
        return None
    if a.n is not None:
        a, b = b, a
    if b.n is None:
        return str(a.path) if _same_file_key(a.path) == _same_file_key(b.path) else None
    # a single file against a numbered sequence: is it one of the sequence's names?
    first = frame_path(b.path, 0, b.n)
    prefix, suffix = b.path.stem + "_", b.path.suffix
    name = a.path.name
    index = name[len(prefix) : len(name) - len(suffix)] if name.startswith(prefix) and name.endswith(suffix) else ""
    if len(index) != len(first.stem) - len(b.path.stem) - 1 or not index.isdigit() or int(index) >= b.n:
        return None
    return str(a.path) if _same_file_key(a.path) == _same_file_key(frame_path(b.path, int(index), b.n)) else None


def _check_distinct(outputs: Sequence[_Output]) -> None:
    """No two outputs of one run may be the same file (resolved paths; numbered frames too)."""
    for i, a in enumerate(outputs):
        for b in outputs[i + 1 :]:
            clash = _collision(a, b)
            if clash is not None:
                raise CLIError(
                    f"{a.what} and {b.what} would both write {clash!r}: every output of a run must be a different file"
                )


def _check_output_path(path: Path, allowed: Sequence[str], what: str) -> None:
    ext = path.suffix.lower()
    if ext not in allowed:
        raise CLIError(
            f"{what} {str(path)!r}: unknown image extension {path.suffix or '(none)'!r}; "
            f"use one of {', '.join(allowed)}"
        )
    _check_parent(path, what)


def _check_parent(path: Path, what: str) -> None:
    """An existing folder; the target, if it exists, a regular file that is none of the
    run's inputs (dashsim.files.check_output)."""
    check_output(path, what, error=CLIError)


def _write_json_atomic(path: Path, obj: Any) -> None:
    """JSON to ``path`` atomically (volren.atomic)."""
    text = json.dumps(obj, indent=2, default=_json_default) + "\n"
    write_bytes(path, [text.encode("utf-8")])


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _write_frame(path: Path, frame, *, grey: bool) -> None:
    """One frame to ``path`` (format by extension; atomic, via volren.images)."""
    from ..images import to_display, write_gray8, write_image

    ext = path.suffix.lower()
    with _user_errors():  # the library's messages name the file
        if ext == ".exr":
            # float32 linear premultiplied RGBA (in C-reference mode: the 8-bit values / 255)
            write_image(path, frame.rgba)
        elif frame.rules.round8:
            write_gray8(path, frame.pixels8())  # the C reference's 8-bit codes, as they are
        else:
            rgb = to_display(frame.rgba, "grey" if grey else "colour")
            write_image(path, rgb[..., :1] if grey else rgb)
