"""Bit-identity records: save a frame's images and counters, or compare with saved ones.

Refactors and kernel rewrites must keep every image and counter bit-identical.  This
script renders a fixed set of cases and writes, per case, an ``.npz`` of everything the
public API returns that is not a timing: the frame's ``rgba`` (float32, compared bit for
bit), the TileWork counters, the summed stats counters and, for adaptive frames, every
array of the AdaptiveTrace.  ``--compare DIR`` renders again and reports every array
that differs (exit status 1 if any does).

    .venv/bin/python bench/identity.py --save DIR      # before the change
    .venv/bin/python bench/identity.py --compare DIR   # after it

Cases (the C reference's first view, ``orthographic(shape, 90, -36)``): head-scaleddown2,
headsmall and head in C-reference mode, head-scaleddown2 and 1UBI in the default mode;
each nonadaptive and adaptive (wmax 4, threshold 16; ``>=`` in C-reference mode), plus
head-scaleddown2 at tile 4 and a rotated view, and the two default-mode cases again in voxel
geometry (``NAME@voxels``: unit spacing, as every case rendered before volumes carried their
spacing).  ``--quick`` keeps the small cases only.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if __name__ == "__main__" and not __package__:  # run as a file (python bench/NAME.py), not -m:
    sys.path[0] = str(Path(__file__).resolve().parents[1])  # import bench and volren from the checkout

import volren  # noqa: E402
from bench.cases import FIRST_VIEW  # noqa: E402

volren.use_cpu_devices()

# name, dataset, c_reference, angles, tile
CASES = (
    ("head2-cref", "head-scaleddown2", True, FIRST_VIEW, 8),
    ("head2-cref-tile4", "head-scaleddown2", True, FIRST_VIEW, 4),
    ("head2-cref-rot", "head-scaleddown2", True, (63.0, 20.0), 8),
    ("head2", "head-scaleddown2", False, FIRST_VIEW, 8),
    ("headsmall-cref", "headsmall", True, FIRST_VIEW, 8),
    ("head-cref", "head", True, FIRST_VIEW, 8),
    ("1ubi", "1ubi", False, FIRST_VIEW, 8),
)
# Cases rendered in voxel geometry (unit spacing): the default mode renders in physical
# units since volumes carry their spacing, so these compare with records of the default-mode
# cases saved before that change (``--compare DIR`` reads ``head2.npz`` for ``head2@voxels``).
VOXEL_CASES = (
    ("head2@voxels", "head-scaleddown2", False, FIRST_VIEW, 8),
    ("1ubi@voxels", "1ubi", False, FIRST_VIEW, 8),
)
QUICK = ("head2-cref", "head2-cref-tile4", "head2-cref-rot", "head2@voxels")
STATS = (
    "rays_cast",
    "rays_traced",
    "pixels_interpolated",
    "rays_hit",
    "samples",
    "cells_visited",
    "cells_skipped",
    "rays_early",
    "shading_entries",
    "tiles",
)
WORK = (
    "rays_cast",
    "rays_traced",
    "pixels_interpolated",
    "rays_hit",
    "samples",
    "cells_visited",
    "cells_skipped",
    "rays_early",
)


def _api():
    """The render entry points, wherever the current layout keeps them."""
    render = volren.render if callable(volren.render) else volren.render.render
    try:
        from volren import AdaptiveOptions, render_adaptive
    except ImportError:
        from volren.adaptive import AdaptiveOptions, render_adaptive
    return render, render_adaptive, AdaptiveOptions


def _trace_arrays(trace) -> dict:
    names = [
        n
        for n in (
            "region_size",
            "region_xy",
            "region_tile",
            "region_corners",
            "region_split",
            "region_parent",
            "traced",
            "traced_level",
            "samples",
            "cells_visited",
            "cells_skipped",
            "colour",
        )
        if hasattr(trace, n)
    ]
    return {"trace_" + n: np.asarray(getattr(trace, n)) for n in names}


def record(case) -> dict:
    """Every non-timing array of the case's nonadaptive and adaptive frames."""
    name, ds, cref, (ax, ay), tile = case
    render, render_adaptive, AdaptiveOptions = _api()
    vol = volren.dataset(ds)
    if name.endswith("@voxels"):
        vol = volren.Volume(vol.data, name=vol.name, kind=vol.kind)
    scene = volren.prepare(vol, c_reference=cref)
    cam = volren.orthographic(scene.shape, ax, ay)
    opts = volren.RenderOptions(tile=tile)
    out = {}
    full = render(scene, cam, opts)
    ad = render_adaptive(scene, cam, opts, adaptive=AdaptiveOptions(compare=">=" if cref else ">"))
    for tag, fr in (("full", full), ("adaptive", ad)):
        out[f"{tag}_rgba"] = np.asarray(fr.rgba)
        for k in WORK:
            out[f"{tag}_work_{k}"] = np.asarray(getattr(fr.work, k))
        out[f"{tag}_stats"] = np.array([int(fr.stats.get(k, fr.work.totals().get(k, -1))) for k in STATS])
    out.update(_trace_arrays(ad.trace))
    return out


def compare(saved: dict, now: dict) -> list[str]:
    bad = []
    for k in sorted(set(saved) | set(now)):
        if k not in now:
            bad.append(f"{k}: missing now")
        elif k not in saved:
            bad.append(f"{k}: new (not in the saved record)")
        else:
            a, b = saved[k], now[k]
            if a.shape != b.shape or a.dtype != b.dtype:
                bad.append(f"{k}: {a.dtype}{a.shape} saved, {b.dtype}{b.shape} now")
            elif a.tobytes() != b.tobytes():
                n = int(np.count_nonzero(a != b)) if a.shape else 1
                bad.append(f"{k}: {n} of {a.size} elements differ")
    return bad


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--save", metavar="DIR", help="write the records to DIR")
    g.add_argument("--compare", metavar="DIR", help="compare with the records in DIR")
    ap.add_argument("--quick", action="store_true", help="the head-scaleddown2 cases only")
    ap.add_argument("--cases", help="comma-separated case names (default: all)")
    args = ap.parse_args(argv)
    cases = [
        c
        for c in CASES + VOXEL_CASES
        if (not args.quick or c[0] in QUICK) and (not args.cases or c[0] in args.cases.split(","))
    ]
    failed = 0
    for case in cases:
        now = record(case)
        if args.save:
            d = Path(args.save)
            d.mkdir(parents=True, exist_ok=True)
            np.savez_compressed(d / f"{case[0]}.npz", **now)
            print(f"{case[0]}: saved {len(now)} arrays")
            continue
        path = Path(args.compare) / f"{case[0]}.npz"
        if not path.exists() and "@" in case[0]:
            path = path.with_name(case[0].split("@")[0] + ".npz")
        if not path.exists():
            print(f"{case[0]}: no saved record at {path}")
            failed += 1
            continue
        with np.load(path) as z:
            saved = {k: z[k] for k in z.files}
        bad = compare(saved, now)
        print(f"{case[0]}: " + ("identical" if not bad else "DIFFERS\n  " + "\n  ".join(bad)))
        failed += bool(bad)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
