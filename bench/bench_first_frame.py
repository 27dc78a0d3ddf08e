"""The command line's start: import time, first frame and whole-process wall time.

Every figure is a fresh process (``--repeats`` of each, medians; all kinds taken in turn,
round-robin, so load from other work falls on all of them alike):

* ``import jax``: a bare ``python -c "import jax"``, the baseline every ratio is against;
* ``import volren``: ``python -c "import volren"``;
* ``import volren + jax``: ``import volren; volren.render`` (what the first render imports);
* ``render``: ``volren render INPUT --stats`` with the persistent compilation cache filled
  (one run first fills a fresh cache folder): the first frame's seconds from the ``--stats``
  JSON (with the compiled kernel loaded from the cache, not compiled; tracing and lowering
  included) and the whole process's wall time;
* with ``--cold``, also the cache off (``VOLREN_CACHE_DIR=off``) and empty (the run that fills it).

``--baseline DIR`` runs the volren rows again with another source tree first on the path (e.g.
``git archive OLD | tar -x -C DIR``): before and after, side by side in the same run.

    .venv/bin/python bench/bench_first_frame.py [INPUT ...] [--repeats 5] [--baseline DIR] [--cold]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if __name__ == "__main__" and not __package__:  # run as a file (python bench/NAME.py), not -m:
    sys.path[0] = str(Path(__file__).resolve().parents[1])  # import bench and volren from the checkout
from bench.hostinfo import cpu_model

ROOT = Path(__file__).resolve().parents[1]


def _env(tree: Path, cache: str | None = None) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    if cache is not None:
        env["VOLREN_CACHE_DIR"] = cache
    return env


def wall(code: str, tree: Path) -> float:
    """Seconds of a fresh ``python -c code`` (run in ``tree``, which is first on the path)."""
    t = time.perf_counter()
    subprocess.run(
        [sys.executable, "-c", code],
        check=True,
        env=_env(tree),
        cwd=tree,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    return time.perf_counter() - t


def render(inp: str, tree: Path, cache: str, extra: list[str]) -> tuple[float, float]:
    """(first frame s from --stats, process wall s) of one ``volren render``."""
    with tempfile.TemporaryDirectory() as d:
        stats = Path(d) / "s.json"
        t = time.perf_counter()
        subprocess.run(
            [
                sys.executable,
                "-m",
                "volren",
                "render",
                inp,
                "-o",
                str(Path(d) / "o.png"),
                "--stats",
                str(stats),
                *extra,
            ],
            check=True,
            env=_env(tree, cache),
            cwd=tree,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        w = time.perf_counter() - t
        return float(json.loads(stats.read_text())["stats"]["seconds"]), w


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("inputs", nargs="*", default=["head-scaleddown2"])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--c-reference", action="store_true")
    ap.add_argument("--baseline", type=Path, help="another source tree to time the same way (before/after)")
    ap.add_argument("--cold", action="store_true", help="also the cache off and empty (compiles: slow)")
    args = ap.parse_args(argv)
    extra = ["--c-reference"] if args.c_reference else []
    import jax  # only for its version in the header

    print(
        f"machine: {platform.platform()}; {cpu_model()}; {os.cpu_count()} cores; Python "
        f"{platform.python_version()}; jax {jax.__version__}; {args.repeats} fresh processes each, medians"
    )
    trees = {"now": ROOT} if args.baseline is None else {"baseline": args.baseline.resolve(), "now": ROOT}
    rows: dict[str, list[float]] = {}

    def add(key, value):
        rows.setdefault(key, []).append(value)

    caches = {tag: tempfile.mkdtemp(prefix=f"volren-cache-{tag}-") for tag in trees}
    try:
        for tag, tree in trees.items():  # fill each tree's cache (not counted)
            for inp in args.inputs:
                render(inp, tree, caches[tag], extra)
        for _ in range(args.repeats):
            add("import jax", wall("import jax", ROOT))
            for tag, tree in trees.items():
                add(f"{tag}: import volren", wall("import volren", tree))
                add(f"{tag}: import volren + jax", wall("import volren; volren.render", tree))
                for inp in args.inputs:
                    first, w = render(inp, tree, caches[tag], extra)
                    add(f"{tag}: {inp} cached first frame", first)
                    add(f"{tag}: {inp} cached render process", w)
                    if args.cold:
                        first, w = render(inp, tree, "off", extra)
                        add(f"{tag}: {inp} no-cache first frame", first)
                        add(f"{tag}: {inp} no-cache render process", w)
                        d = tempfile.mkdtemp(prefix="volren-cache-")
                        try:
                            first, w = render(inp, tree, d, extra)
                        finally:
                            shutil.rmtree(d, ignore_errors=True)
                        add(f"{tag}: {inp} empty-cache first frame", first)
                        add(f"{tag}: {inp} empty-cache render process", w)
    finally:
        for d in caches.values():
            shutil.rmtree(d, ignore_errors=True)
    base = statistics.median(rows["import jax"])
    print(f"{'figure':<46} {'median s':>9} {'min s':>7} {'max s':>7} {'x import jax':>13}")
    for key, v in rows.items():
        med = statistics.median(v)
        print(f"{key:<46} {med:>9.3f} {min(v):>7.3f} {max(v):>7.3f} {med / base:>13.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
