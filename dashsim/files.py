"""Output files that never replace what a user has: atomic writes, refused targets.

Every file either package writes goes through :func:`atomic_target` (or the writers built
on it): the output is written to a temporary file beside the destination and moved onto
it only when complete, so a failed run leaves no partial file and an existing one intact.
Before that, :func:`check_output` refuses

* a destination that exists and is not a regular file (a folder, a device such as
  ``/dev/null``, a named pipe, a socket): replacing it would lose it or hang on it;
* a destination that is the same file as one of the run's inputs (compared by device and
  inode, so another spelling, a symbolic link or a hard link is the same file).

What counts as an input: inside :func:`protecting_inputs` (each command line run is one),
every path given to it and every file a reader announces with :func:`note_input` as it
opens it (a volume, a DICOM slice, a record, a costs file).  Outside such a block (library
use) only the first rule applies, so a program may still rewrite a file it read earlier.

Pure standard library, so that volren (with its own error class) and dashsim share it.
"""

from __future__ import annotations

import os
import secrets
import stat
from collections.abc import Iterable, Iterator
from contextlib import contextmanager, suppress
from contextvars import ContextVar
from pathlib import Path

from .errors import OutputError

__all__ = ["atomic_target", "check_output", "note_input", "protecting_inputs", "write_bytes", "write_text"]


class _Inputs:
    """The files a run reads, by (device, inode): what its outputs must not replace."""

    def __init__(self) -> None:
        self.files: dict[tuple[int, int], str] = {}

    def add(self, path: str | os.PathLike[str]) -> None:
        try:
            st = os.stat(path)
        except (OSError, ValueError):  # not there (yet): nothing to protect
            return
        if stat.S_ISDIR(st.st_mode):  # a folder input (a DICOM series, a zarr store): its files
            with suppress(OSError), os.scandir(path) as it:
                for entry in it:
                    if entry.is_file():
                        self.add(entry.path)
            return
        self.files.setdefault((st.st_dev, st.st_ino), os.fspath(path))


_RUN_INPUTS: ContextVar[_Inputs | None] = ContextVar("dashsim_files_run_inputs", default=None)


@contextmanager
def protecting_inputs(paths: Iterable[str | os.PathLike | None] = ()) -> Iterator[None]:
    """A block (one command's run) whose outputs may not replace its inputs: ``paths``
    (None entries skipped) and every file :func:`note_input` announces inside it."""
    inputs = _Inputs()
    for p in paths:
        if p is not None:
            inputs.add(p)
    token = _RUN_INPUTS.set(inputs)
    try:
        yield
    finally:
        _RUN_INPUTS.reset(token)


def note_input(path: str | os.PathLike) -> None:
    """Announce that ``path`` (a file, or a folder of them) is read by the current run; a
    no-op outside :func:`protecting_inputs`."""
    inputs = _RUN_INPUTS.get()
    if inputs is not None:
        inputs.add(path)


_KINDS = (
    (stat.S_ISDIR, "a directory"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISFIFO, "a named pipe"),
    (stat.S_ISSOCK, "a socket"),
)


def check_output(path: str | os.PathLike, what: str = "output", *, error: type[Exception] = OutputError) -> Path:
    """``path`` as a Path if it may be written; else raise ``error`` (an ``OSError``
    subclass the caller picks; dashsim's :class:`~dashsim.errors.OutputError` by default)
    naming ``what``: a folder that does not exist, a target that is not a regular file, or
    a target that is one of the run's inputs."""
    path = Path(path)
    try:
        st = os.stat(path)  # follows links: a link to an input is that input
    except FileNotFoundError:
        if not path.parent.is_dir():
            raise error(f"{what} {str(path)!r}: directory {str(path.parent)!r} does not exist") from None
        return path
    except OSError as exc:
        raise error(f"{what} {str(path)!r}: cannot check it ({exc.strerror or exc})") from None
    for is_kind, kind in _KINDS:
        if is_kind(st.st_mode):
            raise error(
                f"{what} {str(path)!r} is {kind}, not a regular file: refused (only a regular file "
                f"is replaced by an output)"
            )
    inputs = _RUN_INPUTS.get()
    if inputs is not None and (st.st_dev, st.st_ino) in inputs.files:
        src = inputs.files[(st.st_dev, st.st_ino)]
        same = "" if os.path.abspath(src) == os.path.abspath(path) else f" (the same file as {src!r})"
        raise error(f"{what} {str(path)!r} is an input of this run{same}: refused, an output never replaces an input")
    return path


@contextmanager
def atomic_target(
    path: str | os.PathLike, what: str = "output", *, error: type[Exception] = OutputError
) -> Iterator[Path]:
    """Temporary path beside ``path`` (same extension, so format-sniffing writers such as
    OpenImageIO and matplotlib pick the right format); replaces ``path`` with it when the
    block finishes without error, else removes it.  :func:`check_output` runs first and
    again just before the move (an input may have been announced meanwhile)."""
    path = check_output(path, what, error=error)
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp{path.suffix.lower()}")
    try:
        yield tmp
        check_output(path, what, error=error)
        os.replace(tmp, path)
    except BaseException:
        with suppress(OSError):
            tmp.unlink(missing_ok=True)
        raise


def write_bytes(
    path: str | os.PathLike, chunks: Iterable[bytes], what: str = "output", *, error: type[Exception] = OutputError
) -> None:
    """Write byte chunks to ``path`` atomically (:func:`atomic_target`), synced to disk."""
    # "xb" (not mkstemp) so the final file gets the usual umask permissions
    with atomic_target(path, what, error=error) as tmp, open(tmp, "xb") as f:
        for c in chunks:
            f.write(c)
        f.flush()
        os.fsync(f.fileno())


def write_text(
    path: str | os.PathLike, text: str, what: str = "output", *, error: type[Exception] = OutputError
) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    write_bytes(path, [text.encode("utf-8")], what, error=error)
