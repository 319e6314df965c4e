"""Per-node dispatch: `NodeDispatcher` actors (`NodeDispatcherActor`) on each node (one for each WORKERS_PER_DISPATCHER
workers there) deal that node's share of a generation to the node's own workers, so that the
driver's requests grow with the nodes, not with λ (`workers.dispatch: per_node`;
es_ray.runtime.pool decides when).

The driver hands a dispatcher batches of offspring (`NodeBatch`), dealt by
es_ray.runtime.dealing.NodeDealer: at first enough to fill two places of each of its workers,
later a share of what is left in proportion to its workers, with the chunk size the driver's
own factoring would give now. The dispatcher cuts a batch into chunks of that size and deals
them with the one dealer (es_ray.runtime.dealing.Dealer): greedily, each worker holding the
batch's `in_flight` chunks at once (one, unless a round trip matters), and answers
(`NodeReport`: every score finished since its last answer, the workers' play time and the
round trips it saw) as soon as

- its queue is empty while a worker has a free place and the driver has more to hand out, or
- the driver has nothing more and everything the node holds is scored, or
- a worker was lost (it died, was restarted by Ray, or ran past workers.timeout_s): its chunk
  goes back to the node's queue, and the driver brings the worker back (attach, ping) on
  whichever node Ray restarts it. A node left with no workers hands its offspring back.

A node that dies takes its dispatcher with it: the driver hands the node's unscored offspring
out again elsewhere. Scores depend on the offspring alone, never on who played them, so θ does
not depend on any of this.

With `workers.theta: node` the dispatcher also holds the node's copy of the search
(es_ray.optimizers.replica): made once from the driver's state (`hold`), moved each generation
by the driver's step plan (`advance`), its θ_t put on this node for the node's workers, so
that θ never crosses the network; each answer carries θ's checksum for the driver to compare.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import replace

import ray
from ray.exceptions import ActorUnschedulableError, RayActorError, RayTaskError

from es_ray.optimizers import make_optimizer
from es_ray.optimizers.lowrank import noise_of_config
from es_ray.optimizers.plan import StepPlan
from es_ray.optimizers.replica import Replica, ReplicaState
from es_ray.play.protocol import NodeBatch, NodeHeld, NodeReport, NodeTheta, Offspring, RelayBatch, Score, Task
from es_ray.runtime.dealing import Dealer, NodeDealer, group_of
from es_ray.runtime.liveness import TICK_S, Liveness, pause
from es_ray.runtime.liveness import now as clock
from es_ray.runtime.worker import NotAttached


class NodeDispatcher:
    """Deals one node's batches to its workers (the actor `NodeDispatcherActor`; a plain class, so
    that tests/test_dealer.py drives its loop without Ray); one `take` at a time (the driver
    waits for the answer before it sends the next), so it needs no lock."""

    def __init__(self, timeout_s: float | None, stall_s: float = 60.0):
        self.timeout_s = timeout_s
        self.live = Liveness(stall_s)  # its workers' heartbeats (es_ray.runtime.liveness)
        self.members: dict[int, object] = {}  # pool index -> Worker handle
        self.dealer = Dealer()  # the node's chunks and who holds which
        self.inflight: dict = {}  # ref -> (member, task, submit time, whether the member held nothing then)
        self.finished: list[Score] = []
        self.play_s = 0.0  # the workers' time on the finished scores' tasks
        self.waits: list[float] = []  # round trips of chunks sent to idle workers, since the last answer
        self.lost: list[tuple[int, str]] = []  # (member, what happened), since the last answer
        self.requests = 0  # tasks sent to workers, since the last answer
        self.generation = 0  # the last batch's
        self.replica: Replica | None = None  # the node's copy of the search (workers.theta: node)
        self.search_ref = None  # its search state, put on this node

    @ray.method(concurrency_group="heartbeat")
    def heartbeat(self) -> float:
        """A sign of life for the driver, answered while a `take` waits on the workers."""
        return time.time()

    def hold(self, config, state: ReplicaState, noise: list) -> NodeHeld:
        """Become the node's copy of the search at `state` (the driver's), reading the run's
        noise (`noise` = [the table's ref, or None with counters])."""
        (noise_ref,) = noise
        table = None if noise_ref is None else ray.get(noise_ref)
        run_noise = noise_of_config(config, list(state.param_shapes), table)
        self.replica = Replica(make_optimizer(config.optimizer, state.theta, run_noise), state)
        return self._put_search(self.replica.checksum)

    def advance(self, plan: StepPlan) -> NodeHeld:
        """θ_{g+1} from the driver's plan of generation g, put for the node's workers."""
        t0 = time.perf_counter()
        checksum = self.replica.apply(plan)
        return self._put_search(checksum, time.perf_counter() - t0)

    def _put_search(self, checksum: int, apply_s: float = 0.0) -> NodeHeld:
        self.search_ref = None  # the last generation's goes first: a node holds one θ_t in its store
        self.search_ref = ray.put(self.replica.search_state())
        self.replica.keep(ray.get(self.search_ref))  # the node's one θ_t is the stored one
        return NodeHeld(self.replica.generation, checksum, [self.search_ref], apply_s)

    def take(self, batch: NodeBatch) -> NodeReport:
        self.generation = batch.generation
        for w in batch.left:  # moved to another group: what it holds still answers here
            self.members.pop(w, None)
            self.dealer.leave(w)
        for w, handle in batch.joined:
            self.members[w] = handle
            self.dealer.join(w)
        search = batch.search
        if isinstance(search, NodeTheta):  # this node's own θ_t
            if self.replica is None or self.replica.generation != search.generation:
                at = None if self.replica is None else self.replica.generation
                raise RuntimeError(f"a batch of generation {search.generation} for a node dispatcher at θ_{at}")
            search = self.search_ref
        self.dealer.in_flight = batch.in_flight
        self.dealer.group = group_of(batch.group_size, lambda o: o.id)
        self.dealer.add(batch.offspring, batch.chunk_size)

        def task(chunk) -> Task:
            return Task(batch.generation, search, chunk, batch.policy_state, batch.training, batch.behaviour)

        while True:
            self._send(task)
            if self.lost or not self.members:
                break
            if batch.more and self.dealer.hungry():
                break
            # with nothing more to come, a chunk still in flight counts too, also one of a member
            # that moved to another group meanwhile: the driver holds its offspring as this group's
            if not batch.more and self.dealer.idle() and not self.inflight:
                break
            self._collect()
        returned: tuple[Offspring, ...] = ()
        if not self.members:  # nobody left here to play them: the driver deals them elsewhere
            returned = tuple(self.dealer.take_queue())
        wait = sum(self.waits) / len(self.waits) if self.waits else None
        report = NodeReport(tuple(self.finished), returned, tuple(self.lost), self.requests, self.play_s, wait)
        self.finished, self.lost, self.requests, self.play_s, self.waits = [], [], 0, 0.0, []
        return report

    def _send(self, task) -> None:
        for s in self.dealer.deal():
            self.inflight[self.members[s.member].evaluate.remote(task(s.chunk))] = (
                s.member,
                s.chunk,
                clock(),
                s.behind == 0,
            )
            self.requests += 1

    def _drop(self, w: int, why: str) -> None:
        """Member `w` is out: its chunks go back to the front of the queue."""
        self.live.forget(w)
        chunks = [self.inflight.pop(r)[1] for r in [r for r, (x, *_) in self.inflight.items() if x == w]]
        self.dealer.leave(w)
        self.dealer.requeue(chunks)
        self.members.pop(w, None)
        self.lost.append((w, why))

    def _collect(self) -> None:
        """Wait for at least one answer (TICK_S at most), take every one that is in, then look
        after the workers: heartbeats, the silent ones and those past workers.timeout_s."""
        refs = list(self.inflight) + list(self.live.beats)
        ready = ray.wait(refs, num_returns=1, timeout=TICK_S)[0] if refs else pause(TICK_S)
        if ready:
            ready, _ = ray.wait(refs, num_returns=len(refs), timeout=0)
        for ref in ready:
            if ref in self.live.beats:
                self.live.heard(ref, clock(), ray.get)
                continue
            if ref not in self.inflight:  # its member was dropped by an earlier answer of this batch
                continue
            w, chunk, sent, was_idle = self.inflight[ref]
            try:
                result = ray.get(ref)
            except RayActorError as exc:
                self._drop(w, f"died in generation {self.generation} ({type(exc).__name__})")
                continue
            except RayTaskError as exc:
                cause = exc.as_instanceof_cause()
                if not isinstance(cause, NotAttached):
                    raise cause from None  # an environment that keeps raising: the run stops
                self._drop(w, "was restarted by Ray")
                continue
            del self.inflight[ref]
            self.dealer.done(w, chunk)  # a member moved to another group meanwhile: its scores count all the same
            self.live.seen(w, clock())
            self.finished.extend(result.scores)
            self.play_s += result.play_s
            if was_idle:
                self.waits.append(clock() - sent - result.play_s)
        now = clock()
        handles = {w: h for w, h in self.members.items()}
        holding = {w for w, *_ in self.inflight.values() if w in handles}
        for w in self.live.watch(holding, now, lambda w: handles[w].heartbeat.remote()):
            quiet = self.live.quiet_s(w, now)
            ray.kill(self.members[w], no_restart=False)
            self._drop(w, f"answered no heartbeat for {quiet:.0f} s (stopped, or stuck where it cannot answer)")
        if self.timeout_s:
            for w in {w for w, _, t0, _ in self.inflight.values() if now - t0 > self.timeout_s and w in self.members}:
                ray.kill(self.members[w], no_restart=False)
                self._drop(w, f"exceeded workers.timeout_s = {self.timeout_s:g} s")


NodeDispatcherActor = ray.remote(num_cpus=0, max_restarts=0, concurrency_groups={"heartbeat": 1})(NodeDispatcher)


class Relay:
    """A second level of dealing (`workers.dispatch: relayed`): the driver's batches go to a
    relay, which deals them to its node dispatchers with the one dealer
    (es_ray.runtime.dealing.NodeDealer) exactly as the driver deals to node dispatchers, and
    answers the driver as a node dispatcher does (`NodeReport`): once nothing is pending here
    while one of its dispatchers waits for work and the driver has more, or once everything is
    scored. So the driver's requests grow with the relays, not with the nodes; and θ_t (with
    `workers.theta: driver`) is fetched by the relay's node from the driver's and by its
    dispatchers' nodes from the relay's, a tree instead of every node from the driver's. Its dispatchers'
    calls may outlive a `take` (their answers come in during the next); a dispatcher that dies
    hands its offspring back here, its workers go into the answer as lost and its key into
    `dead`. One `take` at a time, as a node dispatcher."""

    def __init__(self, stall_s: float = 60.0):
        self.live = Liveness(stall_s)  # its dispatchers' heartbeats (es_ray.runtime.liveness)
        self.handles: dict = {}  # child key -> its NodeDispatcher
        self.members: dict = {}  # child key -> its workers
        self.changes: dict = {}  # child key -> (joined, left) not yet sent to it
        self.dealer = NodeDealer(deque())
        self.deal_id = None
        self.calls: dict = {}  # ref of a child's take -> child key
        self.template: NodeBatch | None = None
        self.search_ref = None  # this dealing's θ_t, put on this node for the dispatchers' nodes

    @ray.method(concurrency_group="heartbeat")
    def heartbeat(self) -> float:
        """A sign of life for the driver, answered while a `take` waits on the dispatchers."""
        return time.time()

    def take(self, relay: RelayBatch) -> NodeReport:
        batch = relay.batch
        if relay.deal != self.deal_id:  # a new dealing: nothing of the last one is open (it ended scored)
            self.deal_id, self.calls = relay.deal, {}
            self.dealer = NodeDealer(
                deque(),
                batch.chunk_size,
                batch.in_flight,
                ident=lambda o: o.id,
                group=group_of(batch.group_size, lambda o: o.id),
            )
            if isinstance(batch.search, ray.ObjectRef):  # θ_t put by the driver (workers.theta: driver):
                # its dispatchers' nodes fetch it from here, not every node from the driver's
                self.search_ref = None  # the last dealing's goes first
                self.search_ref = ray.put(ray.get(batch.search))
        if isinstance(batch.search, ray.ObjectRef):
            batch = replace(batch, search=self.search_ref)
        for child in relay.children:
            self.handles[child.key], self.members[child.key] = child.handle, child.members
            joined, left = self.changes.get(child.key, ((), ()))
            self.changes[child.key] = (joined + child.joined, left + child.left)
        for key in [k for k in self.handles if k not in {c.key for c in relay.children}]:
            del self.handles[key], self.members[key]  # regrouped elsewhere by the driver
        self.template = batch
        self.dealer.chunk_size, self.dealer.in_flight = batch.chunk_size, batch.in_flight
        self.dealer.pending.extend(batch.offspring)
        self.dealer.upstream_more = batch.more
        finished, lost, dead, requests, play_s, waits = [], [], [], 0, 0.0, []
        while True:
            for b in self.dealer.deal({k: self.members[k] for k in self.handles}):
                joined, left = self.changes.pop(b.group, ((), ()))
                request = replace(
                    self.template,
                    offspring=b.offspring,
                    chunk_size=b.chunk_size,
                    more=b.more,
                    joined=joined,
                    left=left,
                    in_flight=b.in_flight,
                )
                self.calls[self.handles[b.group].take.remote(request)] = b.group
            if lost or not self.handles or self.dealer.should_answer(self.handles):
                break
            waiting = list(self.calls) + list(self.live.beats)
            ready = ray.wait(waiting, num_returns=1, timeout=TICK_S)[0] if waiting else pause(TICK_S)
            for ref in ready:
                if ref in self.live.beats:
                    self.live.heard(ref, clock(), ray.get)
                    continue
                if ref not in self.calls:  # its dispatcher was found silent meanwhile
                    continue
                key = self.calls.pop(ref)
                try:
                    report = ray.get(ref)
                except (RayActorError, ActorUnschedulableError) as exc:  # the node (or the dispatcher) is gone
                    lost.extend(self._lose_child(key, f"lost its node dispatcher ({type(exc).__name__})"))
                    dead.append(key)
                    continue
                self.live.seen(key, clock())
                finished.extend(report.scores)
                self.dealer.answered(key, (s.id for s in report.scores), report.returned)
                lost.extend(report.lost)
                requests += report.requests
                play_s += report.play_s
                if report.round_trip_s is not None:
                    waits.append(report.round_trip_s)
            now = clock()
            busy = {k for k in self.calls.values() if k in self.handles}
            for key in self.live.watch(busy, now, lambda k: self.handles[k].heartbeat.remote()):
                quiet = self.live.quiet_s(key, now)
                ray.kill(self.handles[key])
                for ref in [r for r, k in self.calls.items() if k == key]:
                    del self.calls[ref]
                lost.extend(self._lose_child(key, f"lost its node dispatcher (no heartbeat for {quiet:.0f} s)"))
                dead.append(key)
        returned = ()
        if not self.handles:  # no dispatcher left to deal to: the driver deals them elsewhere
            returned = tuple(self.dealer.pending)
            self.dealer.pending.clear()
        wait = sum(waits) / len(waits) if waits else None
        return NodeReport(tuple(finished), returned, tuple(lost), requests, play_s, wait, tuple(dead))

    def _lose_child(self, key, why: str) -> list:
        """Dispatcher `key` is gone: its offspring come back here, its workers are lost."""
        self.dealer.lose(key)
        self.live.forget(key)
        self.handles.pop(key, None)
        return [(w, why) for w in self.members.pop(key, ())]


RelayActor = ray.remote(num_cpus=0, max_restarts=0, concurrency_groups={"heartbeat": 1})(Relay)
