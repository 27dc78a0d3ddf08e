"""volren's input errors: one small hierarchy, raised where an input enters.

Every bad input (a volume, a camera, options, a transfer function, a record, an output
path) raises a :class:`VolrenError`; the command line reports it as one line and exit
status 2, and treats anything else as a bug ("internal error", exit 1).  The base is a
``ValueError`` so that callers catching ``ValueError`` keep working; a wrong *type* raises
the ``...TypeError`` variant, which is also a ``TypeError``.  The older names stay where
they were: ``volume.VolumeFormatError``, ``formats.MissingDependencyError``,
``images.ImageWriteError`` (an ``OSError`` too), ``cli.CLIError``.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

__all__ = [
    "VolrenError",
    "VolumeError",
    "VolumeFormatError",
    "MissingDependencyError",
    "CameraError",
    "OptionsError",
    "TransferFunctionError",
    "RecordError",
    "OutputError",
    "VolumeTypeError",
    "CameraTypeError",
    "OptionsTypeError",
    "TransferFunctionTypeError",
    "positive_int_env",
    "reading_record",
]


class VolrenError(ValueError):
    """A bad input to volren (the base of every error below)."""


class VolumeError(VolrenError):
    """A volume that cannot be loaded or prepared (shape, dtype, values, spacing, name)."""


class VolumeFormatError(VolumeError):
    """A volume file whose contents do not match its format (header, size, records)."""


class MissingDependencyError(ImportError, VolumeError):
    """An optional library that a file format needs is not installed (names the extra)."""


class CameraError(VolrenError):
    """An impossible camera: size, angles, eye, step, or a ray budget exceeded."""


class OptionsError(VolrenError):
    """Bad render or adaptive options (tile, step, cutoff, wmax, ...), or options that do
    not fit the scene (a tile order, wmax not dividing the tile)."""


class TransferFunctionError(VolrenError):
    """A transfer function that cannot classify (ramp bounds, isovalues, colours, colormap)."""


class RecordError(VolrenError):
    """A work record or trace that cannot be written or read back."""


class OutputError(VolrenError, OSError):
    """An output that cannot be written (also an ``OSError``)."""


class VolumeTypeError(VolumeError, TypeError):
    """A volume input of the wrong type."""


class CameraTypeError(CameraError, TypeError):
    """A camera parameter of the wrong type."""


class OptionsTypeError(OptionsError, TypeError):
    """An option of the wrong type (``RenderOptions(step="1")``)."""


class TransferFunctionTypeError(TransferFunctionError, TypeError):
    """A transfer-function parameter of the wrong type."""


def positive_int_env(name: str, default: int, error: type[VolrenError] = VolrenError) -> int:
    """The positive integer in environment variable ``name`` (a budget a user may lift),
    ``default`` when it is unset or blank; ``error`` naming the variable otherwise."""
    import os

    text = os.environ.get(name, "").strip()
    if not text:
        return default
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise error(f"${name} must be a positive integer, got {text!r}")
    return value


@contextmanager
def reading_record(path, what: str) -> Iterator[None]:
    """Reading the record ``path``: a truncated, foreign or incomplete ``.npz`` (zip, key,
    value or EOF errors, or a field :mod:`dashsim.schema`'s checks refuse) becomes one
    :class:`RecordError` naming the file; a missing file stays ``FileNotFoundError``."""
    # (pure Python: volren's readers reuse its field checks and its list of what an unreadable
    # record raises)
    from dashsim.errors import UNREADABLE, DashsimError

    try:
        yield
    except VolrenError:
        raise
    except DashsimError as exc:  # a field that dashsim's checks refused: they name it
        raise RecordError(f"{path}: {exc}") from exc
    except UNREADABLE as exc:
        raise RecordError(f"{path}: not a readable {what} .npz ({type(exc).__name__}: {exc})") from exc
