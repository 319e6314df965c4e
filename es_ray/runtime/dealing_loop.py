"""The one dealing loop, as plain code (no Ray): every place that deals a generation drives it.

A loop holds the calls it has open, one per piece of work sent to a member (a chunk to a
worker, a batch to a node dispatcher or relay), and runs until its caller's condition holds:

1. it sends what its `Dealing` deals (`deal`),
2. waits, TICK_S at most, on the open calls, the heartbeats it sent and the caller's own refs
   (`extra`: the pool's pings of restarting workers),
3. hands each answer to the dealing (`answered`) and each member that is gone (its call failed:
   it died, Ray restarted it, its node went) to `lost`,
4. looks after the members that hold work: a heartbeat to each that has been quiet for
   HEARTBEAT_S, and a member that has left one unanswered for `stall_s`, or holds a call older
   than `timeout_s`, is restarted (`Transport.restart`) and reported lost,
5. and ends the generation with `GenerationStalled` once it has had work and nobody to give it
   to for `stall_s`.

What crosses the wire is the `Transport`'s: `RayTransport` (es_ray.runtime.transport) for the
runtime, tests/sim_ray.py's event heap for the tests. What is dealt, and what an answer or a
loss means, is the `Dealing`'s: `ChunkDealing` (chunks of offspring to workers: the pool's own
dealing and each node dispatcher's) and `BatchDealing` (batches to node groups: the driver's
with node dispatchers, and each relay's) are the only two.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Hashable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from es_ray.errors import RunError
from es_ray.play.protocol import EpisodeError, NodeReport, Offspring, Score, TaskResult
from es_ray.runtime.dealing import Dealer, NodeDealer
from es_ray.runtime.liveness import TICK_S, Liveness, Starved


class Lost(Exception):
    """A member is gone (its process died, Ray restarted it, its node went): `why`, in words."""

    def __init__(self, why: str):
        super().__init__(why)
        self.why = why


class GenerationStalled(RunError):
    """A generation cannot finish: its offspring have had no member to play them past
    workers.stall_s (every one lost, none back)."""


class Transport(Protocol):
    """How a loop reaches its members."""

    def send(self, member: Hashable, work: Any) -> Any: ...  # a ref for the answer
    def heartbeat(self, member: Hashable) -> Any: ...  # a ref answered by a thread of the member's own
    def wait(self, refs: list, timeout: float) -> list: ...  # the ready ones (at least one, or none by then)
    def get(self, ref: Any) -> Any: ...  # the answer, or raises Lost
    def restart(self, member: Hashable) -> None: ...  # kill it; Ray brings it back
    def now(self) -> float: ...


@dataclass(frozen=True)
class Call:
    """Work sent to a member: when, and whether the member held nothing then (its round trip is
    then measured)."""

    member: Hashable
    work: Any
    sent: float
    idle: bool


class Dealing(Protocol):
    """What a loop deals and what its answers mean."""

    def deal(self) -> list[tuple[Hashable, Any, bool]]: ...  # (member, work, whether it was idle)
    def answered(self, call: Call, answer: Any, now: float) -> None: ...
    def lost(self, member: Hashable, why: str, calls: list[Call], restarted: bool) -> None: ...
    def starving(self) -> bool: ...  # work to give and nobody to give it to
    def missing(self) -> list[Offspring]: ...  # what is not scored yet


class RunFailed(RunError):
    """The job cannot go on (an environment kept raising); the message says why."""


def run_failed(exc, env_id: str) -> RunFailed:
    """A member's own failure (a Ray task error: an environment that kept raising) as the run's."""
    cause = exc.as_instanceof_cause() if hasattr(exc, "as_instanceof_cause") else exc
    if isinstance(cause, EpisodeError):
        return RunFailed(str(cause.args[0]) if cause.args else str(cause))
    return RunFailed(f"env {env_id}: worker raised {type(cause).__name__}: {cause}")


def stalled_line(generation: int, where: str, missing: Sequence, stuck_s: float, stall_s: float) -> str:
    """The one line of a GenerationStalled: the generation, who deals it, the offspring still
    missing (a few ids, their number) and since when."""
    ids = sorted(o.id for o in missing)
    shown = ", ".join(map(str, ids[:8])) + (", …" if len(ids) > 8 else "")
    since = time.strftime("%H:%M:%S", time.localtime(time.time() - stuck_s))
    return (
        f"generation {generation} cannot finish: {len(ids)} offspring ({shown}) dealt by {where} have had no "
        f"worker to play them since {since} ({stuck_s:.0f} s, workers.stall_s = {stall_s:g}): every worker "
        "that could play them is lost and none came back; see the lines above for why, then --resume"
    )


@dataclass
class DealingLoop:
    transport: Transport
    stall_s: float
    timeout_s: float | None = None
    calls: dict = field(default_factory=dict)  # ref -> Call
    live: Liveness = field(init=False)

    def __post_init__(self):
        self.live = Liveness(self.stall_s)

    def send(self, member: Hashable, work: Any, idle: bool) -> None:
        self.calls[self.transport.send(member, work)] = Call(member, work, self.transport.now(), idle)

    def drop(self, member: Hashable) -> list[Call]:
        """`member`'s open calls, forgotten: an answer that still comes is not read."""
        self.live.forget(member)
        refs = [r for r, c in self.calls.items() if c.member == member]
        return [self.calls.pop(r) for r in refs]

    def holding(self) -> set:
        return {c.member for c in self.calls.values()}

    def run(
        self,
        dealing: Dealing,
        until: Callable[[], bool],
        extra: Callable[[], dict] = dict,
        watched: Callable[[Hashable], bool] = lambda m: True,
        generation: int = 0,
        where: str = "the pool",
    ) -> None:
        """Deal, wait and answer until `until()`; see the module docstring. `extra()`: the
        caller's refs to wait on beside its calls, each with what to do once it is ready.
        `watched(member)`: whether this loop looks after `member`'s liveness (a node dispatcher
        does not restart a worker that moved to another group)."""
        starved = Starved(self.stall_s)
        self._send(dealing)
        while not until():
            others = extra()
            refs = [*self.calls, *self.live.beats, *others]
            for ref in self.transport.wait(refs, TICK_S):
                if ref in others:
                    others[ref](ref)
                elif ref in self.live.beats:
                    self.live.heard(ref, self.transport.now(), self.transport.get)
                elif ref in self.calls:  # else: its member was dropped by an earlier answer
                    self._answer(dealing, ref)
            self._look_after(dealing, watched)
            self._send(dealing)
            stuck = starved.check(dealing.starving(), self.transport.now())
            if stuck is not None:
                raise GenerationStalled(stalled_line(generation, where, dealing.missing(), stuck, self.stall_s))

    def _send(self, dealing: Dealing) -> None:
        for member, work, idle in dealing.deal():
            self.send(member, work, idle)

    def _answer(self, dealing: Dealing, ref) -> None:
        call = self.calls[ref]
        try:
            answer = self.transport.get(ref)
        except Lost as gone:
            dealing.lost(call.member, gone.why, self.drop(call.member), restarted=False)
            return
        del self.calls[ref]
        now = self.transport.now()
        self.live.seen(call.member, now)
        dealing.answered(call, answer, now)

    def _look_after(self, dealing: Dealing, watched: Callable[[Hashable], bool]) -> None:
        now = self.transport.now()
        for member in self.live.watch({m for m in self.holding() if watched(m)}, now, self.transport.heartbeat):
            quiet = self.live.quiet_s(member, now)
            self.transport.restart(member)
            why = f"answered no heartbeat for {quiet:.0f} s (stopped, or stuck where it cannot answer)"
            dealing.lost(member, why, self.drop(member), restarted=True)
        if self.timeout_s:
            late = {c.member for c in self.calls.values() if now - c.sent > self.timeout_s and watched(c.member)}
            for member in sorted(late, key=str):
                self.transport.restart(member)
                why = f"exceeded workers.timeout_s = {self.timeout_s:g} s"
                dealing.lost(member, why, self.drop(member), restarted=True)


