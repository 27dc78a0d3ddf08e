"""Atomic file output: nothing a user wrote is lost, no reader sees a partial file.

:func:`atomic_target` yields a temporary path in the destination's directory (same
extension, so format-sniffing writers such as OpenImageIO pick the right format) and moves
it onto the destination only when the block finishes without error; on any error the
temporary file is removed and an existing destination is left untouched.  A destination
that is not a regular file (a folder, a device, a pipe) or that is one of the current
command's inputs is refused with :class:`~volren.errors.OutputError`
(:mod:`dashsim.files`, which both packages share, says what counts as an input).
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

from dashsim import files as _files

from .errors import OutputError

__all__ = ["atomic_target", "check_output", "note_input", "protecting_inputs", "write_bytes"]

note_input = _files.note_input
protecting_inputs = _files.protecting_inputs


def check_output(path: str | os.PathLike, what: str = "output") -> Path:
    """``path`` if an output may be written there, else :class:`OutputError`."""
    return _files.check_output(path, what, error=OutputError)


@contextmanager
def atomic_target(
    path: str | os.PathLike, what: str = "output", *, error: type[OutputError] = OutputError
) -> Iterator[Path]:
    """Temporary path beside ``path``; replaces ``path`` with it on success.  A refused
    target raises ``error`` (an :class:`OutputError` subclass, e.g. the image writers')."""
    with _files.atomic_target(path, what, error=error) as tmp:
        yield tmp


def write_bytes(path: str | os.PathLike, chunks: Iterable[bytes], what: str = "output") -> None:
    """Write byte chunks to ``path`` atomically."""
    _files.write_bytes(path, chunks, what, error=OutputError)
