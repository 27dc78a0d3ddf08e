"""Electron density of 1UBI: our Gaussian sum against gemmi's density calculator.

    .venv/bin/python bench/bench_density.py [--pdb ../shared/data/1ubi.pdb] [--repeats 3]
                                            [--out /work/scratch/gemmi] [--no-render]

Maps, all on the "1ubi" dataset's grid (300 x 300 x 91 points spanning the atoms'
bounding box + 3 A, :func:`volren.density.pdb_grid`), all scaled to uint8 (max -> 255):

* ``ours``: :func:`volren.density.density_from_pdb`, the default: one Gaussian per atom,
  peak Z, sigma 1 A, cut at 3 sigma; no B-factors (the "1ubi" dataset's map).
* ``gemmi s=1``: ``density_from_structure(method="gemmi")``: ``gemmi.DensityCalculatorX``
  (IT92 X-ray form factors, each atom's B-factor and occupancy) plus an extra blur of
  B = 8 pi^2 (1 A)^2 = 79 A^2, the width of our Gaussians; the molecule alone in a P1 box
  whose grid points are ours (no symmetry mates, no interpolation).
* ``gemmi s=0``: the same without extra blur: gemmi's model density as the file's
  B-factors give it (1ubi has atoms with B near 0; gemmi's NaN points, if any, are
  counted and set to 0 here).

Per map: seconds from the file to the uint8 volume (best and median of ``--repeats``
after one warm-up, not counted), Pearson correlation with ``ours`` (uint8 maps, the
voxels rendered), where the maximum lies (the nearest atom), the fraction of voxels
above each of the default transfer function's isovalues (40, 100, 170), and (unless
``--no-render``) the rays traced and samples of one frame rendered as the "1ubi" case
of repro is (``prepare(Volume(data, spacing=(1, 1, 1), kind="density"))``,
``orthographic(shape, 90, -36, size=432)``, the default density transfer function),
each frame written to ``--out/1ubi-<map>.png``.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

if __name__ == "__main__" and not __package__:  # run as a file (python bench/NAME.py), not -m:
    sys.path[0] = str(Path(__file__).resolve().parents[1])  # import bench and volren from the checkout
from bench.cases import FIRST_VIEW
from bench.hostinfo import cpu_model

ROOT = Path(__file__).resolve().parents[1]
SHAPE = (300, 300, 91)


def gemmi_unblurred(path: Path):
    """``density_from_structure(method="gemmi", sigma=0)``, its NaN points (if any) set to 0
    and counted instead of raising."""
    from volren import density as D

    st = D._read_structure(path, False)
    xyz, _ = D._structure_atoms(st, path, False)
    origin, step = D.pdb_grid(xyz, SHAPE, 3.0)
    rho = D.gemmi_density(st, origin, step, SHAPE, 0.0, check=False)
    bad = int(np.count_nonzero(~np.isfinite(rho)))
    return D._to_volume(np.nan_to_num(rho, nan=0.0, posinf=0.0, neginf=0.0), step, "1ubi"), bad


def timed(fn, repeats: int):
    fn()  # warm-up: imports, file cache
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return out, min(ts), statistics.median(ts)


def atoms_of(path: Path):
    import gemmi

    st = gemmi.read_structure(str(path))
    st.remove_waters()
    st.remove_alternative_conformations()
    rows = [
        (f"{r.name} {r.seqid.num} {a.name}", a.element.name, a.b_iso, (a.pos.x, a.pos.y, a.pos.z))
        for ch in st[0]
        for r in ch
        for a in r
    ]
    return rows, np.array([p for *_, p in rows])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pdb", default=str((ROOT / ".." / "shared" / "data" / "1ubi.pdb").resolve()))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="/work/scratch/gemmi")
    ap.add_argument("--no-render", action="store_true")
    args = ap.parse_args(argv)
    import gemmi

    from volren.density import density_from_pdb, density_from_structure, pdb_grid

    path = Path(args.pdb)
    print(
        f"machine: {platform.platform()}; {cpu_model()}; {os.cpu_count()} cores; "
        f"numpy {np.__version__}; gemmi {gemmi.__version__}"
    )
    print(
        f"map: {path.name} on {SHAPE[0]} x {SHAPE[1]} x {SHAPE[2]}; times: best / median of "
        f"{args.repeats} after 1 warm-up, file -> uint8 volume, one process"
    )
    nan_count = {}

    def unblurred():
        v, nan_count["s0"] = gemmi_unblurred(path)
        return v

    cases = {
        "ours": lambda: density_from_pdb(path, shape=SHAPE),
        "gemmi s=1": lambda: density_from_structure(path, shape=SHAPE, method="gemmi"),
        "gemmi s=0": unblurred,
    }
    rows, xyz = atoms_of(path)
    origin, step = pdb_grid(xyz, SHAPE, 3.0)
    vols, res = {}, {}
    for name, fn in cases.items():
        v, best, med = timed(fn, args.repeats)
        vols[name] = v
        res[name] = dict(best=best, median=med)
        print(f"  timed {name}: best {best:.2f} s, median {med:.2f} s", flush=True)
    if nan_count.get("s0"):
        print(f"  gemmi s=0 gave {nan_count['s0']} NaN grid point(s), set to 0")
    ref = vols["ours"].data.ravel().astype(np.float64)
    for name, v in vols.items():
        d = v.data
        r = res[name]
        r["pearson"] = float(np.corrcoef(ref, d.ravel().astype(np.float64))[0, 1])
        idx = np.unravel_index(int(np.argmax(d)), d.shape)
        p = origin + np.array(idx) * step
        dist = np.linalg.norm(xyz - p, axis=1)
        k = int(np.argmin(dist))
        r["max_at"] = f"{tuple(int(i) for i in idx)} = ({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) A"
        r["max_atom"] = f"{rows[k][0]} ({rows[k][1]}, B {rows[k][2]:.1f}) {dist[k]:.2f} A away"
        r["above"] = [float(np.mean(d >= t)) for t in (40, 100, 170)]
        r["mean"] = float(d.mean())
    if not args.no_render:
        import volren
        from volren import camera
        from volren.volume import Volume

        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        for name, v in vols.items():
            scene = volren.prepare(Volume(v.data, spacing=(1.0, 1.0, 1.0), name="1ubi", kind="density"))
            cam = camera.orthographic(scene.shape, *FIRST_VIEW, size=432)
            t = time.perf_counter()
            frame = volren.render(scene, cam)
            res[name]["render_s"] = time.perf_counter() - t  # the first includes compiling
            tot = frame.work.totals()
            res[name]["rays"], res[name]["samples"] = tot["rays_traced"], tot["samples"]
            png = out / f"1ubi-{name.replace(' ', '').replace('=', '')}.png"
            volren.write_image(png, frame.rgba)
            res[name]["png"] = str(png)
            print(f"  rendered {name}: {png}", flush=True)

    print()
    print(
        f"{'map':<10} {'best s':>7} {'median s':>8} {'pearson':>8} {'mean':>6} "
        f"{'>=40':>6} {'>=100':>6} {'>=170':>6} {'rays':>8} {'samples':>10}  maximum"
    )
    for name, r in res.items():
        a = r["above"]
        print(
            f"{name:<10} {r['best']:>7.2f} {r['median']:>8.2f} {r['pearson']:>8.3f} {r['mean']:>6.2f} "
            f"{a[0]:>6.2%} {a[1]:>6.2%} {a[2]:>6.2%} {r.get('rays', 0):>8d} {r.get('samples', 0):>10d}  "
            f"{r['max_at']}: {r['max_atom']}"
        )
    if not args.no_render:
        print("PNGs: " + ", ".join(r["png"] for r in res.values()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