# ---------------------------------------------------------------------------- the two dealings
@dataclass
class ChunkDealing:
    """Chunks of offspring to workers, through a `Dealer` (greedy list scheduling): each answer
    a `TaskResult` whose scores count whoever sent it; a worker lost hands its chunks back to
    the front of the queue. `task(chunk)` makes what is sent; `on_lost(member, why, restarted)`
    tells the owner (the pool restarts and pings it; a node dispatcher reports it)."""

    dealer: Dealer
    task: Callable[[tuple], Any]
    on_lost: Callable[[Hashable, str, bool], None]
    saw: Callable[[int, float, float | None], None] = lambda n, play, wait: None  # es_ray.runtime.dealing.Pace
    chunk_of: Callable[[Any], tuple] = lambda task: task.offspring  # the chunk a sent task carries
    joining: Callable[[], Iterable[Hashable]] = tuple  # members (back) to deal to from now on
    scores: list[Score] = field(default_factory=list)  # answered since `take_scores`
    play_s: float = 0.0  # the workers' time on those
    requests: int = 0  # chunks sent since `take_scores`

    def deal(self) -> list[tuple[Hashable, Any, bool]]:
        for member in self.joining():
            self.dealer.join(member)
        sends = [(s.member, self.task(s.chunk), s.behind == 0) for s in self.dealer.deal()]
        self.requests += len(sends)
        return sends

    def answered(self, call: Call, answer: TaskResult, now: float) -> None:
        # a member that moved to another group meanwhile: its scores count all the same
        self.dealer.done(call.member, self.chunk_of(call.work))
        self.scores.extend(answer.scores)
        self.play_s += answer.play_s
        self.saw(len(answer.scores), answer.play_s, now - call.sent - answer.play_s if call.idle else None)

    def lost(self, member: Hashable, why: str, calls: list[Call], restarted: bool) -> None:
        self.dealer.leave(member)
        self.dealer.requeue([self.chunk_of(c.work) for c in calls])
        self.on_lost(member, why, restarted)

    def starving(self) -> bool:
        return bool(self.dealer.queue) and not self.dealer.held

    def missing(self) -> list[Offspring]:
        return self.dealer.pending_items()

    def take_scores(self) -> tuple[list[Score], float, int]:
        out = (self.scores, self.play_s, self.requests)
        self.scores, self.play_s, self.requests = [], 0.0, 0
        return out


