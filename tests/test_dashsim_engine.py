"""The logical-time engine: ordering, locks, barriers, events, and its error reports."""

import numpy as np
import pytest

from dashsim.engine import Barrier, Environment, Event, Lock


def test_timeouts_and_ties_resume_in_schedule_order():
    env = Environment()
    seen = []

    def proc(name, delays):
        for d in delays:
            yield d
            seen.append((env.now, name))

    env.process(proc("a", [5, 0, 3]), "a")
    env.process(proc("b", [5, 3]), "b")
    assert env.run() == 8
    # t=5: a, then b (scheduled in that order).  a's 0-cycle timeout was scheduled after
    # b's wake-up, so a's second step follows b.  b's 3-cycle timeout was scheduled (by b
    # at t=5) before a's (by a's second step), so at t=8 b comes first.
    assert seen == [(5, "a"), (5, "b"), (5, "a"), (8, "b"), (8, "a")]


def test_lock_is_fifo_and_hands_over_at_release_time():
    env = Environment()
    lock = Lock(env, "L")
    got = []

    def user(name, start, hold):
        yield start
        yield lock
        got.append((env.now, name))
        yield hold
        lock.release()

    env.process(user("a", 0, 10), "a")
    env.process(user("b", 1, 10), "b")
    env.process(user("c", 2, 10), "c")
    env.run()
    assert got == [(0, "a"), (10, "b"), (20, "c")]
    assert lock.acquisitions == 3 and lock.contended == 2 and lock.holder is None


def test_handover_beats_timeouts_at_the_same_time():
    # URGENT hand-overs go before NORMAL timeouts due at the same cycle.
    env = Environment()
    lock = Lock(env)
    order = []

    def holder():
        yield lock
        yield 10
        lock.release()

    def waiter():
        yield 1
        yield lock
        order.append(("waiter", env.now))
        lock.release()

    def sleeper():
        yield 10
        order.append(("sleeper", env.now))

    env.process(holder())
    env.process(waiter())
    env.process(sleeper())
    env.run()
    # holder's release at t=10 runs first (its timeout was scheduled before sleeper's);
    # the hand-over it schedules is URGENT, so it runs before sleeper's NORMAL timeout.
    assert order == [("waiter", 10), ("sleeper", 10)]


def test_barrier_releases_everyone_after_the_last_arrival_plus_delay():
    env = Environment()
    bar = Barrier(env, 3, release_delay=7)
    out = {}

    def p(name, d):
        yield d
        yield bar
        out[name] = env.now
        yield bar  # reusable: a second round
        out[name + "2"] = env.now

    for name, d in (("a", 1), ("b", 5), ("c", 3)):
        env.process(p(name, d), name)
    env.run()
    assert out == {"a": 12, "b": 12, "c": 12, "a2": 19, "b2": 19, "c2": 19}
    assert bar.generation == 2


def test_event_wakes_waiters_after_delay_and_passes_late_comers():
    env = Environment()
    ev = Event(env, "pixel")
    out = []

    def spinner(name, start):
        yield start
        yield ev
        out.append((name, env.now))

    def tracer():
        yield 50
        ev.succeed(delay=30)

    env.process(spinner("early", 0))
    env.process(tracer())
    env.process(spinner("late", 100))
    env.run()
    assert out == [("early", 80), ("late", 100)]
    with pytest.raises(RuntimeError):
        ev.succeed()


def test_errors_are_reported():
    env = Environment()
    env.process((x for x in [np.int64(3)]), "np")
    with pytest.raises(TypeError, match="expected an int timeout"):
        env.run()
    env = Environment()
    env.process((x for x in [-1]), "neg")
    with pytest.raises(ValueError, match="negative timeout"):
        env.run()
    env = Environment()
    lock = Lock(env, "L")

    def hog():
        yield lock  # never released

    def starve():
        yield 1
        yield lock

    env.process(hog(), "hog")
    env.process(starve(), "starve")
    with pytest.raises(RuntimeError, match=r"deadlock.*starve"):
        env.run()
    with pytest.raises(RuntimeError, match="not held"):
        Lock(Environment()).release()


def test_runs_repeat_exactly():
    def build():
        env = Environment()
        lock = Lock(env)
        rng = np.random.default_rng(1)
        trace = []

        def worker(i, delays):
            for d in delays:
                yield int(d)
                yield lock
                trace.append((env.now, i))
                yield 3
                lock.release()

        for i in range(6):
            env.process(worker(i, rng.integers(0, 5, 20)), i)
        env.run()
        return trace, env.events

    assert build() == build()
