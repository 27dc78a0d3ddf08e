"""The program's stack loads without caches (dashsim.stack_traffic): charged only with data
caching off and ``stack=True``, at the local latency over the cluster bus, worked by hand."""

from __future__ import annotations

import numpy as np
import pytest

import dashsim
from dashsim.cli import main
from dashsim.errors import OptionsError
from dashsim.machine import Machine
from dashsim.memory import DashMemory
from dashsim.stack_traffic import TRACE_RAY, StackTraffic
from dashsim.walk import tile_walk


@pytest.fixture(scope="module")
def frame(records):
    return dashsim.FrameWork.load(records["frame"])


def test_the_rates_and_their_checks():
    # the measured rates (the module docstring): per ray, walk iteration, position, sample
    assert (TRACE_RAY.ray, TRACE_RAY.walk, TRACE_RAY.position, TRACE_RAY.sample) == (44.9, 22.3, 3.0, 20.7)
    # 2 rays, 3 descents and 4 box steps, 5 positions, 6 samples
    assert StackTraffic(1, 2, 3, 4).loads(2, {"descents": 3, "box_steps": 4, "positions": 5}, 6) == 2 + 2 * 7 + 15 + 24
    with pytest.raises(OptionsError, match="ray"):
        StackTraffic(ray=-1)
    with pytest.raises(OptionsError, match="sample"):
        StackTraffic(sample=float("nan"))
    with pytest.raises(OptionsError, match="stack"):
        DashMemory("no-cache", stack="yes")
    assert DashMemory("no-cache").stack is None  # the default: the stack stays cached


def test_without_caches_each_tile_pays_its_stack_loads(frame):
    """On one processor of DASH (no queueing) the stack adds, per tile, its rounded loads
    (the rates times its rays, walk iterations, positions and samples) x 29 cycles (local
    memory, 30, less the first-level hit the compute already counts), and as many transfers
    on the processor's cluster bus; the trace's reads are served as before."""
    rates = StackTraffic(ray=2.0, walk=1.5, position=0.5, sample=4.0)
    on = dashsim.simulate(frame, 1, memory=DashMemory("no-cache", stack=rates))
    off = dashsim.simulate(frame, 1, memory=DashMemory("no-cache"))
    w = tile_walk(frame)
    rays = np.asarray(frame.rays, np.int64)
    samples = np.asarray(frame.count("samples"), np.int64)
    loads = np.rint(2.0 * rays + 1.5 * (w["descents"] + w["box_steps"]) + 0.5 * w["positions"] + 4.0 * samples).astype(
        np.int64
    )
    assert int(w["descents"].sum()) > 0 and int(w["positions"].sum()) > 0
    m = Machine(P=1)
    per_load = m.local - m.l1_hit
    assert per_load == 29
    want = int(loads.sum()) * per_load
    assert on.memory.stack_stall.sum() == want == on.stall.sum() - off.stall.sum()
    assert on.memory.levels()["stack_stall_cycles"] == want
    assert off.memory.stack_stall is None and "stack_stall_cycles" not in off.memory.levels()
    assert np.array_equal(on.memory.tile_stall - off.memory.tile_stall, loads.ravel() * per_load)
    assert int(on.memory.bus_lines[0] - off.memory.bus_lines[0]) == int(loads.sum())
    assert np.array_equal(on.memory.per_processor, off.memory.per_processor)
    # a queueing wait on the bus is paid by every stack load too
    waited = DashMemory("no-cache", stack=rates)
    waited.contention = True
    waited.bus_wait = np.full(16, 3, np.int64)
    waited.mesh_wait = np.zeros(16, np.int64)
    r = dashsim.simulate(frame, 1, memory=waited)
    assert r.memory.stack_stall.sum() == int(loads.sum()) * (per_load + 3)


def test_with_caches_the_stack_changes_nothing(frame):
    for P in (1, 4):
        a = dashsim.simulate(frame, P, memory=DashMemory("dash", stack=True))
        b = dashsim.simulate(frame, P, memory=DashMemory("dash"))
        assert a.frame_cycles == b.frame_cycles and np.array_equal(a.stall, b.stall)
        assert a.memory.stack_stall is None


def test_the_cacheless_baseline_pays_it_too(frame):
    """The caches-off speedup's uniprocessor (the SGI without caches) pays the same loads at
    its local latency."""
    on = DashMemory("no-cache", stack=True)
    assert on.baseline().stack == TRACE_RAY and DashMemory("no-cache").baseline().stack is None
    r = dashsim.simulate(frame, 4, memory=on)
    q = dashsim.simulate(frame, 4, memory=DashMemory("no-cache"))
    assert r.frame_cycles > q.frame_cycles and r.baseline_cycles > q.baseline_cycles


def test_adaptive_rays_pay_their_own(records):
    """An adaptive frame charges each traced ray one ray, its own walk and its own samples."""
    from dashsim.accesses import AccessTrace
    from dashsim.walk import ray_walk

    aw = dashsim.AdaptiveWork.load(records["trace"])
    rates = StackTraffic(ray=10.0, walk=0.0, position=0.0, sample=1.0)
    on = dashsim.simulate(aw, 2, memory=DashMemory("no-cache", stack=rates))
    off = dashsim.simulate(aw, 2, memory=DashMemory("no-cache"))
    on.check()
    trace = AccessTrace.load(aw.framework().accesses)
    samples = int(np.asarray(aw.framework().count("samples")).sum())
    assert on.memory.stack_stall.sum() == (10 * trace.rays + samples) * 29
    assert on.frame_cycles > off.frame_cycles
    # the walk's counts of the relocated trace the model reads are the record's own
    model = DashMemory("no-cache", stack=True)
    model.start_frame(Machine(P=2), aw)
    mine, theirs = ray_walk(model.trace), ray_walk(trace)
    assert all(np.array_equal(mine[k], theirs[k]) for k in theirs)


def test_cli_stack_switch(records, capsys):
    assert main(["run", str(records["frame"]), "--P", "4", "--memory", "no-cache", "--stack", "on"]) == 0
    assert "stack_stall_cycles" in capsys.readouterr().out
    assert main(["run", str(records["frame"]), "--P", "4", "--memory", "no-cache"]) == 0
    assert "stack_stall_cycles" not in capsys.readouterr().out
    assert main(["run", str(records["frame"]), "--P", "4", "--memory", "dash", "--stack", "on"]) == 0
    assert "stack_stall_cycles" not in capsys.readouterr().out