@dataclass
class BatchDealing:
    """Batches of offspring to node groups, through a `NodeDealer`: a group has one call open at
    a time, and answers with a `NodeReport` (its scores, what it hands back, its workers lost).
    `groups()` gives the groups to deal to now, `request(batch)` what is sent for a batch;
    `on_report(group, report)` and `on_lost(group, why, restarted)` tell the owner."""

    dealer: NodeDealer
    groups: Callable[[], dict]
    request: Callable[[Any], Any]
    on_report: Callable[[Hashable, NodeReport], None]
    on_lost: Callable[[Hashable, str, bool], None]
    scores: dict = field(default_factory=dict)  # id -> Score

    def deal(self) -> list[tuple[Hashable, Any, bool]]:
        return [(b.group, self.request(b), True) for b in self.dealer.deal(self.groups())]

    def answered(self, call: Call, answer: NodeReport, now: float) -> None:
        for s in answer.scores:
            self.scores[s.id] = s
        self.dealer.answered(call.member, (s.id for s in answer.scores), answer.returned)
        self.on_report(call.member, answer)

    def lost(self, member: Hashable, why: str, calls: list[Call], restarted: bool) -> None:
        self.dealer.lose(member)
        self.on_lost(member, why, restarted)

    def starving(self) -> bool:
        return bool(self.dealer.pending) and not self.dealer.busy

    def missing(self) -> list[Offspring]:
        return list(self.dealer.pending)


def in_order(offspring: Iterable[Offspring], scores: dict) -> list[Score]:
    """The scores in offspring order, whatever the arrival order."""
    return [scores[o.id] for o in offspring]
