"""A central queue becomes the bottleneck the paper describes; distributed queues do not."""

import numpy as np

from dashsim import FrameWork, simulate


def _tiny_tiles():
    # 4,096 tiles of 50 cycles: shorter than one remote queue access (210 cycles)
    return FrameWork.from_cycles(np.full((64, 64), 50))


def test_central_queue_waiting_grows_with_P():
    w = _tiny_tiles()
    waits, frames = [], []
    for P in (1, 4, 16, 64):
        r = simulate(w, P, "central-queue", record=False)
        r.check()
        waits.append(int(r.lock_wait.sum()))
        frames.append(r.frame_cycles)
    assert waits[0] == 0
    assert waits[0] < waits[1] < waits[2] < waits[3]
    # serialized on one lock, more processors stop helping: 64 is no faster than 16
    assert frames[3] >= frames[2]
    # and per-processor waiting grows as well, not just the total
    assert waits[3] / 64 > waits[2] / 16 > waits[1] / 4


def test_task_queues_avoid_the_bottleneck():
    w = _tiny_tiles()
    central = simulate(w, 64, "central-queue", record=False)
    task = simulate(w, 64, "task-queue", record=False)
    assert task.lock_wait.sum() < central.lock_wait.sum() / 20
    assert task.frame_cycles < central.frame_cycles / 5
