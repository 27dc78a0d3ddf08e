"""Atomic file output: nothing a user wrote is lost, no reader sees a partial file.

:func:`atomic_target` yields a temporary path in the destination's directory (same
extension, so format-sniffing writers such as OpenImageIO pick the right format) and moves
it onto the destination only when the block finishes without error; on any error the
temporary file is removed and an existing destination is left untouched.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path


@contextmanager
def atomic_target(path: str | os.PathLike) -> Iterator[Path]:
    """Temporary path beside ``path``; replaces ``path`` with it on success."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp{path.suffix.lower()}")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise


def write_bytes(path: str | os.PathLike, chunks) -> None:
    """Write byte chunks to ``path`` atomically."""
    # "xb" (not mkstemp) so the final file gets the usual umask permissions
    with atomic_target(path) as tmp, open(tmp, "xb") as f:
        for c in chunks:
            f.write(c)
            f.flush()
            os.fsync(f.fileno())
