"""The command line's first-frame time without and with JAX's persistent compilation cache.

Runs ``volren render INPUT --stats`` in fresh processes: with the cache off
(``VOLREN_CACHE_DIR=off``), with an empty cache (the run that fills it) and then with
the filled cache, ``--repeats`` times each, and prints the first frame's seconds (the
``--stats`` JSON's, compilation included) and the whole process's wall time.

    .venv/bin/python bench/bench_first_frame.py [INPUT ...] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(inp: str, cache: str, extra: list[str]) -> tuple[float, float]:
    with tempfile.TemporaryDirectory() as d:
        stats = Path(d) / "s.json"
        env = dict(os.environ, VOLREN_CACHE_DIR=cache)
        t = time.perf_counter()
        subprocess.run([sys.executable, "-m", "volren", "render", inp, "-o", str(Path(d) / "o.png"),
                        "--stats", str(stats), *extra], check=True, env=env, cwd=ROOT,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wall = time.perf_counter() - t
        return float(json.loads(stats.read_text())["stats"]["seconds"]), wall


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("inputs", nargs="*", default=["head-scaleddown2"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--c-reference", action="store_true")
    args = ap.parse_args(argv)
    extra = ["--c-reference"] if args.c_reference else []
    print(f"{'input':<18} {'cache':<8} {'first frame s':>14} {'process s':>10}")
    for inp in args.inputs:
        rows = {"off": [], "empty": [], "filled": []}
        for _ in range(args.repeats):
            rows["off"].append(run(inp, "off", extra))
            d = tempfile.mkdtemp(prefix="volren-cache-")
            try:
                rows["empty"].append(run(inp, d, extra))
                rows["filled"].append(run(inp, d, extra))
            finally:
                shutil.rmtree(d, ignore_errors=True)
        for k, v in rows.items():
            print(f"{inp:<18} {k:<8} {statistics.median(a for a, _ in v):>14.2f} "
                  f"{statistics.median(b for _, b in v):>10.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
