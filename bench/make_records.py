"""Render the paper's cases and save their simulator inputs under bench/out/records/.

For head (256 x 256 x 226, 423 x 423) and headsmall (128 x 128 x 113, 209 x 209) in the C
reference's geometry and rules, and the 1UBI density map (300 x 300 x 91) in the default
mode: the nonadaptive frame's TileWork (``NAME.npz``) and the adaptive frame's TileWork
and AdaptiveTrace (``NAME-adaptive.npz``, ``NAME-trace.npz``; wmax 4, threshold 16).

    .venv/bin/python bench/make_records.py [--out bench/out/records]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

if __name__ == "__main__" and not __package__:  # run as a file (python bench/NAME.py), not -m:
    sys.path[0] = str(Path(__file__).resolve().parents[1])  # import bench and volren from the checkout
import volren
from bench.cases import RECORD_CASES, paper_case
from volren import adaptive, render

volren.use_cpu_devices()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(Path(__file__).parent / "out" / "records"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name, c_ref in RECORD_CASES:
        scene, cam = paper_case(name, c_reference=c_ref)
        full = render(scene, cam)
        full.work.save(out / f"{name}.npz")
        a = adaptive.AdaptiveOptions(compare=">=" if c_ref else ">")
        ad = adaptive.render_adaptive(scene, cam, adaptive=a)
        ad.work.save(out / f"{name}-adaptive.npz")
        ad.trace.save(out / f"{name}-trace.npz")
        t, u = full.work.totals(), ad.work.totals()
        print(
            f"{name}: {cam.width}^2; nonadaptive {t['rays_traced']} rays, {t['samples']} samples; "
            f"adaptive {u['rays_traced']} rays, {u['samples']} samples -> {out}"
        )


if __name__ == "__main__":
    main()
