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
from ray.exceptions import RayTaskError

from es_ray.optimizers import make_optimizer
from es_ray.optimizers.lowrank import noise_of_config
from es_ray.optimizers.plan import StepPlan
from es_ray.optimizers.replica import Replica, ReplicaState
from es_ray.play.protocol import NodeBatch, NodeHeld, NodeReport, NodeTheta, Offspring, RelayBatch, Task
from es_ray.runtime.dealing import Dealer, NodeDealer, group_of
from es_ray.runtime.dealing_loop import BatchDealing, ChunkDealing, DealingLoop
from es_ray.runtime.store_free import StoreGauge
from es_ray.runtime.transport import GroupTransport, WorkerTransport


class NodeDispatcher:
    """Deals one node's batches to its workers (the actor `NodeDispatcherActor`; a plain class, so
    that tests/test_dealer.py drives its loop without Ray); one `take` at a time (the driver
    waits for the answer before it sends the next), so it needs no lock."""

    def __init__(self, timeout_s: float | None, stall_s: float = 60.0):
        self.members: dict[int, object] = {}  # pool index -> Worker handle
        self.dealer = Dealer()  # the node's chunks and who holds which
        self.generation = 0  # the last batch's
        # its calls to its workers outlive a take: their answers count in the next
        self.loop = DealingLoop(WorkerTransport(self.members, lambda: self.generation), stall_s, timeout_s)
        self.waits: list[float] = []  # round trips of chunks sent to idle workers, since the last answer
        self.lost: list[tuple[int, str]] = []  # (member, what happened), since the last answer
        self.replica: Replica | None = None  # the node's copy of the search (workers.theta: node)
        self.search_ref = None  # its search state, put on this node
        self.store = StoreGauge()  # this node's object store: θ_{g+1} waits for θ_g's room

    @ray.method(concurrency_group="heartbeat")
    def heartbeat(self) -> float:
        """A sign of life for the driver, answered while a `take` waits on the workers."""
        return time.time()

    def hold(self, config, state: ReplicaState, search: list, noise: list) -> NodeHeld:
        """Become the node's copy of the search at `state` (the driver's, less θ) and `search`
        (= [the ref of the driver's search state at that generation]), reading the run's noise
        (`noise` = [the table's ref, or None with counters]). The search state's mean is θ, and
        it stays this node's θ_t until the first `advance`: the node stores θ once from the start."""
        (noise_ref,), (search_ref,) = noise, search
        table = None if noise_ref is None else ray.get(noise_ref)
        stored = ray.get(search_ref)
        state = state.with_theta(stored.mean)
        run_noise = noise_of_config(config, list(state.param_shapes), table)
        self.replica = Replica(make_optimizer(config.optimizer, state.theta, run_noise), state)
        self.search_ref = search_ref
        self.replica.keep(stored)  # the strategy's own copy goes: the node's one θ_t is the stored one
        return NodeHeld(self.replica.generation, self.replica.checksum, [self.search_ref], 0.0)

    def advance(self, plan: StepPlan) -> NodeHeld:
        """θ_{g+1} from the driver's plan of generation g, put for the node's workers."""
        t0 = time.perf_counter()
        # θ_g's stored copy goes before the step (which copies it out first): the store frees
        # it while the step runs, and θ_{g+1} waits for that (a bounded time) to take its place
        stored = self.store.release(self.search_ref, self.replica.opt.theta.nbytes)
        self.search_ref = None
        checksum = self.replica.apply(plan)
        apply_s = time.perf_counter() - t0
        stored.wait()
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
        self.dealer.in_flight, self.dealer.last = batch.in_flight, not batch.more
        self.dealer.group = group_of(batch.group_size, lambda o: o.id)
        self.dealer.add(batch.offspring, batch.chunk_size)

        def task(chunk) -> Task:
            return Task(batch.generation, search, chunk, batch.policy_state, batch.training, batch.behaviour)

        def lost(w: int, why: str, restarted: bool) -> None:
            self.members.pop(w, None)
            self.lost.append((w, why))

        def done() -> bool:
            if self.lost or not self.members:
                return True
            if batch.more:
                return self.dealer.hungry()
            # with nothing more to come, a chunk still in flight counts too, also one of a member
            # that moved to another group meanwhile: the driver holds its offspring as this group's
            return self.dealer.idle() and not self.loop.calls

        dealing = ChunkDealing(self.dealer, task, lost, saw=self._saw)
        try:
            self.loop.run(dealing, done, watched=lambda w: w in self.members, generation=batch.generation)
        except RayTaskError as exc:
            raise exc.as_instanceof_cause() from None  # an environment that keeps raising: the run stops
        returned: tuple[Offspring, ...] = ()
        if not self.members:  # nobody left here to play them: the driver deals them elsewhere
            returned = tuple(self.dealer.take_queue())
        scores, play_s, requests = dealing.take_scores()
        wait = sum(self.waits) / len(self.waits) if self.waits else None
        report = NodeReport(tuple(scores), returned, tuple(self.lost), requests, play_s, wait)
        self.lost, self.waits = [], []
        return report

    def _saw(self, offspring: int, play_s: float, round_trip_s: float | None) -> None:
        if round_trip_s is not None:
            self.waits.append(round_trip_s)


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
        self.handles: dict = {}  # child key -> its NodeDispatcher
        self.members: dict = {}  # child key -> its workers
        self.changes: dict = {}  # child key -> (joined, left) not yet sent to it
        self.dealer = NodeDealer(deque())
        self.deal_id = None
        self.stall_s = stall_s
        self.loop = DealingLoop(GroupTransport(self.handles.get), stall_s)  # its calls outlive a take
        self.template: NodeBatch | None = None
        self.search_ref = None  # this dealing's θ_t, put on this node for the dispatchers' nodes
        self.store = StoreGauge()  # this node's object store: a dealing's θ_t waits for the last one's room

    @ray.method(concurrency_group="heartbeat")
    def heartbeat(self) -> float:
        """A sign of life for the driver, answered while a `take` waits on the dispatchers."""
        return time.time()

    def take(self, relay: RelayBatch) -> NodeReport:
        batch = relay.batch
        if relay.deal != self.deal_id:  # a new dealing: nothing of the last one is open (it ended scored)
            self.deal_id = relay.deal
            self.loop = DealingLoop(GroupTransport(self.handles.get), self.stall_s)
            self.dealer = NodeDealer(
                deque(),
                batch.chunk_size,
                batch.in_flight,
                ident=lambda o: o.id,
                group=group_of(batch.group_size, lambda o: o.id),
            )
            if isinstance(batch.search, ray.ObjectRef):  # θ_t put by the driver (workers.theta: driver):
                # its dispatchers' nodes fetch it from here, not every node from the driver's
                stored = ray.get(batch.search)
                last = self.store.release(self.search_ref, stored.mean.nbytes)
                self.search_ref = None  # the last dealing's goes first, and this one takes its place
                last.wait()
                self.search_ref = ray.put(stored)
                del stored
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
        lost, dead, waits = [], [], []
        counts = {"requests": 0, "play_s": 0.0}

        def request(b) -> NodeBatch:
            joined, left = self.changes.pop(b.group, ((), ()))
            return replace(
                self.template,
                offspring=b.offspring,
                chunk_size=b.chunk_size,
                more=b.more,
                joined=joined,
                left=left,
                in_flight=b.in_flight,
            )

        def report(key, r: NodeReport) -> None:
            lost.extend(r.lost)
            counts["requests"] += r.requests
            counts["play_s"] += r.play_s
            if r.round_trip_s is not None:
                waits.append(r.round_trip_s)

        def gone(key, why: str, restarted: bool) -> None:  # its workers go into the answer as lost
            lost.extend((w, f"lost its node dispatcher ({why})") for w in self.members.pop(key, ()))
            self.handles.pop(key, None)
            dead.append(key)

        dealing = BatchDealing(self.dealer, lambda: {k: self.members[k] for k in self.handles}, request, report, gone)
        self.loop.run(
            dealing,
            lambda: bool(lost) or not self.handles or self.dealer.should_answer(self.handles),
            watched=lambda key: key in self.handles,  # one regrouped elsewhere is the driver's to watch
        )
        returned = ()
        if not self.handles:  # no dispatcher left to deal to: the driver deals them elsewhere
            returned = tuple(self.dealer.pending)
            self.dealer.pending.clear()
        wait = sum(waits) / len(waits) if waits else None
        scores = tuple(dealing.scores.values())
        return NodeReport(scores, returned, tuple(lost), counts["requests"], counts["play_s"], wait, tuple(dead))


RelayActor = ray.remote(num_cpus=0, max_restarts=0, concurrency_groups={"heartbeat": 1})(Relay)
