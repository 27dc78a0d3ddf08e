"""The sample loop's stack accesses without caches (dashsim.stack_traffic): charged only with
data caching off, each load at the local latency over the cluster bus, worked by hand."""

from __future__ import annotations

import numpy as np
import pytest

import dashsim
from dashsim.cli import main
from dashsim.errors import OptionsError
from dashsim.machine import Machine
from dashsim.memory import DashMemory
from dashsim.stack_traffic import SAMPLE_LOOP, StackTraffic


@pytest.fixture(scope="module")
def frame(records):
    return dashsim.FrameWork.load(records["frame"])


def test_the_sample_loop_count():
    # the compiled loop's 22 loads and 4 stores of the stack (the module docstring)
    assert (SAMPLE_LOOP.loads, SAMPLE_LOOP.stores) == (22, 4)
    with pytest.raises(OptionsError, match="loads"):
        StackTraffic(loads=-1)
    with pytest.raises(OptionsError, match="stores"):
        StackTraffic(stores=1.5)
    with pytest.raises(OptionsError, match="stack"):
        DashMemory("no-cache", stack="yes")


def test_without_caches_each_sample_pays_its_stack_loads(frame):
    """On one processor of DASH (no queueing) the stack adds loads x samples x 29 cycles
    (local memory, 30, less the first-level hit the compute already counts), tile by tile,
    and as many transfers on the processor's cluster bus; nothing else changes."""
    on = dashsim.simulate(frame, 1, memory=DashMemory("no-cache"))
    off = dashsim.simulate(frame, 1, memory=DashMemory("no-cache", stack=False))
    samples = np.asarray(frame.count("samples"), np.int64).ravel()
    m = Machine(P=1)
    per_load = m.local - m.l1_hit
    assert per_load == 29
    want = int(samples.sum()) * 22 * per_load
    assert on.memory.stack_stall.sum() == want == on.stall.sum() - off.stall.sum()
    assert on.memory.levels()["stack_stall_cycles"] == want
    assert off.memory.stack_stall is None and "stack_stall_cycles" not in off.memory.levels()
    assert np.array_equal(on.memory.tile_stall - off.memory.tile_stall, samples * 22 * per_load)
    assert int(on.memory.bus_lines[0] - off.memory.bus_lines[0]) == 22 * int(samples.sum())
    # the trace's own reads are served the same way with or without the stack
    assert np.array_equal(on.memory.per_processor, off.memory.per_processor)
    # a queueing wait on the bus is paid by every stack load too
    waited = DashMemory("no-cache")
    waited.contention = True
    waited.bus_wait = np.full(16, 3, np.int64)
    waited.mesh_wait = np.zeros(16, np.int64)
    r = dashsim.simulate(frame, 1, memory=waited)
    assert r.memory.stack_stall.sum() == int(samples.sum()) * 22 * (per_load + 3)


def test_with_caches_the_stack_changes_nothing(frame):
    for P in (1, 4):
        a = dashsim.simulate(frame, P, memory=DashMemory("dash"))
        b = dashsim.simulate(frame, P, memory=DashMemory("dash", stack=False))
        assert a.frame_cycles == b.frame_cycles and np.array_equal(a.stall, b.stall)
        assert a.memory.stack_stall is None


def test_the_cacheless_baseline_pays_it_too(frame):
    """The caches-off speedup's uniprocessor (the SGI without caches) pays the same loads at
    its local latency; an adaptive frame charges each ray its own samples'."""
    on = DashMemory("no-cache")
    assert on.baseline().stack == SAMPLE_LOOP and DashMemory("no-cache", stack=False).baseline().stack is None
    r = dashsim.simulate(frame, 4, memory=DashMemory("no-cache"))
    q = dashsim.simulate(frame, 4, memory=DashMemory("no-cache", stack=False))
    # both the 4-processor frame and its cacheless baseline slow down
    assert r.frame_cycles > q.frame_cycles and r.baseline_cycles > q.baseline_cycles


def test_adaptive_rays_pay_their_samples(records):
    aw = dashsim.AdaptiveWork.load(records["trace"])
    on = dashsim.simulate(aw, 2, memory=DashMemory("no-cache"))
    off = dashsim.simulate(aw, 2, memory=DashMemory("no-cache", stack=False))
    on.check()
    samples = int(np.asarray(aw.framework().count("samples")).sum())
    assert on.memory.stack_stall.sum() == samples * 22 * 29
    assert on.frame_cycles > off.frame_cycles


def test_cli_stack_switch(records, capsys):
    assert main(["run", str(records["frame"]), "--P", "4", "--memory", "no-cache"]) == 0
    assert "stack_stall_cycles" in capsys.readouterr().out
    assert main(["run", str(records["frame"]), "--P", "4", "--memory", "no-cache", "--stack", "off"]) == 0
    assert "stack_stall_cycles" not in capsys.readouterr().out
    assert main(["run", str(records["frame"]), "--P", "4", "--memory", "dash", "--stack", "on"]) == 0
    assert "stack_stall_cycles" not in capsys.readouterr().out
