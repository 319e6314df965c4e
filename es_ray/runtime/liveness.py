"""Which members of a dealing loop are alive, as plain state (no Ray): every wait of a loop wakes
at TICK_S at the latest and asks this.

A member that holds work (a worker's chunk, a node dispatcher's batch) and has not answered
for HEARTBEAT_S is sent a heartbeat: a call that its actor answers on a thread of its own
(es_ray.runtime.worker, es_ray.runtime.node_dispatch), beside the episode it plays. So a long
episode that is still running answers and is never cut, while a process that cannot answer at
all (SIGSTOP'd, wedged in C code that holds the GIL, its node cut off) is found once its
heartbeat has been unanswered for `workers.stall_s`: the loop then hands out its work again
and restarts it. `workers.timeout_s`, where set, still caps a chunk however alive its worker is.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Hashable, Iterable
from dataclasses import dataclass, field

TICK_S = 1.0  # the longest any dealing loop waits before it looks again
HEARTBEAT_S = 5.0  # a member that holds work and has said nothing this long is asked


def now() -> float:
    """The dealing loops' clock (a test's virtual clock stands in for it: tests/sim_ray.py)."""
    return time.monotonic()


def pause(seconds: float) -> list:
    """Wait `seconds` with nothing to wait on (no member to hear from): no answers."""
    time.sleep(seconds)
    return []


@dataclass
class Liveness:
    """Heartbeats of the members that hold work. A loop calls `watch` at each wake-up with the
    members that hold work: it sends the heartbeats that are due (through `ask`, which returns
    the call's ref) and returns the members silent for `stall_s`; `heard` takes a heartbeat's
    answer (a ref in `beats`), `seen` any other sign of life (a chunk answered)."""

    stall_s: float
    heartbeat_s: float = HEARTBEAT_S
    last_seen: dict[Hashable, float] = field(default_factory=dict)  # members that hold work -> last sign of life
    open: dict[Hashable, float] = field(default_factory=dict)  # member -> when its open heartbeat was sent
    beats: dict = field(default_factory=dict)  # open heartbeat ref -> member

    def seen(self, member: Hashable, t: float) -> None:
        if member in self.last_seen:
            self.last_seen[member] = t
        self._close(member)

    def heard(self, ref, t: float, get: Callable) -> None:
        """A heartbeat answered (`get` reads it: one that raises says nothing, the member's own
        calls say how it failed)."""
        member = self.beats.pop(ref)
        try:
            get(ref)
        except Exception:  # noqa: BLE001 - a dead member's heartbeat: its tasks report the death
            return
        self.seen(member, t)

    def watch(self, holding: Iterable[Hashable], t: float, ask: Callable) -> list[Hashable]:
        holding = set(holding)
        for m in [m for m in self.last_seen if m not in holding]:  # holds nothing now: not watched
            self.forget(m)
        for m in holding:
            self.last_seen.setdefault(m, t)
            if m not in self.open and t - self.last_seen[m] >= self.heartbeat_s:
                self.beats[ask(m)] = m
                self.open[m] = t
        silent = sorted((m for m, sent in self.open.items() if t - sent >= self.stall_s), key=str)
        return silent

    def quiet_s(self, member: Hashable, t: float) -> float:
        """Seconds since `member` last showed a sign of life (0 if it is not watched)."""
        return t - self.last_seen.get(member, t)

    def forget(self, member: Hashable) -> None:
        """`member` holds nothing now, or is gone."""
        self.last_seen.pop(member, None)
        self._close(member)

    def _close(self, member: Hashable) -> None:
        self.open.pop(member, None)
        for ref in [r for r, m in self.beats.items() if m == member]:
            del self.beats[ref]


@dataclass
class Starved:
    """How long a dealing loop has had offspring to play and no member to play them (all lost,
    none back yet); past `stall_s` the generation cannot finish."""

    stall_s: float
    since: float | None = None

    def check(self, starving: bool, t: float) -> float | None:
        """The seconds it has starved, once past `stall_s`; else None."""
        if not starving:
            self.since = None
            return None
        self.since = t if self.since is None else self.since
        return t - self.since if t - self.since >= self.stall_s else None
