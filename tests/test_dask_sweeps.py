"""dashsim sweeps and the paper report on Dask (dashsim.cluster; issue 22, item 2).

The command lines run as subprocesses with a timeout; the tests of the module's API share
one local cluster of two workers, and a watchdog ends the test process if one of them
hangs.  The records are the quick reproduction's (``quick_records``, rendered once into
``$VOLREN_RECORDS``), and the serial report is the one tests/test_repro.py checks
(``quick_report``).
"""

from __future__ import annotations

import faulthandler
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import need_data

pytest.importorskip("distributed", reason="Dask is the optional extra 'distributed'")

from dashsim import cluster
from dashsim.errors import ClusterError, OptionsError
from dashsim.experiment import parse_scheme

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.xdist_group("quick_records")  # with tests/test_repro.py: its records, its report
WATCHDOG_S = 180  # an in-process test that takes longer ends the test process (with tracebacks)


@pytest.fixture(autouse=True)
def watchdog():
    faulthandler.dump_traceback_later(WATCHDOG_S, exit=True)
    yield
    faulthandler.cancel_dump_traceback_later()


@pytest.fixture(scope="module")
def pool():
    with cluster.session(workers=2) as p:
        yield p


def _run(argv, timeout=240):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run(
        [sys.executable, *map(str, argv)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout
    )


def _rows(path: Path) -> list[dict]:
    """A sweep's JSON without its one timing (the simulator's wall time)."""
    rows = json.loads(path.read_text())
    for r in rows:
        r.pop("wall_s")
    return rows


@need_data("head-scaleddown2.den")
def test_sweep_on_two_workers_gives_the_serial_json(quick_records, tmp_path):
    works = [quick_records.ready("headsmall", m) for m in ("nonadaptive", "adaptive")]
    args = [
        "-m",
        "dashsim",
        "sweep",
        *works,
        "--memory",
        "dash",
        "--P",
        "1,8,48",
        "--schemes",
        "task-queue,static-interleaved:16",
        "--no-progress",
    ]
    serial = _run([*args, "--json", tmp_path / "serial.json"])
    dask = _run([*args, "--json", tmp_path / "dask.json", "--workers", "2"])
    assert serial.returncode == 0 and dask.returncode == 0, (serial.stderr, dask.stderr)
    assert serial.stdout and dask.stdout == serial.stdout  # the printed tables too
    rows = _rows(tmp_path / "serial.json")
    assert len(rows) == 2 * 2 * 3 and _rows(tmp_path / "dask.json") == rows


@need_data("head-scaleddown2.den")
def test_report_on_two_workers_gives_the_serial_report(quick_records, quick_report, tmp_path):
    got = _run(
        [
            "bench/report.py",
            "--out",
            tmp_path,
            "--quick",
            "--records",
            quick_records.folder,
            "--skip",
            "pareto",
            "--workers",
            "2",
        ],
        timeout=400,
    )
    assert got.returncode == 0, got.stderr[-3000:]
    assert (tmp_path / "report.json").read_text() == (quick_report / "report.json").read_text()


def test_a_workers_error_is_the_serial_one_line_error():
    """The simulation fails on a worker (a tile the record cannot be rescheduled to): the
    same one line and exit status as the serial run, no Dask traceback."""
    args = [
        "-m",
        "dashsim",
        "sweep",
        "synthetic:32",
        "--schemes",
        "static-interleaved:6",
        "--P",
        "1,2",
        "--no-progress",
    ]
    serial, dask = _run(args), _run([*args, "--workers", "2"])
    assert serial.returncode == dask.returncode == 2
    assert dask.stderr.strip() == serial.stderr.strip()
    assert dask.stderr.count("\n") == 1 and dask.stderr.startswith("dashsim: error: tile 6 is not a multiple")


@pytest.mark.parametrize(
    "argv, says",
    [
        (["--workers", "0"], "--workers: at least 1 worker process, got 0"),
        (["--workers", "two"], "--workers: a number of worker processes, got 'two'"),
        (["--workers", "2", "--scheduler", "tcp://127.0.0.1:9"], "not allowed with argument"),
        (["--scheduler", "127.0.0.1"], "not a Dask scheduler address"),
    ],
)
def test_bad_cluster_options_are_one_line_errors(argv, says):
    got = _run(["-m", "dashsim", "sweep", "synthetic:32", *argv], timeout=60)
    assert got.returncode == 2 and got.stderr.count("\n") == 1, got.stderr
    assert says in got.stderr


def test_an_unreachable_scheduler_is_an_error_within_the_timeout(monkeypatch, capsys):
    import time

    from dashsim.cli import main

    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 1.0)
    t0 = time.perf_counter()
    assert main(["sweep", "synthetic:32", "--P", "1", "--no-progress", "--scheduler", "tcp://127.0.0.1:9"]) == 2
    assert time.perf_counter() - t0 < 30
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no Dask scheduler answered within 1 s" in err
    with pytest.raises(ClusterError, match=r"within 0\.5 s"), cluster.session(scheduler="127.0.0.1:9", timeout=0.5):
        pass


