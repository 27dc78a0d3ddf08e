"""The ``volren render`` command: load and prepare the volume, make the cameras, render
and write frame by frame, then the report and the exit status (Ctrl-C and a failing
later frame keep the frames finished)."""

from __future__ import annotations

import sys

import numpy as np

from .errors import PROG, CLIError, _internal_error, _print_error, _user_errors
from .inputs import _load, _transfer_function, default_input
from .job import _render_options, _RenderJob
from .outputs import _write_frame, _write_json_atomic
from .report import _print_summary, _render_report


def _render_frames(
    job: _RenderJob, scene, cameras, *, grey: bool, progress: bool
) -> tuple[list[dict], bool, Exception | None]:
    """Render and write every frame and its --work record, one camera at a time (a progress
    bar for sequences); their stats, whether Ctrl-C stopped the run, and the error that
    stopped it (the frames finished before either are kept; an animated GIF gets those).
    Over several processes each renders its share and only process 0 writes."""
    from .. import distributed
    from ..adaptive import render_adaptive
    from ..rendering import render

    writes = distributed.is_main()
    progress = progress and writes

    def checked(it):  # the cameras, made as needed; an impossible one names its frame
        for i in range(job.n_frames):
            with _user_errors(f"impossible camera (frame {i})"):
                cam = next(it, None)
            if cam is None:
                return
            yield i, cam

    def one(item):
        i, cam = item
        with _user_errors(f"render failed (frame {i})" if job.sequence else "render failed"):
            return cam, (
                render(scene, cam, job.options)
                if job.adaptive is None
                else render_adaptive(scene, cam, job.options, job.adaptive)
            )

    items = checked(iter(cameras))
    frames = (
        distributed.split_frames(one, items)
        if job.split == "frames" and distributed.process_count() > 1
        else map(one, items)
    )
    shown: list[np.ndarray] = []
    if progress:
        from tqdm import tqdm

        frames = bar = tqdm(frames, total=job.n_frames, desc="frames", unit="frame", file=sys.stderr, disable=None)
    frames_stats: list[dict] = []
    interrupted, error = False, None
    try:
        for i, (cam, frame) in enumerate(frames):
            if job.gif:
                shown.append(frame.srgb8())
            elif writes:
                _write_frame(job.image_path(i), frame, grey=grey)
            work_path = job.work_path(i)
            if work_path is not None and writes:
                from ..access_trace import save_work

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
    if job.gif and shown and writes:
        from ..images import write_gif

        with _user_errors():
            write_gif(job.output, shown, fps=job.fps)
    return frames_stats, interrupted, error


def _render(args) -> int:
    job = _render_options(args)

    from ..camera import iter_reference_sequence, orthographic, reference_angles
    from ..scene import prepare

    if args.input is None:
        args.input = default_input()
        print(f"{PROG}: no INPUT given, using {args.input!r}", file=sys.stderr)
    volume = _load(args)
    if args.c_reference and volume.kind != "ct":
        raise CLIError(
            f"--c-reference reproduces the C reference's CT classification; "
            f"{volume.name or args.input!r} is a {volume.kind} volume"
        )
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

    frames_stats, interrupted, error = _render_frames(job, scene, cameras, grey=not scene.coloured, progress=sequence)
    done = len(frames_stats)
    if not done:
        _print_error("interrupted before the first frame was finished; nothing written")
        return 130
    paths = [job.image_path(i) for i in range(done)]
    angles = [list(a) for a, _ in zip(reference_angles(args.frames, ax, ay), range(done))] if sequence else [[ax, ay]]
    report = _render_report(args, job, volume, scene, frames_stats, paths, angles, sequence)
    if interrupted:
        report.update(interrupted=True, frames_requested=job.n_frames)
    bug = error is not None and not isinstance(error, CLIError)
    if error is not None:
        report.update(
            error=_internal_error(error) if bug else str(error), failed_frame=done, frames_requested=job.n_frames
        )
    from .. import distributed

    main = distributed.is_main()  # process 0 writes and reports; the others only take part
    if job.stats_path is not None and main:
        with _user_errors(f"cannot write {job.stats_path}"):
            _write_json_atomic(job.stats_path, report)
    if error is not None:
        stats = f" and their stats in {job.stats_path}" if job.stats_path is not None else ""
        kept = f"(kept the {done} frames before it{stats})"
        if not bug:
            raise CLIError(f"{error} {kept}")
        if args.debug:
            raise error
        _print_error(
            f"frame {done}: {_internal_error(error)} {kept} (a bug in volren; rerun with --debug for the traceback)"
        )
        return 1
    if not main:
        return 130 if interrupted else 0
    if interrupted:
        where = f"{paths[0]} ... {paths[-1]}" if paths[0] != paths[-1] else f"{paths[0]}"
        stats = f", their stats in {job.stats_path}" if job.stats_path is not None else ""
        print(f"{PROG}: interrupted after {done} of {job.n_frames} frames: kept {where}{stats}", file=sys.stderr)
        return 130
    _print_summary(report, paths, sequence)
    return 0
