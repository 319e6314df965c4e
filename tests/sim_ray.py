"""An event-driven stand-in for the part of Ray that the dealing loops use, on a virtual clock:
`ray.wait`, `ray.get`, `ray.kill`, actors' `.remote` calls and their failures, as an event heap
that interleaves the loops of the driver, the node dispatchers and the relays.

A worker's task ends `durations[offspring id]` seconds after it starts, one task at a time per
worker; a scripted fault (`SimRay.at`) happens when the clock passes its time. The node
dispatchers and relays are the real plain classes (es_ray.runtime.node_dispatch), each call in
a thread that runs only while every other waits (`SimRay.spawn`). A loop that would
wait on refs that can never answer, or that spins without the clock moving, raises `Hung`
instead of hanging the test.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from types import SimpleNamespace

from ray.exceptions import GetTimeoutError, RayActorError, RayTaskError

from es_ray.play.protocol import Score, TaskResult, WorkerInfo
from es_ray.runtime.worker import NotAttached


class Hung(AssertionError):
    """The loop under test would wait forever, or spins without anything happening."""


class Ref:
    def __init__(self, done_at: float, value=None, error: BaseException | None = None, owner=None):
        self.done_at, self.value, self.error, self.owner = done_at, value, error, owner

    def hex(self) -> str:
        return f"{id(self):x}"


class _Thread:
    """A simulated process (the test's own, or one actor call): it runs only while it holds the
    baton, so that exactly one runs at a time and every run of a script is the same."""

    def __init__(self, name: str):
        self.name, self.go = name, threading.Event()
        self.ready = None  # while parked: a function of the clock that says whether it may go on
        self.next_time = None  # while parked: when it may go on at the latest (a deadline), or inf


class SimRay:
    """`ray` as the dealing loops call it, every call of a dispatcher or relay actor in a thread
    of its own, interleaved on the virtual clock: a call runs until it waits, then another runs,
    and the clock moves only when every one of them waits. `spin_limit`: scheduling rounds in a
    row without the clock moving before the loops count as hung (they deal and answer without
    anything being played)."""

    ObjectRef = Ref

    def __init__(self, spin_limit: int = 5000, horizon: float = 5000.0):
        self.now, self.horizon = 0.0, horizon
        self.faults: list[tuple[float, str, object]] = []  # (time, what, worker), sorted
        self.spin_limit, self.spins = spin_limit, 0
        self.lock = threading.Lock()
        self.main = _Thread("test")
        self.local = threading.local()
        self.runnable: deque[_Thread] = deque()
        self.parked: list[_Thread] = []
        self.hung: str | None = None

    # ---------------------------------------------------------------- faults
    def at(self, t: float, what: str, worker) -> None:
        """Script a fault: "kill" (SIGKILL: Ray restarts it) or "stop" (SIGSTOP: it stays silent)."""
        self.faults.append((t, what, worker))
        self.faults.sort(key=lambda f: f[0])

    # ---------------------------------------------------------------- scheduling
    def _me(self) -> _Thread:
        return getattr(self.local, "thread", self.main)

    def _pass_baton(self) -> None:
        """Called with the lock held by the thread that stops running: wake the next one."""
        while True:
            if self.runnable:
                self.runnable.popleft().go.set()
                return
            for t in self.parked:
                if t.ready(self.now):
                    self.parked.remove(t)
                    t.go.set()
                    self.spins += 1
                    if self.spins > self.spin_limit and self.hung is None:
                        self.hung = f"{self.spins} rounds at t = {self.now:.2f} s while the clock stood still"
                    return
            later = min([t.next_time() for t in self.parked] + [self.faults[0][0] if self.faults else math.inf])
            if math.isinf(later):
                self.hung = self.hung or f"every process waits on refs that never answer (t = {self.now:.2f} s)"
                for t in self.parked:  # each raises Hung
                    t.go.set()
                self.parked = []
                return
            while self.faults and self.faults[0][0] <= later:
                t, what, worker = self.faults.pop(0)
                self.now = max(self.now, t)
                worker.fault(what, self.now)
            self.now, self.spins = max(self.now, later), 0
            if self.now > self.horizon and self.hung is None:
                self.hung = f"the clock passed {self.horizon:g} s: the loops wait without end"

    def _park(self, ready, next_time) -> None:
        me = self._me()
        with self.lock:
            me.ready, me.next_time = ready, next_time
            me.go.clear()
            self.parked.append(me)
            self._pass_baton()
        me.go.wait()
        if self.hung is not None:
            raise Hung(self.hung)

    def spawn(self, name: str, fn, owner=None) -> Ref:
        """`fn()` in a simulated process of its own, as an actor runs a call; its Ref (never
        answered if `owner` was stopped meanwhile)."""
        ref = Ref(math.inf)
        thread = _Thread(name)

        def run():
            self.local.thread = thread
            thread.go.wait()
            try:
                if self.hung is None:
                    ref.value = fn()
            except Hung:
                pass
            except BaseException as exc:  # noqa: BLE001 - Ray hands an actor's exception to its caller
                ref.error = exc if isinstance(exc, RayTaskError) else RayTaskError(name, "", exc)
            with self.lock:
                ref.done_at = math.inf if getattr(owner, "stopped", False) else self.now
                self._pass_baton()

        with self.lock:
            self.runnable.append(thread)
        threading.Thread(target=run, daemon=True).start()
        return ref

    # ---------------------------------------------------------------- the API
    def wait(self, refs, num_returns=1, timeout=None, fetch_local=True):
        refs = list(refs)
        if num_returns > len(refs):
            raise ValueError("num_returns cannot be greater than the number of objects")
        deadline = math.inf if timeout is None else self.now + timeout

        def ready(now):
            return now >= deadline or sum(r.done_at <= now for r in refs) >= num_returns

        def next_time():
            later = sorted(r.done_at for r in refs if r.done_at > self.now)
            need = num_returns - sum(r.done_at <= self.now for r in refs)
            return min(deadline, later[need - 1] if len(later) >= need else math.inf)

        if timeout != 0:
            self._park(ready, next_time)
        done = [r for r in refs if r.done_at <= self.now][:num_returns]
        return done, [r for r in refs if r not in done]

    def get(self, ref, timeout=None):
        if isinstance(ref, list):
            return [self.get(r, timeout) for r in ref]
        if ref.done_at > self.now:
            deadline = math.inf if timeout is None else self.now + timeout
            self._park(lambda now: now >= min(ref.done_at, deadline), lambda: min(ref.done_at, deadline))
            if ref.done_at > self.now:
                raise GetTimeoutError("timed out")
        if ref.error is not None:
            raise ref.error
        return ref.value

    def put(self, value):
        return Ref(self.now, value)

    def kill(self, handle, no_restart=True):
        kill = getattr(handle, "killed", None)
        if kill is not None:
            kill(self.now, restart=not no_restart)


def actor_died(what: str) -> RayActorError:
    err = RayActorError()
    err.args = (what,)
    return err


def not_attached(index: int) -> RayTaskError:
    return RayTaskError("evaluate", "", NotAttached(f"worker {index} restarted and has no noise table yet"))


class SimWorker:
    """A Worker actor: `evaluate` plays a chunk in the sum of its offspring's durations (times
    `slow`); a kill
    fails what it holds and restarts it (after `restart_s`) without the noise table; a stop
    (SIGSTOP) leaves what it holds unanswered until it is killed."""

    def __init__(self, sim: SimRay, index: int, node: str, durations, restart_s: float = 0.5, slow: float = 1.0):
        self.sim, self.index, self.node, self.durations, self.restart_s = sim, index, node, durations, restart_s
        self.slow = slow  # its play takes this many times the offspring's durations
        self.free_at = 0.0
        self.up_at = 0.0  # when it answers calls (after a restart)
        self.attached = True
        self.stopped = False
        self.open: list[Ref] = []  # refs not answered yet
        self.pid = 1000 + index
        self.sent: list[tuple[int, tuple[int, ...]]] = []  # (worker, offspring ids) of every task
        self.evaluate = SimpleNamespace(remote=self._evaluate)
        self.attach = SimpleNamespace(remote=self._attach)
        self.info = SimpleNamespace(remote=lambda: Ref(self.sim.now, self._info()))
        self.heartbeat = SimpleNamespace(remote=self._heartbeat)

    def _info(self) -> WorkerInfo:
        return WorkerInfo(self.index, self.node, self.pid, None)

    def _start(self) -> float:
        return max(self.sim.now, self.free_at, self.up_at)

    def _evaluate(self, task):
        ids = tuple(o.id for o in task.offspring)
        self.sent.append((self.index, ids))
        start = self._start()
        if not self.attached and start >= self.up_at:
            return Ref(start, error=not_attached(self.index), owner=self)
        play = self.slow * float(sum(self.durations[i] for i in ids))
        scores = tuple(Score(i, -float(i), 1, 1) for i in ids)
        result = TaskResult(task.generation, self.index, scores, play)
        ref = Ref(math.inf if self.stopped else start + play, result, owner=self)
        if not self.stopped:
            self.free_at = start + play
        self.open.append(ref)
        return ref

    def _attach(self, refs=None, config=None, index=None):
        start = self._start()
        ref = Ref(math.inf if self.stopped else start, self._info(), owner=self)
        if not self.stopped:
            self.free_at = start
            self.attached = True
        self.open.append(ref)
        return ref

    def _heartbeat(self):
        ref = Ref(math.inf if self.stopped else self.sim.now, self.sim.now, owner=self)
        self.open.append(ref)
        return ref

    def fault(self, what: str, now: float) -> None:
        if what == "stop":
            self.stopped = True
            for ref in self.open:
                if ref.done_at > now:
                    ref.done_at = math.inf
            return
        self.killed(now, restart=True)

    def killed(self, now: float, restart: bool = True) -> None:
        for ref in self.open:
            if ref.done_at > now:
                ref.done_at, ref.error = now, actor_died(f"worker {self.index} died")
        self.open = []
        self.stopped, self.attached = False, False
        self.up_at = self.free_at = now + self.restart_s


class SimActor:
    """A node dispatcher or relay actor: the real plain class, each call run in a simulated
    process of its own, one call at a time (a later call starts once the earlier one answered)."""

    def __init__(self, sim: SimRay, obj):
        self.sim, self.obj, self.dead, self.stopped = sim, obj, False, False
        self.last: Ref | None = None
        for name in ("take", "hold", "advance", "heartbeat"):
            if hasattr(obj, name):
                setattr(self, name, SimpleNamespace(remote=self._call(name, getattr(obj, name))))

    def _call(self, name, method):
        def remote(*args):
            if self.dead:
                return Ref(self.sim.now, error=actor_died(f"{type(self.obj).__name__} died"))
            if self.stopped:
                return Ref(math.inf)
            if name == "heartbeat":  # its own thread: answered at once, beside a take
                return Ref(self.sim.now, method())
            before = self.last

            def run():
                if before is not None and before.done_at > self.sim.now:
                    self.sim.get(before) if before.error is None else None
                if self.dead:
                    raise actor_died(f"{type(self.obj).__name__} died")
                return method(*args)

            self.last = self.sim.spawn(f"{type(self.obj).__name__}.{name}", run, owner=self)
            return self.last

        return remote

    def killed(self, now: float, restart: bool = False) -> None:
        self.dead = True

    def fault(self, what: str, now: float) -> None:
        """SIGSTOP ("stop"): its answers and heartbeats never come."""
        self.stopped = True


class ActorFactory:
    """`NodeDispatcherActor` / `RelayActor` as the pool makes them: `.options(...).remote(*args)`."""

    def __init__(self, sim: SimRay, cls):
        self.sim, self.cls, self.made = sim, cls, []

    def options(self, **_):
        return self

    def remote(self, *args):
        actor = SimActor(self.sim, self.cls(*args))
        self.made.append(actor)
        return actor
