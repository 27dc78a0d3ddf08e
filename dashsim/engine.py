"""Logical-time event loop: one :class:`Environment` owns ``now`` (an int, in processor cycles).

Contract
--------
A *process* is a generator registered with :meth:`Environment.process`.  It runs until it
yields, and what it yields says when it continues:

``int d`` (d >= 0)
    a timeout: the process continues at ``now + d``.  Plain Python ints only (a numpy
    integer is rejected), so the hot path is one type check.
a :class:`Lock`
    acquire it: the process continues at once if the lock is free, otherwise when it is
    handed over by :meth:`Lock.release` (FIFO among waiters).  Releasing never blocks,
    so it is a plain method call, not a yield.
a :class:`Barrier`
    arrive and wait; when the last of ``parties`` arrives, all continue together at
    ``now + release_delay``.
an :class:`Event`
    wait until :meth:`Event.succeed` is called (at once if it already was).  The
    corner-pixel protocol's busy waiting on a pixel state uses it: a spinning processor is
    an Event waiter whose waiting time the protocol charges as synchronization.

Ordering: the queue of pending resumptions is a heap of ``(time, priority, seq, process)``.
Hand-overs (a lock grant, a barrier or event release) are ``URGENT`` (0), timeouts are
``NORMAL`` (1), and ``seq`` increases with every scheduling, so ties at equal time and
priority resume in the order they were scheduled.  Nothing depends on hashing, wall time
or object ids, so every run repeats exactly.

The engine keeps no statistics of its own beyond ``events`` (process resumptions, the
unit of "events per second"); the processes account their own cycles, because only they
know which category (busy, stall, synchronization, idle) a wait belongs to.
"""

from __future__ import annotations

from collections import deque
from heapq import heappop, heappush

URGENT = 0
NORMAL = 1


class Process:
    """A registered generator; ``done`` becomes True when it returns."""

    __slots__ = ("gen", "name", "done")

    def __init__(self, gen, name):
        self.gen = gen
        self.name = name
        self.done = False

    def __repr__(self):
        return f"Process({self.name!r}, done={self.done})"


class Environment:
    """Owns logical time and the heap of pending process resumptions."""

    __slots__ = ("now", "_heap", "_seq", "events", "_waitables")

    def __init__(self):
        self.now = 0
        self._heap = []
        self._seq = 0
        self.events = 0
        self._waitables = []  # locks, barriers, events: checked for deadlock after run()

    def process(self, gen, name=None) -> Process:
        """Register ``gen``; it first runs at the current time, after earlier-scheduled ones."""
        proc = Process(gen, name)
        self._schedule(proc, self.now, NORMAL)
        return proc

    def _schedule(self, proc, time, priority):
        heappush(self._heap, (time, priority, self._seq, proc))
        self._seq += 1

    def run(self) -> int:
        """Run until no process can continue; return the final ``now``.

        Raises RuntimeError if processes are left blocked (a lock never released, a
        barrier short of parties): a deadlock in the model is a bug, not a result.
        """
        heap = self._heap
        events = 0
        blocked_types = (Lock, Barrier, Event)
        while heap:
            time, _prio, _seq, proc = heappop(heap)
            self.now = time
            gen = proc.gen
            # Resume the process and keep it running while its requests are granted at
            # once (a free lock, a triggered event): no heap round trip for those.
            while True:
                events += 1
                try:
                    cmd = gen.send(None)
                except StopIteration:
                    proc.done = True
                    break
                if type(cmd) is int:
                    if cmd < 0:
                        raise ValueError(f"{proc.name}: negative timeout {cmd}")
                    heappush(heap, (time + cmd, NORMAL, self._seq, proc))
                    self._seq += 1
                    break
                if isinstance(cmd, blocked_types):
                    if cmd._request(self, proc):
                        continue
                    break
                raise TypeError(f"{proc.name} yielded {cmd!r}: expected an int timeout, a Lock, a Barrier or an Event")
        self.events += events
        stuck = {w.name: names for w in self._waitables if (names := w._waiting_names())}
        if stuck:
            raise RuntimeError(f"deadlock: processes still waiting at t={self.now}: {stuck}")
        return self.now


class _Waitable:
    __slots__ = ()

    def _register(self, env):
        env._waitables.append(self)


class Lock(_Waitable):
    """A mutual-exclusion lock with a FIFO queue of waiters.

    ``acquisitions`` counts grants; ``contended`` counts requests that had to wait.
    """

    __slots__ = ("env", "name", "holder", "waiters", "acquisitions", "contended")

    def __init__(self, env: Environment, name: str = "lock"):
        self.env = env
        self.name = name
        self.holder: Process | None = None
        self.waiters: deque[Process] = deque()
        self.acquisitions = 0
        self.contended = 0
        self._register(env)

    def _request(self, env, proc):
        if self.holder is None:
            self.holder = proc
            self.acquisitions += 1
            return True
        self.contended += 1
        self.waiters.append(proc)
        return False

    def release(self) -> None:
        """Free the lock now, or hand it to the first waiter (who continues now, URGENT)."""
        if self.holder is None:
            raise RuntimeError(f"{self.name}: release of a lock that is not held")
        if self.waiters:
            nxt = self.waiters.popleft()
            self.holder = nxt
            self.acquisitions += 1
            self.env._schedule(nxt, self.env.now, URGENT)
        else:
            self.holder = None

    def _waiting_names(self):
        return [p.name for p in self.waiters]


class Barrier(_Waitable):
    """A reusable barrier for ``parties`` processes; all leave at last arrival + release_delay."""

    __slots__ = ("env", "name", "parties", "release_delay", "waiting", "generation")

    def __init__(self, env: Environment, parties: int, release_delay: int = 0, name: str = "barrier"):
        if parties < 1:
            raise ValueError("a barrier needs at least one party")
        self.env = env
        self.name = name
        self.parties = parties
        self.release_delay = int(release_delay)
        self.waiting: list[Process] = []
        self.generation = 0
        self._register(env)

    def _request(self, env, proc):
        self.waiting.append(proc)
        if len(self.waiting) == self.parties:
            t = env.now + self.release_delay
            for w in self.waiting:  # arrival order: deterministic
                env._schedule(w, t, URGENT)
            self.waiting = []
            self.generation += 1
        return False

    def _waiting_names(self):
        return [p.name for p in self.waiting]


class Event(_Waitable):
    """A one-shot condition (e.g. "pixel traced"); waiters continue when it succeeds."""

    __slots__ = ("env", "name", "triggered", "waiters")

    def __init__(self, env: Environment, name: str = "event"):
        self.env = env
        self.name = name
        self.triggered = False
        self.waiters: list[Process] = []
        self._register(env)

    def _request(self, env, proc):
        if self.triggered:
            return True
        self.waiters.append(proc)
        return False

    def succeed(self, delay: int = 0) -> None:
        """Trigger now; waiters continue at ``now + delay`` (e.g. a coherence latency)."""
        if self.triggered:
            raise RuntimeError(f"{self.name}: triggered twice")
        self.triggered = True
        t = self.env.now + int(delay)
        for w in self.waiters:
            self.env._schedule(w, t, URGENT)
        self.waiters = []

    def _waiting_names(self):
        return [p.name for p in self.waiters]