def test_without_dask_the_options_name_the_extra(monkeypatch, capsys, tmp_path):
    from dashsim.cli import main

    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    assert main(["sweep", "synthetic:32", "--P", "1", "--workers", "2"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and 'pip install -e ".[distributed]"' in err
    sys.path.insert(0, str(ROOT / "bench"))
    import report

    assert report.main(["--out", str(tmp_path), "--quick", "--workers", "2"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("report.py: error:") and err.count("\n") == 1 and ".[distributed]" in err
    assert not list(tmp_path.iterdir())  # nothing written, nothing rendered


def test_without_the_options_there_is_no_pool_and_no_dask(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)
    with cluster.session() as p:
        assert p is None
    calls = [(parse_scheme, "task-queue:8"), (parse_scheme, "static-interleaved")]
    assert cluster.run(calls) == [("task-queue", 8), ("static-interleaved", None)]
    with pytest.raises(OptionsError, match="not both"), cluster.session(2, "tcp://127.0.0.1:9"):
        pass


def test_results_in_submission_order_and_errors_as_themselves(pool):
    specs = [f"static-interleaved:{t}" for t in range(1, 40)] + ["task-queue", "central-queue:16"]
    calls = [(parse_scheme, s) for s in specs]
    assert cluster.run(calls, pool, progress=False) == cluster.run(calls)
    with pytest.raises(OptionsError, match="unknown scheme 'nope'"):
        cluster.run([(parse_scheme, "task-queue"), (parse_scheme, "nope")], pool, progress=False)


def test_workers_load_the_records_themselves_and_never_jax(pool, quick_records, tmp_path):
    """A report table on the workers: the records travel as paths (nothing loaded here) and
    the workers import neither jax nor volren's renderer."""
    from dashsim.costs import default_costs
    from repro import tables
    from repro.records import Records

    rec = Records(quick_records.setting, quick_records.folder, progress=False)
    spec = rec.spec("headsmall", "nonadaptive")
    assert isinstance(spec, cluster.Load) and Path(spec.args[0]).is_absolute()
    rows, _ = tables.table3(rec, default_costs(), P=8, case="headsmall", pool=pool)
    assert not rec._loaded  # the frames were loaded on the workers
    assert rows == tables.table3(rec, default_costs(), P=8, case="headsmall")[0]
    mods = pool.client.run(
        eval,
        "sorted(m for m in __import__('sys').modules if m.split('.')[0] == 'jax' "
        "or m.startswith(('volren.rendering', 'volren.kernels', 'volren.scene')))",
    )
    assert len(mods) == 2 and all(v == [] for v in mods.values()), mods


def test_a_dead_worker_is_a_cluster_error():
    import types

    from distributed import KilledWorker

    err = cluster._cluster_error(KilledWorker("job-1", types.SimpleNamespace(address="tcp://10.0.0.2:4001"), 3))
    assert isinstance(err, ClusterError) and "died" in str(err) and "tcp://10.0.0.2:4001" in str(err)
    other = OptionsError("a job's own error")
    assert cluster._cluster_error(other) is other


@need_data("head-scaleddown2.den")
def test_fig7_takes_a_sequence_one_frame_at_a_time(quick_records):
    """overhead.fig7 over a generator (how a worker feeds it: each frame loaded when
    reached) gives the arrays of the list the serial report passes."""
    import numpy as np

    from dashsim import overhead

    specs = [quick_records.spec("headsmall", "adaptive", view=k) for k in range(3)]
    listed = overhead.fig7([cluster.resolve(s) for s in specs], P=8)
    fed = overhead.fig7((cluster.resolve(s, cache=False) for s in specs), P=8)
    for label in ("kept", "flushed"):
        assert listed[label].keys() == fed[label].keys()
        for k, v in listed[label].items():
            assert np.array_equal(v, fed[label][k]) and len(v) == 3, (label, k)
    assert np.array_equal(listed["frame_ms_difference"], fed["frame_ms_difference"])
