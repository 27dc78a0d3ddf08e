"""The ``volren`` command line (also ``python -m volren``).

::

    volren render [INPUT] -o OUT.png
        [--size N] [--angles AX AY] [--frames K [--fps F]] [--c-reference]
        [--adaptive] [--threshold T] [--wmax W] [--tile 8]
        [--step S] [--cutoff 0.95] [--no-octree] [--no-early-stop]
        [--stats STATS.json] [--work FRAME.npz [--accesses]]
        [--ct-ramp LOW HIGH | --iso VALUE[:OPACITY] ... [--thickness R] [--colormap NAME]]
        [--spacing SX SY SZ] [--order xyz|zyx] [--raw-shape X Y Z] [--raw-dtype DTYPE]
    volren info INPUT [--json] [the transfer-function and input options]

INPUT is a volume file (``.den``, ``.npy``, ``.pdb``, ``.raw``; with volren[io] NIfTI,
NRRD, TIFF, zarr, CCP4/MRC, mmCIF, DICOM) or a built-in name (see
:func:`volren.volume.load`).  ``-o OUT.gif`` writes an animated GIF.  This command line
began as the project's first design, extended (docs/cli.md is its reference); scripts rely on it, so keep it
stable (say so in the README when it changes).

Exit status: 0 on success; 130 after Ctrl-C (the frames finished are kept, with their
--stats; one line on stderr); 2 on any bad input (bad arguments, a missing or malformed
volume file, an impossible camera, an unknown image extension, a failed write), with a
one-line message ``volren: error: ...`` on stderr and no traceback.  No two outputs of a run
(image or numbered frames, --stats, --work records) may be the same file (resolved paths).
Work is bounded before any kernel runs: samples per ray (``VOLREN_MAX_SAMPLES_PER_RAY``)
and pixels per image (``VOLREN_MAX_PIXELS``, :mod:`volren.camera`); a sequence's cameras
are made frame by frame.  Output files are
written atomically (temp file + ``os.replace``): a failed run leaves no partial file.
Bad inputs are :class:`volren.errors.VolrenError` (or ``OSError``); anything else is a
bug: one line ``volren: error: internal error: ...`` and exit status 1 (``--debug`` shows
the traceback); a bug in a later frame of a sequence keeps the frames before it and their
--stats, as a bad input there does.  Warnings (a volume that classifies to nothing visible) are one line
``volren: warning: ...`` on stderr.  A closed stdout (``volren info ... | head``) ends the
command quietly with status 0.  JAX's persistent compilation cache is on
(:func:`volren.devices.use_compilation_cache`; ``VOLREN_CACHE_DIR=off`` turns it off).

Parts, in the order of a run: :mod:`~volren.cli.parser` (the options and their types),
:mod:`~volren.cli.inputs` (the volume and the transfer function they name),
:mod:`~volren.cli.job` (a render's options, checked before any work),
:mod:`~volren.cli.outputs` (output paths, their checks, the atomic writers),
:mod:`~volren.cli.render` (the render command), :mod:`~volren.cli.report` (its ``--stats``
JSON and summary line), :mod:`~volren.cli.info` (the info command) and
:mod:`~volren.cli.errors` (:class:`CLIError`, the one-line messages); :func:`main` here.
"""

from __future__ import annotations

import os
import sys
import warnings
from collections.abc import Sequence

from ..atomic import protecting_inputs
from ..devices import use_compilation_cache, use_cpu_devices
from ..errors import VolrenError

# The stages; an ``X as X`` re-exports a name volren.cli held when it was one module (the
# tests use _Output and _collision); __all__ is what it was.
from .errors import PROG as PROG
from .errors import CLIError, _internal_error, _print_error, _show_warning
from .info import _info
from .info import info_dict as info_dict
from .inputs import DEFAULT_BUILTIN as DEFAULT_BUILTIN
from .inputs import DEFAULT_DATASET as DEFAULT_DATASET
from .inputs import default_input
from .outputs import C_REFERENCE_EXTS as C_REFERENCE_EXTS
from .outputs import IMAGE_EXTS as IMAGE_EXTS
from .outputs import _collision as _collision
from .outputs import _Output as _Output
from .outputs import frame_path as frame_path
from .outputs import frame_paths
from .parser import build_parser
from .render import _render

__all__ = ["build_parser", "default_input", "frame_paths", "main"]


def _input_files(args) -> list:
    """The files the command's INPUT names, known before any work (volume.input_files)."""
    from ..volume import input_files

    spec = getattr(args, "input", None)
    return [] if spec is None else input_files(spec)


def _join_run(args) -> bool:
    """Join a run of several processes (volren.distributed) when ``render``'s options or
    $VOLREN_COORDINATOR ... ask for one; whether it did.  Before anything starts JAX."""
    from .. import distributed

    if args.command != "render":
        return False
    names = {"coordinator": "--coordinator", "num_processes": "--num-processes", "process_id": "--process-id"}
    given = {k: getattr(args, k) for k in names}
    env = distributed.from_environment() or {}
    asked = {k: given[k] if given[k] is not None else env.get(k) for k in names}
    if all(v is None for v in asked.values()):
        return False  # (--split then changes nothing: one process renders every frame)
    missing = [names[k] for k, v in asked.items() if v is None]
    if missing:
        raise CLIError(
            f"a run over several processes needs --coordinator, --num-processes and --process-id "
            f"(or ${distributed.COORDINATOR_ENV} ...): {', '.join(missing)} missing"
        )
    coordinator, n_proc, pid = asked["coordinator"], asked["num_processes"], asked["process_id"]
    assert coordinator is not None and n_proc is not None and pid is not None  # (checked just above)
    distributed.initialize(coordinator, n_proc, pid, timeout=args.distributed_timeout)
    return True


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (0 ok, 2 bad input)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a bad argument (2, already reported)
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        try:
            # before anything starts JAX: one XLA CPU device per core (of each process of a run)
            if not _join_run(args):
                use_cpu_devices()
        except VolrenError as exc:
            raise CLIError(str(exc)) from None
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            use_compilation_cache()  # $VOLREN_CACHE_DIR (off: none), else ~/.cache/volren/jax
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning  # one line 'volren: warning: ...'
            # no output replaces what the command reads (dashsim.files: the readers add theirs)
            with protecting_inputs(_input_files(args)):
                try:
                    return _render(args) if args.command == "render" else _info(args)
                finally:
                    from .. import distributed

                    distributed.shutdown()  # (a run of several processes: they leave together)
    except CLIError as exc:
        _print_error(str(exc))
        return 2
    except KeyboardInterrupt:
        _print_error("interrupted")
        return 130
    except BrokenPipeError:
        # the reader went away (``volren info ... | head``): not an error.  Point stdout
        # at devnull so the interpreter's final flush does not complain either.
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        return 0
    except Exception as exc:  # a bug, not a bad input: one line, unless --debug asks for the traceback
        if getattr(args, "debug", False):
            raise
        _print_error(f"{_internal_error(exc)} (a bug in volren; rerun with --debug for the traceback)")
        return 1
