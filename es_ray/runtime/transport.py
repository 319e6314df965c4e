"""How the dealing loop (es_ray.runtime.dealing_loop) reaches its members through Ray: calls to
Worker actors (`WorkerTransport`: the pool's own dealing and each node dispatcher's) and to node
dispatchers or relays (`GroupTransport`: the driver's and each relay's). A call that fails
because its member is gone (its process died, Ray restarted it, its node was lost) is `Lost`;
any other failure of the member's own (an environment that keeps raising) is raised as Ray
raised it."""

from __future__ import annotations

from collections.abc import Callable, Hashable, Mapping

import ray
from ray.exceptions import ActorUnschedulableError, RayActorError, RayTaskError

from es_ray.runtime.dealing_loop import Lost
from es_ray.runtime.liveness import TICK_S, Liveness, pause
from es_ray.runtime.liveness import now as clock
from es_ray.runtime.worker import NotAttached


def wait(refs: list, timeout: float) -> list:
    """Every ref of `refs` that is ready once one is, or none after `timeout` s."""
    if not refs:
        return pause(timeout)
    ready, _ = ray.wait(refs, num_returns=1, timeout=timeout)
    if ready and len(refs) > 1:
        ready, _ = ray.wait(refs, num_returns=len(refs), timeout=0)
    return ready


def wait_alive(ref, heartbeat: Callable[[], object], stall_s: float, timeout_s: float | None = None) -> str | None:
    """Wait for the one call `ref` as long as its actor answers `heartbeat()` (a call on its own
    thread): None once `ref` is ready, "silent" when a heartbeat went unanswered for `stall_s`,
    "timeout" past `timeout_s`. Every wait wakes at TICK_S."""
    live, t0 = Liveness(stall_s), clock()
    while ref not in (ready := ray.wait([ref, *live.beats], num_returns=1, timeout=TICK_S)[0]):
        for beat in ready:
            live.heard(beat, clock(), ray.get)
        now = clock()
        if timeout_s and now - t0 > timeout_s:
            return "timeout"
        if live.watch({"it"}, now, lambda _: heartbeat()):
            return "silent"
    return None


class WorkerTransport:
    """Tasks to the Worker actors of `handles` (member -> actor; read at each call, so members
    may come and go); `generation()` names the generation in the lines of a loss."""

    def __init__(self, handles: Mapping[Hashable, object], generation: Callable[[], int]):
        self.handles, self.generation = handles, generation

    def send(self, member, task):
        return self.handles[member].evaluate.remote(task)

    def heartbeat(self, member):
        return self.handles[member].heartbeat.remote()

    def wait(self, refs: list, timeout: float) -> list:
        return wait(refs, timeout)

    def get(self, ref):
        try:
            return ray.get(ref)
        except RayActorError as exc:
            raise Lost(f"died in generation {self.generation()} ({type(exc).__name__})") from None
        except RayTaskError as exc:
            if isinstance(exc.as_instanceof_cause(), NotAttached):
                raise Lost("was restarted by Ray") from None
            raise

    def restart(self, member) -> None:
        ray.kill(self.handles[member], no_restart=False)

    def now(self) -> float:
        return clock()


class GroupTransport:
    """`take` calls to node dispatchers or relays, `handle(key)` giving each one's actor."""

    def __init__(self, handle: Callable[[Hashable], object]):
        self.handle = handle

    def send(self, key, request):
        return self.handle(key).take.remote(request)

    def heartbeat(self, key):
        return self.handle(key).heartbeat.remote()

    def wait(self, refs: list, timeout: float) -> list:
        return wait(refs, timeout)

    def get(self, ref):
        try:
            return ray.get(ref)
        except (RayActorError, ActorUnschedulableError) as exc:
            raise Lost(f"died ({type(exc).__name__})") from None

    def restart(self, key) -> None:
        handle = self.handle(key)
        if handle is not None:
            ray.kill(handle)

    def now(self) -> float:
        return clock()
