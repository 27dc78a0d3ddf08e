"""How the command line fails: :class:`CLIError` (a bad input, exit status 2), the
library's input errors turned into it, and the one-line ``volren: error: ...`` and
``volren: warning: ...`` messages on stderr."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager

from ..errors import VolrenError

PROG = "volren"


class CLIError(VolrenError):
    """A bad input: reported as one line on stderr, exit status 2."""


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"{PROG}: warning: {' '.join(str(message).split())}", file=sys.stderr)


def _print_error(message: str) -> None:
    one_line = " ".join(str(message).split())
    print(f"{PROG}: error: {one_line}", file=sys.stderr)


@contextmanager
def _user_errors(what: str = "") -> Iterator[None]:
    """Turn the library's input errors (:class:`~volren.errors.VolrenError` and OSError:
    FileNotFoundError, VolumeFormatError, ImageWriteError, ...) into a CLIError; any other
    exception is a bug and reaches main's "internal error"."""
    try:
        yield
    except (VolrenError, OSError) as exc:
        text = str(exc) or type(exc).__name__
        raise CLIError(f"{what}: {text}" if what and not text.startswith(what) else text) from exc


def _internal_error(exc: BaseException) -> str:
    return f"internal error: {type(exc).__name__}: {exc}"
