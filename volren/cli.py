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
is the one proposed in DESIGN.md section 2, extended; scripts rely on it, so keep it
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
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import warnings
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from .atomic import write_bytes
from .devices import use_compilation_cache, use_cpu_devices
from .errors import VolrenError

__all__ = ["main", "build_parser", "default_input", "frame_paths"]

PROG = "volren"
DEFAULT_DATASET = "head-scaleddown2"
DEFAULT_BUILTIN = "phantom"

# Image extensions per mode (volren.images.FORMATS / GRAY8_FORMATS); checked before any work.
IMAGE_EXTS = (".png", ".tif", ".tiff", ".exr", ".gif")
C_REFERENCE_EXTS = (".png", ".tif", ".tiff", ".pgm", ".exr", ".gif")


class CLIError(VolrenError):
    """A bad input: reported as one line on stderr, exit status 2."""


class _Parser(argparse.ArgumentParser):
    """argparse, but errors are one line ``volren: error: ...`` (exit status 2)."""

    def error(self, message: str):  # noqa: D401 - argparse API
        _print_error(f"{message} (see '{self.prog} --help')")
        raise SystemExit(2)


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


# --------------------------------------------------------------------------- argument types


def _int_at_least(lo: int, what: str):
    def parse(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be an integer, got {s!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"{what} must be at least {lo}, got {v}")
        return v

    return parse


def _float(what: str, *, positive: bool = False, nonneg: bool = False, unit_interval: bool = False):
    def parse(s: str) -> float:
        try:
            v = float(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be a number, got {s!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{what} must be finite, got {s!r}")
        if positive and not v > 0:
            raise argparse.ArgumentTypeError(f"{what} must be positive, got {v:g}")
        if nonneg and v < 0:
            raise argparse.ArgumentTypeError(f"{what} must be >= 0, got {v:g}")
        if unit_interval and not 0.0 < v <= 1.0:
            raise argparse.ArgumentTypeError(f"{what} must lie in (0, 1], got {v:g}")
        return v

    return parse


def _dtype(s: str) -> np.dtype:
    try:
        dt = np.dtype(s)
    except TypeError:
        raise argparse.ArgumentTypeError(f"unknown dtype {s!r} (try uint8, uint16, <i2, >f4)") from None
    if dt.kind not in "biuf":
        raise argparse.ArgumentTypeError(f"dtype {s!r} is not numeric")
    return dt


# --------------------------------------------------------------------------- parser


_RENDER_EPILOG = f"""\
INPUT: a .den, .npy, .pdb or .raw file (.raw needs --raw-shape; --raw-dtype defaults to
uint8); with the optional libraries of volren[io] also NIfTI (.nii, .nii.gz), NRRD
(.nrrd, .nhdr), TIFF stacks (.tif), zarr arrays (.zarr folders), CCP4/MRC maps (.mrc,
.map, .ccp4), mmCIF structures (.cif) and DICOM series (a folder or one .dcm of it),
with spacing and axis order from their headers; or a built-in name: phantom, head-phantom, orientation, or a data set
(head-scaleddown2, head-scaleddown4, head, headsmall, 1ubi) read from $VOLREN_DATA.
Without INPUT: {DEFAULT_DATASET} if the shared data holds it, else the built-in
'{DEFAULT_BUILTIN}' (the choice is printed on stderr).

--frames K renders the C reference's default run: 3 sequences of K frames (3*K frames
in all; the first sequence turns about x by 3 degrees a frame, the second about y, the
third repeats the first view) and writes numbered files OUT_000.png, OUT_001.png, ...
(OUT.png itself is not written); with -o OUT.gif the frames go to one animated GIF
instead (imageio, volren[display]; --fps F, default 15).  The stats JSON then holds a list of per-frame stats,
the per-frame seconds, and compile_seconds = first frame minus the median of the rest.

Output: PNG (8-bit sRGB; CT grey, density maps in colour), TIFF (16-bit sRGB) or EXR
(float32 linear premultiplied RGBA).  With --c-reference the 8-bit pixels are written
as they are (no sRGB encoding) to PNG, TIFF or PGM, so the file matches the C
reference's output; EXR holds the same values / 255.  Files are written atomically.

Exit status 0 on success, 2 on any bad input (one line 'volren: error: ...' on stderr).
"""


def _add_input_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("input")
    g.add_argument("--spacing", nargs=3, type=_float("a voxel spacing", positive=True), metavar=("SX", "SY", "SZ"),
                   help="voxel size per axis, overriding what the file says (the default mode renders in "
                        "physical units, resampling to cubic voxels; --c-reference ignores spacing)")
    g.add_argument("--order", choices=("xyz", "zyx"), default=None,
                   help="axis order of a .npy, .raw or .zarr input: xyz (indexed [x, y, z]; the default for "
                        ".npy and .raw, where x varies fastest in the file) or zyx (indexed [z, y, x], as "
                        "image stacks usually are; the default for .zarr)")
    g.add_argument("--raw-shape", nargs=3, type=_int_at_least(3, "each side (voxels)"), metavar=("X", "Y", "Z"),
                   help="voxels per axis of a headerless .raw file (x varies fastest in the file)")
    g.add_argument("--raw-dtype", type=_dtype, default=None, metavar="DTYPE",
                   help="voxel type of a .raw file, e.g. uint8 (default), uint16, '<i2', '>f4'")


def _iso(s: str) -> tuple[float, float | None]:
    parts = s.split(":")
    try:
        if len(parts) > 2:
            raise ValueError
        value = float(parts[0])
        opacity = float(parts[1]) if len(parts) == 2 else None
    except ValueError:
        raise argparse.ArgumentTypeError(f"an isovalue is VALUE or VALUE:OPACITY, got {s!r}") from None
    if not math.isfinite(value) or (opacity is not None and not 0.0 <= opacity <= 1.0):
        raise argparse.ArgumentTypeError(f"an isovalue needs a finite VALUE and an OPACITY in [0, 1], got {s!r}")
    return value, opacity


def _add_tf_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("transfer function (default: the paper's for 8-bit data, else fitted to the "
                             "data's 0.5-99.5 percentile range)")
    g.add_argument("--ct-ramp", nargs=2, type=_float("a CT ramp end (data units)"), metavar=("LOW", "HIGH"),
                   help="region-boundary opacity rising from 0 at LOW to 1 at HIGH (data units; the paper's is "
                        "95 135 on 0-255), the gradient scale and thresholds scaled with it")
    g.add_argument("--iso", action="append", type=_iso, metavar="VALUE[:OPACITY]",
                   help="an isovalue surface (repeat for several, combined as nested shells; opacity by "
                        "default rising from 0.2 for the lowest to 0.85 for the highest)")
    g.add_argument("--thickness", type=_float("the surface thickness (voxels)", positive=True), default=1.5,
                   metavar="R", help="thickness of --iso surfaces in voxels (default 1.5)")
    g.add_argument("--colormap", metavar="NAME",
                   help="matplotlib colormap for the --iso surfaces' colours over the data range "
                        "(e.g. viridis; needs volren[display]); default: blue, green, orange")


def _add_work_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("simulator input (dashsim run)")
    g.add_argument("--work", metavar="FRAME.npz",
                   help="write the frame's work record for dashsim: its TileWork, or with --adaptive its "
                        "AdaptiveTrace (with --frames: FRAME_000.npz, ...)")
    g.add_argument("--accesses", action="store_true",
                   help="add each ray's memory reads to the --work record (volren.accesses: the paper's "
                        "array layout, for dashsim's memory model; replayed on the host, slower)")


def _work_path(args) -> Path | None:
    """The --work record path (None when not asked; numbered per frame with --frames);
    checks --accesses needs --work."""
    if args.accesses and not args.work:
        raise CLIError("--accesses adds memory traces to the --work record: it needs --work FRAME.npz")
    if not args.work:
        return None
    work = Path(args.work)
    if work.suffix.lower() != ".npz":
        raise CLIError(f"--work {str(work)!r}: the record is an .npz file")
    _check_parent(work, "--work")
    return work


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog=PROG, description="volren: a JAX volume ray tracer after Nieh & Levoy (1992).")
    sub = ap.add_subparsers(dest="command", metavar="{render,info}", parser_class=_Parser)

    r = sub.add_parser("render", help="render a volume to an image file",
                       description="Render a volume with the paper's orthographic view and write an image.",
                       epilog=_RENDER_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("input", nargs="?", metavar="INPUT", help="volume file or built-in name (see below)")
    r.add_argument("-o", "--output", required=True, metavar="OUT.png",
                   help="output image (.png, .tif, .tiff, .exr, .gif; .pgm with --c-reference)")
    view = r.add_argument_group("view")
    view.add_argument("--size", type=_int_at_least(2, "impossible camera: the image side (pixels)"), metavar="N",
                      help="image side in pixels (default: the C reference's side, round(|n-1|)+1 "
                           "for the working volume n; N renders the same extent with N pixels)")
    view.add_argument("--angles", nargs=2, type=_float("an angle (degrees)"), default=(90.0, -36.0),
                      metavar=("AX", "AY"), help="view angles in degrees (default: 90 -36, the paper's first frame)")
    view.add_argument("--frames", type=_int_at_least(1, "the number of frames per sequence"), metavar="K",
                      help="render the C reference's default run of 3*K frames to OUT_000.png ... (see below)")
    view.add_argument("--fps", type=_float("the frame rate", positive=True), metavar="F",
                      help="frames a second of an animated .gif output (default 15)")
    view.add_argument("--c-reference", action="store_true",
                      help="the C reference's exact classification, lighting and 8-bit pixels (DESIGN.md 3.1; CT only)")
    ad = r.add_argument_group("adaptive sampling (the paper's section 2)")
    ad.add_argument("--adaptive", action="store_true", help="adaptive image sampling")
    ad.add_argument("--threshold", type=_float("the threshold", nonneg=True), metavar="T",
                    help="colour difference (0-255) above which a region is subdivided (default 16; "
                         "with --c-reference at or above, as the C reference does)")
    ad.add_argument("--wmax", type=_int_at_least(1, "the region side (pixels)"), metavar="W",
                    help="largest region side in pixels, a power of two dividing --tile (default 4)")
    k = r.add_argument_group("kernel")
    k.add_argument("--tile", type=_int_at_least(1, "the tile side (pixels)"), default=8, metavar="TILE",
                   help="tile side in pixels (default: 8, the paper's)")
    k.add_argument("--step", type=_float("impossible camera: the sample step (voxels)", positive=True), default=1.0, metavar="S",
                   help="sample spacing along a ray in voxels (default: 1)")
    k.add_argument("--cutoff", type=_float("the opacity cutoff", unit_interval=True), default=0.95, metavar="A",
                   help="early ray termination once accumulated opacity exceeds A (default: 0.95)")
    k.add_argument("--no-octree", action="store_true", help="do not skip empty space with the octree")
    k.add_argument("--no-early-stop", action="store_true", help="no early ray termination")
    k.add_argument("--mip", action="store_true",
                   help="maximum-intensity projection of the data instead of compositing the transfer "
                        "function (grey; every sample in the volume; not with --c-reference or --adaptive)")
    r.add_argument("--debug", action="store_true", help="show the traceback of an internal error")
    r.add_argument("--stats", metavar="STATS.json",
                   help="write the frame's summed TileWork counters, timings and settings as JSON")
    _add_tf_options(r)
    _add_work_options(r)
    _add_input_options(r)

    i = sub.add_parser("info", help="describe a volume: shape, values, opacity and octree statistics",
                       description="Shape, value range, opacity (default classification) and octree statistics "
                                   "of a volume, and the C reference's image side.")
    i.add_argument("input", metavar="INPUT", help="volume file or built-in name")
    i.add_argument("--json", action="store_true", help="print JSON instead of text")
    i.add_argument("--debug", action="store_true", help="show the traceback of an internal error")
    _add_tf_options(i)
    _add_input_options(i)
    return ap


# --------------------------------------------------------------------------- helpers


def default_input() -> str:
    """``head-scaleddown2`` when the shared data holds it, else the built-in phantom."""
    from .volume import data_dir

    return DEFAULT_DATASET if (data_dir() / f"{DEFAULT_DATASET}.den").is_file() else DEFAULT_BUILTIN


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
    index = name[len(prefix):len(name) - len(suffix)] if name.startswith(prefix) and name.endswith(suffix) else ""
    if len(index) != len(first.stem) - len(b.path.stem) - 1 or not index.isdigit() or int(index) >= b.n:
        return None
    return str(a.path) if _same_file_key(a.path) == _same_file_key(frame_path(b.path, int(index), b.n)) else None


def _check_distinct(outputs: Sequence[_Output]) -> None:
    """No two outputs of one run may be the same file (resolved paths; numbered frames too)."""
    for i, a in enumerate(outputs):
        for b in outputs[i + 1:]:
            clash = _collision(a, b)
            if clash is not None:
                raise CLIError(f"{a.what} and {b.what} would both write {clash!r}: every output of a run must "
                               f"be a different file")


def _check_output_path(path: Path, allowed: Sequence[str], what: str) -> None:
    ext = path.suffix.lower()
    if ext not in allowed:
        raise CLIError(f"{what} {str(path)!r}: unknown image extension {path.suffix or '(none)'!r}; "
                       f"use one of {', '.join(allowed)}")
    _check_parent(path, what)


def _check_parent(path: Path, what: str) -> None:
    parent = path.parent
    if not parent.is_dir():
        raise CLIError(f"{what} {str(path)!r}: directory {str(parent)!r} does not exist")
    if path.is_dir():
        raise CLIError(f"{what} {str(path)!r} is a directory")


def _load(args) -> Any:
    """The volume named by ``args.input`` (with the .raw options)."""
    from .volume import load

    from .volume import file_suffix

    ext = file_suffix(args.input)
    is_raw = ext == ".raw"
    kw: dict[str, Any] = {}
    if is_raw:
        if args.raw_shape is None:
            raise CLIError(f"{args.input}: a .raw file needs --raw-shape X Y Z (and --raw-dtype, default uint8)")
        kw = dict(shape=tuple(args.raw_shape), dtype=args.raw_dtype if args.raw_dtype is not None else np.uint8)
    elif args.raw_shape is not None or args.raw_dtype is not None:
        raise CLIError(f"--raw-shape and --raw-dtype apply to .raw files only, not {args.input!r}")
    if args.order is not None:
        if ext not in (".npy", ".raw", ".zarr"):
            raise CLIError(f"--order applies to .npy, .raw and .zarr inputs only, not {args.input!r}")
        kw["order"] = args.order
    with _user_errors():
        volume = load(args.input, **kw)
        if args.spacing is not None:
            from .volume import Volume

            volume = Volume(volume.data, spacing=tuple(args.spacing), name=volume.name, kind=volume.kind)
        return volume


def _transfer_function(args, volume):
    """The transfer function the options ask for, or None for the default."""
    from .classify import ct_ramp_tf, iso_tf

    if args.ct_ramp is not None and args.iso:
        raise CLIError("--ct-ramp and --iso are two transfer functions: give one")
    if args.colormap is not None and not args.iso:
        raise CLIError("--colormap colours --iso surfaces: it needs --iso")
    if getattr(args, "c_reference", False) and args.iso:
        raise CLIError("--c-reference reproduces the C reference's CT classification: it takes --ct-ramp, not --iso")
    with _user_errors():
        if args.ct_ramp is not None:
            return ct_ramp_tf(*args.ct_ramp)
        if args.iso:
            values = [v for v, _ in args.iso]
            given = [o for _, o in args.iso]
            opacities = None if all(o is None for o in given) else [0.5 if o is None else o for o in given]
            return iso_tf(values, opacities, args.thickness, colormap=args.colormap, data=volume.data)
    return None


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
    from .images import to_display, write_gray8, write_image

    ext = path.suffix.lower()
    with _user_errors():  # the library's messages name the file
        if ext == ".exr":
            # float32 linear premultiplied RGBA (in C-reference mode: the 8-bit values / 255)
            write_image(path, frame.rgba)
        elif frame.c_reference:
            write_gray8(path, frame.pixels8())  # the C reference's 8-bit codes, as they are
        else:
            rgb = to_display(frame.rgba, "grey" if grey else "colour")
            write_image(path, rgb[..., :1] if grey else rgb)


# --------------------------------------------------------------------------- render


@dataclass
class _RenderJob:
    """What ``volren render`` was asked for, checked before any work (:func:`_render_options`)."""

    output: Path
    stats_path: Path | None
    options: Any  # volren.frame.RenderOptions
    adaptive: Any  # volren.adaptive.AdaptiveOptions or None
    fps: float = 15.0  # frames a second of an animated GIF output
    accesses: bool = False  # --work records carry each ray's memory reads
    n_frames: int = 1  # frames to render (3 * K with --frames K)
    sequence: bool = False  # --frames given
    work: Path | None = None  # --work (numbered per frame in a sequence)

    @property
    def gif(self) -> bool:
        return self.output.suffix.lower() == ".gif"

    def image_path(self, i: int) -> Path:
        """Frame ``i``'s image file (the one animated GIF for a .gif output)."""
        return frame_path(self.output, i, self.n_frames) if self.sequence and not self.gif else self.output

    def work_path(self, i: int) -> Path | None:
        """Frame ``i``'s --work record (None without --work)."""
        if self.work is None:
            return None
        return frame_path(self.work, i, self.n_frames) if self.sequence else self.work


def _render_options(args) -> _RenderJob:
    """The render settings from the arguments; checks that need no work first, so a bad
    invocation fails at once."""
    if not args.adaptive and (args.threshold is not None or args.wmax is not None):
        raise CLIError("--threshold and --wmax apply to adaptive sampling: they need --adaptive")
    out = Path(args.output)
    _check_output_path(out, C_REFERENCE_EXTS if args.c_reference else IMAGE_EXTS, "output")
    stats_path = Path(args.stats) if args.stats else None
    if stats_path is not None:
        _check_parent(stats_path, "--stats")
    work = _work_path(args)  # checked before any work
    sequence = args.frames is not None
    n_frames = 3 * args.frames if sequence else 1
    numbered = n_frames if sequence else None
    gif = out.suffix.lower() == ".gif"
    outputs = [_Output("the output frames" if sequence and not gif else "the output image", out,
                       None if gif else numbered)]
    if stats_path is not None:
        outputs.append(_Output("--stats", stats_path))
    if work is not None:
        outputs.append(_Output("--work", work, numbered))
    _check_distinct(outputs)

    from .adaptive import AdaptiveOptions
    from .frame import RenderOptions

    with _user_errors():
        if args.mip and (args.c_reference or args.adaptive):
            raise CLIError("--mip is a mode of its own: not with --c-reference or --adaptive")
        options = RenderOptions(tile=args.tile, step=args.step, cutoff=args.cutoff,
                                octree=not args.no_octree, early_stop=not args.no_early_stop,
                                mode="mip" if args.mip else "composite")
        adaptive = None
        if args.adaptive:
            # the C reference splits at >=, the paper at >
            adaptive = AdaptiveOptions(wmax=4 if args.wmax is None else args.wmax,
                                       threshold=16.0 if args.threshold is None else args.threshold,
                                       compare=">=" if args.c_reference else ">")
            if options.tile % adaptive.wmax:
                raise CLIError(f"--wmax {adaptive.wmax} must divide the tile size {options.tile}")
    if args.fps is not None and out.suffix.lower() != ".gif":
        raise CLIError("--fps sets the frame rate of an animated .gif output: it needs -o OUT.gif")
    return _RenderJob(output=out, stats_path=stats_path, options=options, adaptive=adaptive,
                      fps=15.0 if args.fps is None else args.fps, accesses=bool(args.accesses),
                      n_frames=n_frames, sequence=sequence, work=work)


def _render_frames(job: _RenderJob, scene, cameras, *, grey: bool,
                   progress: bool) -> tuple[list[dict], bool, Exception | None]:
    """Render and write every frame and its --work record, one camera at a time (a progress
    bar for sequences); their stats, whether Ctrl-C stopped the run, and the error that
    stopped it (the frames finished before either are kept; an animated GIF gets those)."""
    from .adaptive import render_adaptive
    from .frame import render

    shown: list[np.ndarray] = []
    it = cameras
    if progress:
        from tqdm import tqdm

        it = bar = tqdm(it, total=job.n_frames, desc="frames", unit="frame", file=sys.stderr, disable=None)
    frames_stats: list[dict] = []
    interrupted, error = False, None
    try:
        it = iter(it)
        for i in range(job.n_frames):
            with _user_errors(f"impossible camera (frame {i})"):  # cameras are made as needed
                cam = next(it, None)
            if cam is None:
                break
            with _user_errors(f"render failed (frame {i})" if job.sequence else "render failed"):
                frame = render(scene, cam, job.options) if job.adaptive is None else \
                    render_adaptive(scene, cam, job.options, job.adaptive)
            if job.gif:
                shown.append(frame.srgb8())
            else:
                _write_frame(job.image_path(i), frame, grey=grey)
            work_path = job.work_path(i)
            if work_path is not None:
                from .accesses import save_work

                with _user_errors(f"cannot write {work_path}"):
                    save_work(work_path, frame, scene, cam, job.options, accesses=job.accesses)
            frames_stats.append(dict(frame.stats))
    except KeyboardInterrupt:
        interrupted = True
    except Exception as exc:  # a bad input (CLIError) or a bug in frame len(frames_stats): keep the others
        if not frames_stats:
            raise
        error = exc
    finally:
        if progress:
            bar.close()
    if job.gif and shown:
        from .images import write_gif

        with _user_errors():
            write_gif(job.output, shown, fps=job.fps)
    return frames_stats, interrupted, error


_TOTALS = ("rays_cast", "rays_traced", "pixels_interpolated", "rays_hit", "samples",
           "cells_visited", "cells_skipped", "rays_early")


def _render_report(args, job: _RenderJob, volume, scene, frames_stats: list[dict],
                   paths: list[Path], angles: list[list[float]], sequence: bool) -> dict[str, Any]:
    """The ``--stats`` JSON of a render (one frame, or a sequence with per-frame stats)."""
    options, adaptive = job.options, job.adaptive
    seconds = [float(s["seconds"]) for s in frames_stats]
    height, width = frames_stats[0]["image"]
    ax, ay = args.angles
    report: dict[str, Any] = {
        "command": "render",
        "input": args.input,
        "volume": {"name": volume.name, "kind": volume.kind, "shape": list(volume.shape),
                   "dtype": str(volume.data.dtype)},
        "working_shape": list(scene.shape),
        "transfer_function": {"type": type(scene.tf).__name__, **_tf_settings(scene.tf)},
        "spacing": list(volume.spacing),
        "voxel": list(scene.voxel),
        "image": {"width": int(width), "height": int(height)},
        "options": {"size": args.size, "angles": [ax, ay], "frames": args.frames,
                    "c_reference": bool(args.c_reference),
                    "adaptive": None if adaptive is None else {
                        "wmax": adaptive.wmax, "threshold": adaptive.threshold, "compare": adaptive.compare},
                    "tile": options.tile, "step": options.step, "cutoff": options.cutoff,
                    "octree": options.octree, "early_stop": options.early_stop,
                    "batch_tiles": options.batch_tiles},
        "prep_seconds": float(scene.prep_seconds),
    }
    if sequence:
        rest = seconds[1:]
        median_rest = statistics.median(rest) if rest else None
        for s, a, p in zip(frames_stats, angles, paths):
            s["angles"] = a
            s["file"] = str(p)
        report.update(
            outputs=sorted({str(p) for p in paths}, key=[str(p) for p in paths].index),
            frames=frames_stats,
            frame_seconds=seconds,
            median_frame_seconds=median_rest,
            compile_seconds=(seconds[0] - median_rest) if median_rest is not None else None,
            totals={k: int(sum(s[k] for s in frames_stats)) for k in _TOTALS},
        )
    else:
        report.update(output=str(job.output), stats=frames_stats[0])
    return report


def _print_summary(report: dict[str, Any], paths: list[Path], sequence: bool) -> None:
    """One line on stdout: what was written, rays, samples and the frame time."""
    width, height = report["image"]["width"], report["image"]["height"]
    if sequence:
        seconds = report["frame_seconds"]
        ms = 1e3 * (report["median_frame_seconds"] or seconds[0])
        rays = report["totals"]["rays_traced"] / len(seconds)
        samples = report["totals"]["samples"] / len(seconds)
        where = f"{paths[0]} ... {paths[-1]}" if paths[0] != paths[-1] else f"to {paths[0]}"
        print(f"wrote {len(paths)} frames {where}: {width} x {height}, "
              f"{rays:.0f} rays, {samples:.0f} samples per frame, {ms:.1f} ms per frame "
              f"(median after the first; first {1e3 * seconds[0]:.1f} ms includes compilation)")
    else:
        s = report["stats"]
        print(f"wrote {report['output']}: {width} x {height}, {s['rays_traced']} rays traced, "
              f"{s['samples']} samples, {1e3 * float(s['seconds']):.1f} ms per frame "
              f"(first frame: includes compilation)")


def _internal_error(exc: BaseException) -> str:
    return f"internal error: {type(exc).__name__}: {exc}"


def _render(args) -> int:
    job = _render_options(args)

    from .camera import iter_reference_sequence, orthographic, reference_angles
    from .scene import prepare

    if args.input is None:
        args.input = default_input()
        print(f"{PROG}: no INPUT given, using {args.input!r}", file=sys.stderr)
    volume = _load(args)
    if args.c_reference and volume.kind != "ct":
        raise CLIError(f"--c-reference reproduces the C reference's CT classification; "
                       f"{volume.name or args.input!r} is a {volume.kind} volume")
    tf = _transfer_function(args, volume)
    with _user_errors(f"cannot prepare {volume.name or args.input!r}"):
        scene = prepare(volume, tf, c_reference=args.c_reference)
    ax, ay = args.angles
    with _user_errors("impossible camera"):  # the first camera is checked here, the rest as made
        if args.frames is None:
            cameras = iter([orthographic(scene.shape, ax, ay, size=args.size, step=args.step)])
        else:
            cameras = iter_reference_sequence(scene.shape, args.frames, ax, ay, size=args.size, step=args.step)
    sequence = job.sequence

    frames_stats, interrupted, error = _render_frames(job, scene, cameras, grey=not scene.coloured,
                                                      progress=sequence)
    done = len(frames_stats)
    if not done:
        _print_error("interrupted before the first frame was finished; nothing written")
        return 130
    paths = [job.image_path(i) for i in range(done)]
    angles = [list(a) for a, _ in zip(reference_angles(args.frames, ax, ay), range(done))] if sequence \
        else [[ax, ay]]
    report = _render_report(args, job, volume, scene, frames_stats, paths, angles, sequence)
    if interrupted:
        report.update(interrupted=True, frames_requested=job.n_frames)
    bug = error is not None and not isinstance(error, CLIError)
    if error is not None:
        report.update(error=_internal_error(error) if bug else str(error), failed_frame=done,
                      frames_requested=job.n_frames)
    if job.stats_path is not None:
        with _user_errors(f"cannot write {job.stats_path}"):
            _write_json_atomic(job.stats_path, report)
    if error is not None:
        stats = f" and their stats in {job.stats_path}" if job.stats_path is not None else ""
        kept = f"(kept the {done} frames before it{stats})"
        if not bug:
            raise CLIError(f"{error} {kept}")
        if args.debug:
            raise error
        _print_error(f"frame {done}: {_internal_error(error)} {kept} (a bug in volren; rerun with --debug "
                     f"for the traceback)")
        return 1
    if interrupted:
        where = f"{paths[0]} ... {paths[-1]}" if paths[0] != paths[-1] else f"{paths[0]}"
        stats = f", their stats in {job.stats_path}" if job.stats_path is not None else ""
        print(f"{PROG}: interrupted after {done} of {job.n_frames} frames: kept {where}{stats}", file=sys.stderr)
        return 130
    _print_summary(report, paths, sequence)
    return 0


# --------------------------------------------------------------------------- info


def info_dict(volume, tf=None) -> dict[str, Any]:
    """What ``volren info`` reports, JSON-ready."""
    from .camera import reference_side
    from .scene import prepare
    from .volume import describe

    with _user_errors(f"cannot classify {volume.name!r}"):
        scene = prepare(volume, tf)
    opacity = np.asarray(scene.classified.opacity)
    nonzero = int(np.count_nonzero(opacity))
    levels = scene.octree.levels
    return {
        "volume": describe(volume),
        "working_shape": list(scene.shape),
        "transfer_function": type(scene.tf).__name__,
        "transfer_function_settings": _tf_settings(scene.tf),
        "opacity": {
            "voxels": int(opacity.size),
            "nonzero_voxels": nonzero,
            "nonzero_fraction": nonzero / opacity.size if opacity.size else 0.0,
            "max": float(opacity.max()) / 255.0 if opacity.size else 0.0,
            "max_uint8": int(opacity.max()) if opacity.size else 0,
        },
        "octree": {
            "levels": len(levels),
            "top": scene.octree.top,
            "level_shapes": [list(lv.shape) for lv in levels],
            "occupied": list(scene.octree.occupied_counts()),
            "cells": [int(lv.size) for lv in levels],
        },
        "voxel": list(scene.voxel),
        "c_reference_side": reference_side(tuple(n - 2 for n in volume.shape)),
        "prep_seconds": float(scene.prep_seconds),
    }


def _tf_settings(tf) -> dict[str, Any]:
    from dataclasses import asdict

    return asdict(tf)


def _format_info(d: dict[str, Any]) -> str:
    v, op, oc = d["volume"], d["opacity"], d["octree"]
    x = " x ".join
    lines = [
        f"name            {v['name']}",
        f"kind            {v['kind']} ({d['transfer_function']} classification)",
        f"shape           {x(map(str, v['shape']))} voxels, {v['dtype']}, {v['nbytes']} bytes",
        f"values          min {v['min']:g}, max {v['max']:g}, mean {v['mean']:.4g}",
        f"spacing         {x(f'{s:g}' for s in v['spacing'])}",
        f"working shape   {x(map(str, d['working_shape']))} ("
        + ("input" if len(set(v['spacing'])) == 1 else f"resampled to cubic voxels of {d['voxel'][0]:.4g}")
        + " minus 1 voxel on every side)",
        f"opacity         {100 * op['nonzero_fraction']:.2f}% of voxels non-zero "
        f"({op['nonzero_voxels']} of {op['voxels']}), max {op['max']:.4f} ({op['max_uint8']}/255)",
        f"octree          {oc['levels']} levels (0 ... {oc['top']}), occupied / cells per level:",
    ]
    for level, (shape, occ, cells) in enumerate(zip(oc["level_shapes"], oc["occupied"], oc["cells"])):
        lines.append(f"  level {level:<2d}      {occ:>10d} / {cells:<10d} ({x(map(str, shape))})")
    side = d["c_reference_side"]
    lines.append(f"C-ref image     {side} x {side}")
    return "\n".join(lines)


def _info(args) -> int:
    volume = _load(args)
    d = info_dict(volume, _transfer_function(args, volume))
    text = json.dumps(d, indent=2, default=_json_default) if args.json else _format_info(d)
    print(text)
    sys.stdout.flush()  # a closed pipe shows here, inside main, not at interpreter exit
    return 0


# --------------------------------------------------------------------------- main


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
            use_cpu_devices()  # before anything starts JAX: one XLA CPU device per core
        except VolrenError as exc:
            raise CLIError(str(exc)) from None
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            use_compilation_cache()  # $VOLREN_CACHE_DIR (off: none), else ~/.cache/volren/jax
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning  # one line 'volren: warning: ...'
            return _render(args) if args.command == "render" else _info(args)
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


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
