"""The argparse parser of ``volren render`` and ``volren info``: the option types (each
checks its value and names the option's meaning in its message), the option groups the
two commands share, and :func:`build_parser`."""

from __future__ import annotations

import argparse
import math
import re

import numpy as np

from .errors import PROG, _print_error
from .inputs import DEFAULT_BUILTIN, DEFAULT_DATASET

# A value that starts with "-" is a number, not an option, when it reads as one as a user
# types it: -5, -.5, -5e2, -1.5E-3, and an --iso VALUE:OPACITY such as -0.5:0.3.  argparse's
# own test (-5, -.5 only) takes "-5e2" for an unknown option.
_NUMBER = r"(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?"
_NEGATIVE_NUMBER = re.compile(rf"^-{_NUMBER}(:[-+]?{_NUMBER})?$")


class _Parser(argparse.ArgumentParser):
    """argparse, but errors are one line ``volren: error: ...`` (exit status 2), and negative
    numbers in every notation are values (:data:`_NEGATIVE_NUMBER`)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE_NUMBER  # read by argparse when it splits options

    def error(self, message: str):
        _print_error(f"{message} (see '{self.prog} --help')")
        raise SystemExit(2)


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
    g.add_argument(
        "--spacing",
        nargs=3,
        type=_float("a voxel spacing", positive=True),
        metavar=("SX", "SY", "SZ"),
        help="voxel size per axis, overriding what the file says (the default mode renders in "
        "physical units, resampling to cubic voxels; --c-reference ignores spacing)",
    )
    g.add_argument(
        "--order",
        choices=("xyz", "zyx"),
        default=None,
        help="axis order of a .npy, .raw or .zarr input: xyz (indexed [x, y, z]; the default for "
        ".npy and .raw, where x varies fastest in the file) or zyx (indexed [z, y, x], as "
        "image stacks usually are; the default for .zarr)",
    )
    g.add_argument(
        "--raw-shape",
        nargs=3,
        type=_int_at_least(3, "each side (voxels)"),
        metavar=("X", "Y", "Z"),
        help="voxels per axis of a headerless .raw file (x varies fastest in the file)",
    )
    g.add_argument(
        "--raw-dtype",
        type=_dtype,
        default=None,
        metavar="DTYPE",
        help="voxel type of a .raw file, e.g. uint8 (default), uint16, '<i2', '>f4'",
    )


def _add_tf_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group(
        "transfer function (default: the paper's for 8-bit data, else fitted to the data's 0.5-99.5 percentile range)"
    )
    g.add_argument(
        "--ct-ramp",
        nargs=2,
        type=_float("a CT ramp end (data units)"),
        metavar=("LOW", "HIGH"),
        help="region-boundary opacity rising from 0 at LOW to 1 at HIGH (data units; the paper's is "
        "95 135 on 0-255), the gradient scale and thresholds scaled with it",
    )
    g.add_argument(
        "--iso",
        action="append",
        type=_iso,
        metavar="VALUE[:OPACITY]",
        help="an isovalue surface (repeat for several, combined as nested shells; opacity by "
        "default rising from 0.2 for the lowest to 0.85 for the highest)",
    )
    g.add_argument(
        "--thickness",
        type=_float("the surface thickness (voxels)", positive=True),
        default=1.5,
        metavar="R",
        help="thickness of --iso surfaces in voxels (default 1.5)",
    )
    g.add_argument(
        "--colormap",
        metavar="NAME",
        help="matplotlib colormap for the --iso surfaces' colours over the data range "
        "(e.g. viridis; needs volren[display]); default: blue, green, orange",
    )


def _add_work_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("simulator input (dashsim run)")
    g.add_argument(
        "--work",
        metavar="FRAME.npz",
        help="write the frame's work record for dashsim: its TileWork, or with --adaptive its "
        "AdaptiveTrace (with --frames: FRAME_000.npz, ...)",
    )
    g.add_argument(
        "--accesses",
        action="store_true",
        help="add each ray's memory reads to the --work record (volren.access_trace: the paper's "
        "array layout, for dashsim's memory model; replayed on the host, slower)",
    )


def _add_distributed_options(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group(
        "several processes or hosts (jax.distributed; default from $VOLREN_COORDINATOR, "
        "$VOLREN_NUM_PROCESSES, $VOLREN_PROCESS_ID)"
    )
    g.add_argument(
        "--coordinator",
        metavar="HOST:PORT",
        help="address of process 0, where the processes of one run meet (the same in each)",
    )
    g.add_argument(
        "--num-processes",
        type=_int_at_least(1, "the number of processes"),
        metavar="N",
        help="processes in the run (the same in each); each renders on its local devices",
    )
    g.add_argument(
        "--process-id",
        type=_int_at_least(0, "the process id"),
        metavar="I",
        help="this process's number, 0 to N-1; only process 0 writes outputs",
    )
    g.add_argument(
        "--split",
        choices=("tiles", "frames"),
        default="tiles",
        help="tiles: each frame's tiles over the devices of every process (default); frames: "
        "each process renders whole frames of a --frames sequence (throughput)",
    )
    g.add_argument(
        "--distributed-timeout",
        type=_float("the timeout (seconds)", positive=True),
        metavar="S",
        help="seconds to wait for the other processes to join, and for each answer, before "
        "exiting with one line (default: $VOLREN_DISTRIBUTED_TIMEOUT, else 300)",
    )


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog=PROG, description="volren: a JAX volume ray tracer after Nieh & Levoy (1992).")
    sub = ap.add_subparsers(dest="command", metavar="{render,info}", parser_class=_Parser)

    r = sub.add_parser(
        "render",
        help="render a volume to an image file",
        description="Render a volume with the paper's orthographic view and write an image.",
        epilog=_RENDER_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    r.add_argument("input", nargs="?", metavar="INPUT", help="volume file or built-in name (see below)")
    r.add_argument(
        "-o",
        "--output",
        required=True,
        metavar="OUT.png",
        help="output image (.png, .tif, .tiff, .exr, .gif; .pgm with --c-reference)",
    )
    view = r.add_argument_group("view")
    view.add_argument(
        "--size",
        type=_int_at_least(2, "impossible camera: the image side (pixels)"),
        metavar="N",
        help="image side in pixels (default: the C reference's side, round(|n-1|)+1 "
        "for the working volume n; N renders the same extent with N pixels)",
    )
    view.add_argument(
        "--angles",
        nargs=2,
        type=_float("an angle (degrees)"),
        default=(90.0, -36.0),
        metavar=("AX", "AY"),
        help="view angles in degrees (default: 90 -36, the paper's first frame)",
    )
    view.add_argument(
        "--frames",
        type=_int_at_least(1, "the number of frames per sequence"),
        metavar="K",
        help="render the C reference's default run of 3*K frames to OUT_000.png ... (see below)",
    )
    view.add_argument(
        "--fps",
        type=_float("the frame rate", positive=True),
        metavar="F",
        help="frames a second of an animated .gif output (default 15)",
    )
    view.add_argument(
        "--c-reference",
        action="store_true",
        help="the C reference's exact classification, lighting and 8-bit pixels (CT only; docs/c-reference.md)",
    )
    ad = r.add_argument_group("adaptive sampling (the paper's section 2)")
    ad.add_argument("--adaptive", action="store_true", help="adaptive image sampling")
    ad.add_argument(
        "--threshold",
        type=_float("the threshold", nonneg=True),
        metavar="T",
        help="colour difference (0-255) above which a region is subdivided (default 16; "
        "with --c-reference at or above, as the C reference does)",
    )
    ad.add_argument(
        "--wmax",
        type=_int_at_least(1, "the region side (pixels)"),
        metavar="W",
        help="largest region side in pixels, a power of two dividing --tile (default 4)",
    )
    k = r.add_argument_group("kernel")
    k.add_argument(
        "--tile",
        type=_int_at_least(1, "the tile side (pixels)"),
        default=8,
        metavar="TILE",
        help="tile side in pixels (default: 8, the paper's)",
    )
    k.add_argument(
        "--step",
        type=_float("impossible camera: the sample step (voxels)", positive=True),
        default=1.0,
        metavar="S",
        help="sample spacing along a ray in voxels (default: 1)",
    )
    k.add_argument(
        "--cutoff",
        type=_float("the opacity cutoff", unit_interval=True),
        default=0.95,
        metavar="A",
        help="early ray termination once accumulated opacity exceeds A (default: 0.95)",
    )
    k.add_argument("--no-octree", action="store_true", help="do not skip empty space with the octree")
    k.add_argument("--no-early-stop", action="store_true", help="no early ray termination")
    k.add_argument(
        "--mip",
        action="store_true",
        help="maximum-intensity projection of the data instead of compositing the transfer "
        "function (grey; every sample in the volume; not with --c-reference or --adaptive)",
    )
    r.add_argument("--debug", action="store_true", help="show the traceback of an internal error")
    r.add_argument(
        "--stats", metavar="STATS.json", help="write the frame's summed TileWork counters, timings and settings as JSON"
    )
    _add_tf_options(r)
    _add_work_options(r)
    _add_input_options(r)
    _add_distributed_options(r)

    i = sub.add_parser(
        "info",
        help="describe a volume: shape, values, opacity and octree statistics",
        description="Shape, value range, opacity (default classification) and octree statistics "
        "of a volume, and the C reference's image side.",
    )
    i.add_argument("input", metavar="INPUT", help="volume file or built-in name")
    i.add_argument("--json", action="store_true", help="print JSON instead of text")
    i.add_argument("--debug", action="store_true", help="show the traceback of an internal error")
    _add_tf_options(i)
    _add_input_options(i)
    return ap
