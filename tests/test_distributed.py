"""volren over two local processes (volren.distributed, jax.distributed on CPU): frames,
work records and traces array-equal to one process, only process 0 writes, and a
process that never starts ends the other with one line within its timeout.

Each run is two subprocesses (tests/distributed_worker.py or the command line) with a
wall-clock limit; they share a compilation cache folder, so the second run's kernels are
loaded, not compiled."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import files, need_data, run_cli

pytestmark = [need_data("head-scaleddown4.den"), pytest.mark.slow]

WORKER = Path(__file__).with_name("distributed_worker.py")
LIMIT = 900  # seconds for a two-process run: a hang, not slowness (two cold compilations took over 420 s at load 43)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    """The subprocesses' environment: one CPU device each, a shared compilation cache."""
    e = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    e.update(VOLREN_CACHE_DIR=str(tmp_path_factory.mktemp("jax-cache")), VOLREN_CPU_DEVICES="1", PYTHONUNBUFFERED="1")
    return e


def run_all(commands, env, limit=LIMIT):
    """Start every command at once; (exit status, stderr) of each, killing all past ``limit``."""
    procs = [subprocess.Popen(c, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for c in commands]
    out, deadline = [], time.monotonic() + limit
    try:
        for p in procs:
            _, err = p.communicate(timeout=max(1.0, deadline - time.monotonic()))
            out.append((p.returncode, err))
    except subprocess.TimeoutExpired:
        pytest.fail(f"a run of {len(procs)} processes took more than {limit} s")
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.communicate()
    return out


def cli(*args) -> list[str]:
    return [sys.executable, "-m", "volren", "render", *map(str, args)]


@pytest.fixture(scope="module")
def two_processes(env, tmp_path_factory):
    """Both processes' saved frames (tests/distributed_worker.py): [folder of process 0, 1]."""
    port = free_port()
    outs = [tmp_path_factory.mktemp(f"process{i}") for i in range(2)]
    res = run_all([[sys.executable, str(WORKER), str(port), "2", str(i), str(outs[i])] for i in range(2)], env)
    for i, (rc, err) in enumerate(res):
        assert rc == 0, f"process {i} failed ({rc}):\n{err[-3000:]}"
    return outs


@pytest.fixture(scope="module")
def one_process(tmp_path_factory):
    """The same renders in this process (on its own devices), saved the same way."""
    import distributed_worker
    from volren import prepare
    from volren.volume import dataset

    out = tmp_path_factory.mktemp("one-process")
    scene = prepare(dataset("head-scaleddown4"))
    for name, frame in distributed_worker.frames(scene):
        distributed_worker.save(out, name, frame)
    return out


def same_files(a: Path, b: Path) -> None:
    assert files(a) == files(b)
    for name in files(a):
        if name.endswith(".npy"):
            np.testing.assert_array_equal(np.load(a / name), np.load(b / name), err_msg=name)
        else:
            with np.load(a / name) as x, np.load(b / name) as y:
                assert sorted(x.files) == sorted(y.files), name
                for k in x.files:
                    np.testing.assert_array_equal(x[k], y[k], err_msg=f"{name}: {k}")


def test_frames_over_two_processes_are_those_of_one(two_processes, one_process):
    # nonadaptive, adaptive, a 3-frame sequence split by tiles and an adaptive one split by
    # frames: images, per-pixel counters, TileWork and AdaptiveTrace records, on both processes
    assert len(files(one_process)) == 3 * 8
    for out in two_processes:
        same_files(out, one_process)


def test_only_process_0_writes_and_its_files_are_one_processs(env, tmp_path, capsys):
    port = free_port()
    outs = [tmp_path / f"p{i}" for i in range(2)]
    for o in outs:
        o.mkdir()
    common = (
        "--frames",
        1,
        "--adaptive",
        "--split",
        "frames",
        "--distributed-timeout",
        120,
        "--coordinator",
        f"localhost:{port}",
        "--num-processes",
        2,
    )
    res = run_all(
        [
            cli(
                "head-scaleddown4",
                "-o",
                o / "f.png",
                "--work",
                o / "w.npz",
                "--stats",
                o / "s.json",
                *common,
                "--process-id",
                i,
            )
            for i, o in enumerate(outs)
        ],
        env,
    )
    for i, (rc, err) in enumerate(res):
        assert rc == 0, f"process {i} failed ({rc}):\n{err[-3000:]}"
    assert files(outs[1]) == []
    want = ["f_000.png", "f_001.png", "f_002.png", "s.json", "w_000.npz", "w_001.npz", "w_002.npz"]
    assert files(outs[0]) == want
    one = tmp_path / "one"
    one.mkdir()
    rc, _, err = run_cli(
        capsys, "render", "head-scaleddown4", "-o", one / "f.png", "--work", one / "w.npz", "--frames", 1, "--adaptive"
    )
    assert rc == 0, err
    for name in files(one):
        if name.endswith(".png"):
            assert (one / name).read_bytes() == (outs[0] / name).read_bytes(), name
        else:
            with np.load(one / name) as x, np.load(outs[0] / name) as y:
                for k in x.files:
                    np.testing.assert_array_equal(x[k], y[k], err_msg=f"{name}: {k}")


def test_a_process_that_never_starts_ends_the_other_with_one_line(env, tmp_path):
    t0 = time.monotonic()
    [(rc, err)] = run_all(
        [
            cli(
                "head-scaleddown4",
                "-o",
                tmp_path / "x.png",
                "--coordinator",
                f"localhost:{free_port()}",
                "--num-processes",
                2,
                "--process-id",
                0,
                "--distributed-timeout",
                5,
            )
        ],
        env,
        limit=120,
    )
    assert time.monotonic() - t0 < 100
    assert rc == 3
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("[Gloo]")]
    assert len(lines) == 1 and lines[0].startswith("volren: error: process 0 of 2: no answer"), err
    assert not (tmp_path / "x.png").exists()


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--coordinator", "localhost:1", "--num-processes", "2", "--process-id", "2"], "not one of the 2 processes"),
        (["--coordinator", "nohost", "--num-processes", "2", "--process-id", "0"], "expected HOST:PORT"),
        (["--coordinator", "localhost:70000", "--num-processes", "2", "--process-id", "0"], "expected HOST:PORT"),
        (["--coordinator", "localhost:1234"], "--num-processes, --process-id missing"),
        (["--split", "frames"], "it needs --frames K"),
    ],
)
def test_impossible_runs_are_one_line_errors(capsys, tmp_path, argv, message):
    rc, _, err = run_cli(capsys, "render", "phantom", "-o", tmp_path / "x.png", *argv)
    assert rc == 2
    assert err.count("\n") == 1 and message in err, err
    assert not (tmp_path / "x.png").exists()


def test_a_partial_environment_is_a_one_line_error(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("VOLREN_COORDINATOR", "localhost:1234")
    monkeypatch.setenv("VOLREN_NUM_PROCESSES", "2")
    rc, _, err = run_cli(capsys, "render", "phantom", "-o", tmp_path / "x.png")
    assert rc == 2 and "$VOLREN_PROCESS_ID not set" in err, err


def test_one_process_splits_nothing(head2):
    # render_sequence's split is checked at the call; in one process both splits give the same frames
    from volren import OptionsError, orthographic, render_sequence

    cams = [orthographic(head2.shape, 90, a) for a in (-36, -30)]
    with pytest.raises(OptionsError, match="split must be one of"):
        render_sequence(head2, cams, split="rows")
    a = [f.rgba for f in render_sequence(head2, cams)]
    b = [f.rgba for f in render_sequence(head2, cams, split="frames")]
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
