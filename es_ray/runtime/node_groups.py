"""A pool's node dispatchers and relays (`workers.dispatch: per_node` and `relayed`), and θ held on
the nodes (`workers.theta: node`).

The pool's members are grouped by node, WORKERS_PER_DISPATCHER at most a group, each group dealt
to by its own node dispatcher (es_ray.runtime.node_dispatch), and with `relayed` the dispatchers
under relays; the groups are stable (es_ray.runtime.dealing.dispatch_groups), so a member lost or
back moves no other. The driver deals batches to the groups (or relays) through the one dealing
loop (es_ray.runtime.dealing_loop, `BatchDealing`); a dispatcher or relay that dies or goes
silent has its offspring dealt again and is made anew. With `workers.theta: node` each
dispatcher also holds the node's copy of the search: made from the driver's state, moved by
the driver's step plan each generation, checked against the driver's checksum.
"""

from __future__ import annotations

import contextlib
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import ray
from ray.exceptions import ActorUnschedulableError, RayActorError, RayTaskError

from es_ray.errors import RunError
from es_ray.play.protocol import NodeBatch, NodeReport, RelayBatch, RelayChild, Score
from es_ray.runtime.dealing import NodeDealer, dispatch_groups, group_of, keep_relays, relay_groups
from es_ray.runtime.dealing_loop import BatchDealing, DealingLoop, in_order, run_failed
from es_ray.runtime.node_dispatch import NodeDispatcherActor, RelayActor
from es_ray.runtime.transport import GroupTransport, wait_alive

RELAY_FROM = 48  # `workers.dispatch: auto` deals through relays from this many dispatchers (es_ray.bench.model)


class ReplicaDiverged(RunError):
    """A node's copy of θ (`workers.theta: node`) is not the driver's to the bit."""


@dataclass
class Grouping:
    """A node dealing's groups (`dispatch_groups`) and, when relayed, their relays
    (`relay_groups`), and the pool's membership count they were made for."""

    membership: int | None = None
    groups: dict = field(default_factory=dict)  # (node id, group) -> members
    relays: dict | None = None  # relay key -> its groups' keys


