"""The DASH configuration and the validation of P."""

import numpy as np
import pytest

from dashsim import FrameWork, Machine, check_processors, simulate, sweep
from dashsim.partition import block_grid


@pytest.mark.parametrize("P", [0, -1, 65, 128])
def test_out_of_range_P_is_a_value_error(P):
    with pytest.raises(ValueError, match="1 to 64 processors"):
        check_processors(P)
    with pytest.raises(ValueError, match="1 to 64"):
        Machine(P)
    with pytest.raises(ValueError, match="1 to 64"):
        simulate(FrameWork.from_cycles(np.ones((2, 2), int)), P)
    with pytest.raises(ValueError, match="1 to 64"):
        block_grid(P, (4, 4))


@pytest.mark.parametrize("P", [2.5, "4", None, True])
def test_non_integer_P_is_a_type_error(P):
    with pytest.raises(TypeError, match="integer"):
        check_processors(P)


def test_numpy_integers_are_accepted():
    assert check_processors(np.int64(48)) == 48


def test_sweep_rejects_bad_P():
    with pytest.raises(ValueError):
        sweep(FrameWork.from_cycles(np.ones((2, 2), int)), [1, 65], progress=False)


def test_clusters_and_latencies():
    m = Machine(48)
    assert m.clusters == 12 and Machine(64).clusters == 16 and Machine(5).clusters == 2
    assert [m.cluster_of(p) for p in (0, 3, 4, 47)] == [0, 0, 1, 11]
    assert m.latency(3, 0) == 30 and m.latency(4, 0) == 100
    assert (m.l1_hit, m.l2_hit, m.local, m.home, m.remote_dirty) == (1, 14, 30, 100, 135)
    assert m.barrier_release() == 100 and Machine(4).barrier_release() == 30
    assert m.ms(33_000) == pytest.approx(1.0)
    sgi = Machine.sgi_4d320()
    assert sgi.P == 1 and sgi.line_bytes == 64 and not sgi.parallel


def test_machine_P_must_match():
    with pytest.raises(ValueError, match="machine has P=4"):
        simulate(FrameWork.from_cycles(np.ones((2, 2), int)), 8, machine=Machine(4))
