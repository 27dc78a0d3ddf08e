"""``volren render``'s arguments checked and turned into a :class:`_RenderJob` (render and
adaptive options, output paths per frame) before any work, so a bad invocation fails at
once."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import CLIError, _user_errors
from .outputs import (
    C_REFERENCE_EXTS,
    IMAGE_EXTS,
    _check_distinct,
    _check_output_path,
    _check_parent,
    _Output,
    frame_path,
)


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


def _check_numbered(o: _Output) -> None:
    """The existing files among ``o``'s numbered frames, checked as outputs (one listing of
    the folder: a sequence may have millions of frames, and only existing files can be
    inputs or other than regular files)."""
    n = o.n
    assert n is not None  # (called for numbered outputs only)
    first = frame_path(o.path, 0, n)
    _check_parent(first, o.what)  # the folder
    prefix, suffix = o.path.stem + "_", o.path.suffix
    digits = len(first.stem) - len(prefix)
    try:
        names = [e.name for e in os.scandir(o.path.parent)]
    except OSError:
        return
    for name in names:
        index = name[len(prefix) : len(name) - len(suffix)]
        if (
            name.startswith(prefix)
            and name.endswith(suffix)
            and len(index) == digits
            and index.isdigit()
            and int(index) < n
        ):
            _check_parent(o.path.with_name(name), o.what)


@dataclass
class _RenderJob:
    """What ``volren render`` was asked for, checked before any work (:func:`_render_options`)."""

    output: Path
    stats_path: Path | None
    options: Any  # volren.rendering.RenderOptions
    adaptive: Any  # volren.adaptive.AdaptiveOptions or None
    fps: float = 15.0  # frames a second of an animated GIF output
    accesses: bool = False  # --work records carry each ray's memory reads
    n_frames: int = 1  # frames to render (3 * K with --frames K)
    sequence: bool = False  # --frames given
    work: Path | None = None  # --work (numbered per frame in a sequence)
    split: str = "tiles"  # over several processes: each frame's tiles, or whole frames (--split)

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
    outputs = [
        _Output("the output frames" if sequence and not gif else "the output image", out, None if gif else numbered)
    ]
    if stats_path is not None:
        outputs.append(_Output("--stats", stats_path))
    if work is not None:
        outputs.append(_Output("--work", work, numbered))
    _check_distinct(outputs)
    for o in outputs:  # the numbered frame files that exist: none may be an input or other than a file
        if o.n is not None:
            _check_numbered(o)

    from ..adaptive import AdaptiveOptions
    from ..rendering import RenderOptions
    from ..rules import rules_for

    rules = rules_for(args.c_reference)  # what prepare will make of --c-reference (volren.rules)

    with _user_errors():
        if args.mip and (not rules.mip or args.adaptive):
            raise CLIError("--mip is a mode of its own: not with --c-reference or --adaptive")
        options = RenderOptions(
            tile=args.tile,
            step=args.step,
            cutoff=args.cutoff,
            octree=not args.no_octree,
            early_stop=not args.no_early_stop,
            mode="mip" if args.mip else "composite",
        )
        adaptive = None
        if args.adaptive:
            # the rules' comparison: the C reference splits at >=, the paper at >
            adaptive = AdaptiveOptions(
                wmax=4 if args.wmax is None else args.wmax,
                threshold=16.0 if args.threshold is None else args.threshold,
                compare=rules.compare,
            )
            if options.tile % adaptive.wmax:
                raise CLIError(f"--wmax {adaptive.wmax} must divide the tile size {options.tile}")
    if args.split == "frames" and not sequence:
        raise CLIError("--split frames gives each process whole frames of a sequence: it needs --frames K")
    if args.fps is not None and out.suffix.lower() != ".gif":
        raise CLIError("--fps sets the frame rate of an animated .gif output: it needs -o OUT.gif")
    if args.fps is not None:
        from ..images import check_gif_fps

        with _user_errors():  # before any frame is rendered, not after all of them
            check_gif_fps(args.fps, "--fps")
    return _RenderJob(
        output=out,
        stats_path=stats_path,
        options=options,
        adaptive=adaptive,
        fps=15.0 if args.fps is None else args.fps,
        accesses=bool(args.accesses),
        n_frames=n_frames,
        sequence=sequence,
        work=work,
        split=args.split,
    )