class NodeGroups:
    """The node dispatchers and relays of one WorkerPool (`pool`), which it reads for its members,
    their nodes and availability, and tells of members lost."""

    def __init__(self, pool):
        self.pool = pool
        self.dispatchers: dict[tuple, object] = {}  # (node id, group) -> its NodeDispatcher (per_node)
        self.relays: dict[tuple, object] = {}  # ("relay", node id, group) -> its Relay (relayed)
        self.node_members: dict[tuple, set[int]] = {}  # (node id, group) -> the members its dispatcher holds
        self.group_of: dict[int, tuple] = {}  # member -> its (node id, group) when last grouped: groups are stable
        # workers.theta: node: the dispatchers hold θ; `replica_state` (from the caller, `hold_theta`)
        # puts the driver's state for a new one, `held` has each dispatcher's last answer (a NodeHeld ref)
        self.replica_state: Callable[[], object] | None = None
        self.held: dict[tuple, object] = {}

    def dispatch(
        self, generation, search_ref, offspring, members, chunk_size, policy_state_ref, training, behaviour
    ) -> list[Score]:
        """The pool's `dispatch` through node dispatchers, one for each group of at most
        WORKERS_PER_DISPATCHER available members on a node (`dispatch_groups`): each group gets
        batches (dealing.batch_size) and answers with their scores; a group whose dispatcher dies
        (with its node) has its unscored offspring handed out again to the others."""
        members = list(members)
        depth = self.pool.pace.in_flight(chunk_size or 1)
        group = group_of(self.pool.group_size, lambda o: o.id)
        dealer = NodeDealer(deque(offspring), chunk_size, depth, ident=lambda o: o.id, group=group)
        self.pool.in_flight = depth
        grouping = Grouping()
        setting, per_relay = self.pool.config.workers.dispatch, self.pool.config.workers.dispatchers_per_relay

        def targets() -> dict:
            if grouping.membership != self.pool.membership:  # made once, and again only when a member comes or goes
                groups = self._node_groups(members)
                relays = grouping.relays
                if relays is None and (setting == "relayed" or (setting == "auto" and len(groups) >= RELAY_FROM)):
                    relays = relay_groups(groups, per_relay)
                    for key in [k for k in self.relays if k not in relays]:  # the last dealing's, unused now
                        ray.kill(self.relays.pop(key))
                elif relays is not None:  # a dispatcher keeps its relay for the whole dealing
                    relays = keep_relays(relays, groups)
                grouping.membership, grouping.groups, grouping.relays = self.pool.membership, groups, relays
            if grouping.relays is None:
                return grouping.groups
            return {r: [w for k in keys for w in grouping.groups[k]] for r, keys in grouping.relays.items()}

        def request(b):
            self.pool.requests += 1
            batch = NodeBatch(
                generation,
                search_ref,
                b.offspring,
                policy_state_ref,
                training,
                behaviour,
                b.chunk_size,
                b.more,
                in_flight=b.in_flight,
                group_size=self.pool.group_size,
            )
            if grouping.relays is None:
                _, joined, gone = self._regroup(b.group, b.members)
                return replace(batch, joined=joined, left=gone)
            groups = grouping.groups
            keys = grouping.relays[b.group]
            children = tuple(RelayChild(k, tuple(groups[k]), *self._regroup(k, groups[k])) for k in keys)
            if b.group not in self.relays:
                self._new_relay(b.group)
            return RelayBatch(batch, children, self.pool.deals)

        def report(key, r: NodeReport) -> None:
            self.pool.pace.saw(len(r.scores), r.play_s, r.round_trip_s)
            self.pool.worker_requests += r.requests
            for k in r.dead:  # a relay's dispatcher that died: its workers are in `lost`
                self._drop_dispatcher(k)
            for w, why in r.lost:
                for held in self.node_members.values():
                    held.discard(w)
                if self.pool.available[w]:
                    self.pool.lost(w)
                    self.pool.say(
                        f"{self.pool.names[w]} {why}; its offspring are handed out again, the worker restarts"
                    )

        def gone(key: tuple, why: str, restarted: bool) -> None:
            """The dispatcher or relay of `key` died or went silent: its unscored offspring are
            handed out again; a dispatcher's workers restart (its node may be gone with it)."""
            back = dealer.lose(key)
            if key in self.relays:  # its dispatchers' open calls answer no one now: they are made again
                ray.kill(self.relays.pop(key))
                for k in grouping.relays.pop(key, ()):
                    if k in self.dispatchers:
                        ray.kill(self.dispatchers[k])
                    # the relay's own node may be gone with it, and the workers of its
                    # dispatcher there: they restart (a live one is attached again)
                    self._drop_dispatcher(k, lose_members=k[0] == key[1])
                # its other groups go under another relay (keep_relays), never again
                # under one placed on a node that may be gone
                grouping.membership = None
                self.pool.say(
                    f"the relay on node {key[1][:12]} {why} in generation {generation}; "
                    f"its {len(back)} offspring are handed out again"
                )
                return
            if key in self.dispatchers:
                ray.kill(self.dispatchers[key])
            self._drop_dispatcher(key, lose_members=True)
            self.pool.say(
                f"the dispatcher of node {key[0][:12]} {why} in generation {generation}; "
                f"its {len(back)} offspring are handed out again, its workers restart"
            )

        dealing = BatchDealing(dealer, targets, request, report, gone)
        handle = lambda key: self.relays.get(key) or self.dispatchers.get(key)  # noqa: E731
        loop = DealingLoop(GroupTransport(handle), self.pool.config.workers.stall_s)
        try:
            loop.run(
                dealing,
                lambda: not loop.calls and not dealer.pending,
                self.pool._ping_answers,
                watched=lambda key: handle(key) is not None,
                generation=generation,
                where="the node dispatchers",
            )
        except RayTaskError as exc:
            raise run_failed(exc, self.pool.config.env.id) from None
        return in_order(offspring, dealing.scores)

    def _node_groups(self, members: Sequence[int]) -> dict[tuple, list[int]]:
        """The available `members` in node groups (`dispatch_groups`), each member kept in the
        group it had, so that one lost or back moves no other between its node's dispatchers."""
        available = [(w, self.pool.infos[w].node_id) for w in members if self.pool.available[w]]
        groups = dispatch_groups(available, self.group_of)
        self.group_of.update((w, key) for key, ws in groups.items() for w in ws)
        return groups

    def _regroup(self, key: tuple[str, int], group: Sequence[int]) -> tuple:
        """The dispatcher of group `key` (made if none), and the members that joined it and left
        it since it was last told: it holds `group` from now on."""
        dispatcher = self.dispatchers.get(key) or self._new_dispatcher(key)
        have = self.node_members[key]
        joined = tuple((w, self.pool.members[w]) for w in group if w not in have)
        gone = tuple(sorted(have - set(group)))
        self.node_members[key] = set(group)
        return dispatcher, joined, gone

    def _drop_dispatcher(self, key: tuple, lose_members: bool = False) -> None:
        """Forget the dispatcher of `key` (it died); with `lose_members`, its workers restart."""
        self.dispatchers.pop(key, None)
        self.held.pop(key, None)
        for w in sorted(self.node_members.pop(key, set())):
            if lose_members and self.pool.available[w]:
                self.pool.lost(w)

    def _new_relay(self, key: tuple):
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        on_node = NodeAffinitySchedulingStrategy(key[1], soft=False)  # its first dispatcher's node
        self.relays[key] = RelayActor.options(scheduling_strategy=on_node).remote(self.pool.config.workers.stall_s)
        return self.relays[key]

    def _new_dispatcher(self, key: tuple[str, int], dealing: bool = True):
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        # hard affinity: with soft, Ray places it elsewhere whenever the node has no CPU free (measured)
        on_node = NodeAffinitySchedulingStrategy(key[0], soft=False)
        workers = self.pool.config.workers
        dispatcher = NodeDispatcherActor.options(scheduling_strategy=on_node).remote(workers.timeout_s, workers.stall_s)
        self.dispatchers[key] = dispatcher
        self.node_members[key] = set()
        if self.pool.theta == "node":  # before its first batch: an actor runs one caller's calls in order
            state, search = self.replica_state()
            self.held[key] = dispatcher.hold.remote(self.pool.config, state, [search], self.pool.refs)
            if dealing:  # a relay's batch would not wait for the driver's `hold`: it is done first
                with contextlib.suppress(RayActorError, ActorUnschedulableError):
                    self._held(key)  # one that died meanwhile fails its first batch: the loop deals it again
        return dispatcher

    # ------------------------------------------------ workers.theta: node (the dispatchers hold θ)
    def hold_theta(self, replica_state: Callable[[], object]) -> None:
        """θ lives on the nodes: `replica_state()` gives the refs of the driver's ReplicaState
        (less θ) and of its search state at its current generation, for each dispatcher made
        from now on."""
        self.replica_state = replica_state

    def advance_theta(self, plan) -> None:
        """Every dispatcher applies the driver's StepPlan (put once), while the driver applies it
        too; `sync_theta` collects their answers."""
        plan_ref = ray.put(plan)
        self.held.clear()  # with the answers to the last holds, the refs of θ_g: the store frees it during the step
        for key, dispatcher in self.dispatchers.items():
            self.held[key] = dispatcher.advance.remote(plan_ref)

    def sync_theta(self, generation: int, checksum: int, members: Sequence[int]) -> None:
        """Before a generation's dealing: a dispatcher for every node group of `members`, each at
        θ_generation with the driver's `checksum`; else ReplicaDiverged. A dispatcher that died
        meanwhile goes (with its node, its workers are brought back elsewhere)."""
        if not self.pool.infos:
            return
        for key in self._node_groups(members):
            if key not in self.dispatchers:
                self._new_dispatcher(key, dealing=False)  # their holds are awaited together below
        for key in list(self.held):
            try:
                held = self._held(key)
            except (RayActorError, ActorUnschedulableError):
                self.held.pop(key)
                self.dispatchers.pop(key, None)
                for w in sorted(self.node_members.pop(key, set())):
                    if self.pool.available[w]:
                        self.pool.lost(w)
                continue
            if held.generation != generation or held.checksum != checksum:
                raise ReplicaDiverged(
                    f"the dispatcher of node {key[0][:12]} holds θ_{held.generation} with checksum "
                    f"{held.checksum:#x}, the driver θ_{generation} with {checksum:#x}: the node computes "
                    "the update differently: give every node the same numeric settings (cluster/README.md, "
                    "'The same numbers on every node') or set workers.theta: driver"
                )

    def _held(self, key: tuple):
        """Dispatcher `key`'s answer to its last `hold` or `advance` (a NodeHeld), waited for as
        long as it answers heartbeats (making a large θ takes a while); one silent for
        workers.stall_s is killed, and raises as a dead one does."""
        ref, dispatcher = self.held[key], self.dispatchers[key]
        if wait_alive(ref, dispatcher.heartbeat.remote, self.pool.config.workers.stall_s) is not None:
            ray.kill(dispatcher)
            self.pool.say(f"the dispatcher of node {key[0][:12]} answered no heartbeat for workers.stall_s; made anew")
            raise RayActorError()
        return ray.get(ref)

    def theta_ref(self, w: int):
        """The ref of θ_t as held on member `w`'s node (another node's if none holds it there):
        for the evaluation worker, with `workers.theta: node`, after `sync_theta`."""
        node = self.pool.infos[w].node_id if self.pool.infos else None
        keys = sorted(self.held, key=lambda k: k[0] != node)
        if not keys:
            raise RuntimeError("no node dispatcher holds θ: sync_theta first")
        return ray.get(self.held[keys[0]]).search[0]

    def end(self) -> None:
        """Every dispatcher and relay ends (the run ends, or keeps only its workers)."""
        for d in [*self.dispatchers.values(), *self.relays.values()]:
            ray.kill(d)
        self.dispatchers, self.node_members, self.held, self.relays = {}, {}, {}, {}
