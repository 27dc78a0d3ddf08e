"""dashsim's input errors: raised where an input enters, before any simulation.

The command line reports a :class:`DashsimError` (or an ``OSError``: a missing file, an
unwritable folder) as one line and exit status 2; anything else is a bug: one line
``internal error`` and exit status 1.  The base is a ``ValueError`` so that callers
catching ``ValueError`` keep working.
"""

from __future__ import annotations

import zipfile
import zlib
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = [
    "DashsimError",
    "RecordError",
    "OptionsError",
    "OptionsTypeError",
    "RecordTypeError",
    "OutputError",
    "ClusterError",
    "reading_record",
]


class DashsimError(ValueError):
    """A bad input to dashsim (the base of the errors below)."""


class RecordError(DashsimError):
    """A work record (TileWork / AdaptiveTrace ``.npz``, a costs JSON) that cannot be read,
    is incomplete, or holds counts the simulator cannot represent."""


class OptionsError(DashsimError):
    """Bad simulation options: P, scheme, memory mode, page size, tile, output paths."""


class OptionsTypeError(OptionsError, TypeError):
    """An option of the wrong type (``P=2.0``)."""


class RecordTypeError(RecordError, TypeError):
    """An in-memory record of the wrong type (not TileWork- or AdaptiveTrace-like)."""


class OutputError(DashsimError, OSError):
    """An output that may not be written (:mod:`dashsim.files`: not a regular file, one of
    the run's inputs, no such folder); also an ``OSError``."""


class ClusterError(DashsimError):
    """The Dask cluster of ``--workers`` / ``--scheduler`` could not run the jobs: no
    scheduler at the address, a worker that died, a lost connection
    (:mod:`dashsim.cluster`)."""


# What reading a truncated, foreign or incomplete .npz raises (zlib.error: a corrupt member);
# volren's reading_record (volren.errors) takes the same list.
UNREADABLE = (KeyError, ValueError, EOFError, zipfile.BadZipFile, zlib.error)


@contextmanager
def reading_record(path, what: str) -> Iterator[None]:
    """Reading ``path``: a truncated, foreign or incomplete ``.npz`` becomes one
    :class:`RecordError` naming the file; a missing file stays ``FileNotFoundError``."""
    try:
        yield
    except DashsimError:
        raise
    except UNREADABLE as exc:
        raise RecordError(f"{path}: not a readable {what} .npz ({type(exc).__name__}: {exc})") from exc
