"""A pool of Ray workers and what it takes to keep them busy, for training and evaluation alike.

Each member is an `es_ray.runtime.worker.Worker` (one environment, one network, the noise table). The
pool starts them in the background (`start`, which a caller can poll to say what it waits for),
hands out chunks of offspring to whichever member is free first (`dispatch`, driving the one
dealer of es_ray.runtime.dealing: episode lengths vary 100×, so a static split would wait on the
slowest; by default the chunks shrink towards the end of a generation, and a member holds a
second chunk only where a round trip costs more than a twentieth of a chunk's play), hands out
again a chunk whose member died or ran past `workers.timeout_s`,
and lets a member that Ray restarted rejoin once it answers a ping. Scores come back in
offspring order, whatever the arrival order.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import ray
from ray.exceptions import ActorUnschedulableError, GetTimeoutError, ObjectLostError, RayActorError, RayTaskError

from es_ray.config import Config
from es_ray.errors import RunError
from es_ray.play.kinds import kind_of
from es_ray.play.numerics import mismatch_line
from es_ray.play.protocol import (
    EpisodeError,
    NodeBatch,
    NodeReport,
    Offspring,
    RelayBatch,
    RelayChild,
    Score,
    Task,
    WorkerInfo,
)
from es_ray.runtime import resources
from es_ray.runtime.dealing import Dealer, NodeDealer, Pace, dispatch_groups, group_of, keep_relays, relay_groups
from es_ray.runtime.dealing_loop import BatchDealing, ChunkDealing, DealingLoop, in_order
from es_ray.runtime.liveness import TICK_S, Liveness
from es_ray.runtime.liveness import now as clock
from es_ray.runtime.node_dispatch import NodeDispatcherActor, RelayActor
from es_ray.runtime.transport import GroupTransport, WorkerTransport
from es_ray.runtime.worker import NotAttached, Worker

PER_NODE_FROM = 32  # `workers.dispatch: auto` deals through node dispatchers from this many members
RELAY_FROM = 48  # and through relays from this many node dispatchers (es_ray.bench.model's predictions)


def dispatch_mode(setting: str, members: int, theta: str = "driver") -> str:
    """Who deals a generation (`workers.dispatch`): "direct", the driver itself, one request a
    chunk; or "per_node", a dispatcher on each node (es_ray.runtime.node_dispatch), the driver
    sending it batches, or "relayed", those batches going to relays that each deal to
    `workers.dispatchers_per_relay` dispatchers. "auto" is per_node from PER_NODE_FROM members
    (es_ray.bench.scale), and always with `workers.theta: node` (`theta`), whose θ_t the
    dispatchers hold; it goes through relays from RELAY_FROM dispatchers (`_dispatch_by_node`)."""
    if setting == "auto":
        return "per_node" if members >= PER_NODE_FROM or theta == "node" else "direct"
    return setting


class ReplicaDiverged(RunError):
    """A node's copy of θ (`workers.theta: node`) is not the driver's to the bit."""


class NumericsDiffer(RunError):
    """Workers on different nodes compute different numbers (es_ray.play.numerics), and the run
    requires them to agree (`workers.require_identical_numerics`)."""


NUMERICS_FIX = (
    "give every node the same numeric settings (cluster/README.md, 'The same numbers on every node') "
    "or set workers.require_identical_numerics: false"
)


def numerics_line(infos: Sequence[WorkerInfo], names: Sequence[str]) -> str | None:
    """One line naming the nodes whose workers' numeric fingerprints differ, or None."""
    return mismatch_line([(i.node_id, name, i.numerics) for i, name in zip(infos, names, strict=True)])


class RunFailed(RunError):
    """The job cannot go on (an environment kept raising); the message says why."""


def run_failed(exc: RayTaskError, env_id: str) -> RunFailed:
    cause = exc.as_instanceof_cause() if hasattr(exc, "as_instanceof_cause") else exc
    if isinstance(cause, EpisodeError):
        return RunFailed(str(cause.args[0]) if cause.args else str(cause))
    return RunFailed(f"env {env_id}: worker raised {type(cause).__name__}: {cause}")


@dataclass(frozen=True)
class Members:
    """Who a pool holds: the CPUs each member reserves and its name in the pool's lines. A job
    checks them against the cluster (`check`) in the calling process before any actor starts,
    so that asking a Ray started here for more CPUs than it has is an input error (exit 2)."""

    cpus: tuple[float, ...]
    names: tuple[str, ...]
    what: str  # the members in words, for the CPU check's line

    @staticmethod
    def training(config: Config, num_workers: int) -> Members:
        """`num_workers` training workers and, with eval.episodes, one evaluation worker last."""
        ev = config.eval.episodes > 0
        cpus = (1.0,) * num_workers + ((config.eval.num_cpus,) if ev else ())
        names = tuple(f"worker {i}" for i in range(num_workers)) + (("evaluation worker",) if ev else ())
        _, what = resources.training_cpus(config, num_workers)
        return Members(cpus, names, what)

    @staticmethod
    def evaluation(num_workers: int) -> Members:
        names = tuple(f"evaluation worker {i}" for i in range(num_workers))
        return Members((1.0,) * num_workers, names, f"{num_workers} evaluation workers")

    @property
    def needed(self) -> float:
        return float(sum(self.cpus))

    def check(self, joined: bool, fixes: str, **options) -> None:
        """resources.check_cpus for these members; `options` as there: `echo`, `key`,
        `kept_cpus` (what workers kept from another run reserve, es_ray.runtime.kept: this job
        reuses or ends them, so they count as free) and `have` (the CPUs of a Ray not started
        yet, resources.local_cpus, instead of the running one's)."""
        resources.check_cpus(self.needed, self.what, joined, fixes, **options)

    def pending_line(self, pending: int) -> str:
        return resources.pending_line(pending, len(self.cpus), self.needed)


SPARE_PING_S = 10.0  # how long a kept worker has to answer before it is replaced


def answering(spare) -> list:
    """The (cpus, Worker) pairs of kept workers that answer a ping within SPARE_PING_S; the
    others (dead, or restarting after their process died while idle: a call to a restarting
    actor fails at once) end, and new workers take their place."""
    pings = {w.info.remote(): (cpus, w) for cpus, w in spare}
    ready, _ = ray.wait(list(pings), num_returns=len(pings), timeout=SPARE_PING_S) if pings else ([], [])
    up = []
    for ref, (cpus, worker) in pings.items():
        try:
            if ref in ready:
                ray.get(ref)
                up.append((cpus, worker))
                continue
        except RayActorError:  # ActorUnavailableError (restarting) included
            pass
        ray.kill(worker)
    return up


@dataclass
class Grouping:
    """A node dealing's groups (`dispatch_groups`) and, when relayed, their relays
    (`relay_groups`), and the pool's membership count they were made for."""

    membership: int | None = None
    groups: dict = field(default_factory=dict)  # (node id, group) -> members
    relays: dict | None = None  # relay key -> its groups' keys


class WorkerPool:
    def __init__(
        self,
        config: Config,
        refs: list | None,
        members: Members,
        say: Callable[[str], None],
        spare: list | None = None,
        theta: str = "driver",
    ):
        """One Worker actor per member, called by its name in the lines the pool passes to
        `say`; `refs` = [noise table or None], or None to `attach` them later (the actors start
        meanwhile). `spare`: (cpus, Worker) pairs kept from another run (es_ray.runtime.kept):
        a member takes one that reserves its CPUs and resets it to this run; those left over end.
        `theta`: where the search state comes from, "driver" (in each task) or "node" (the node
        dispatchers hold it: a training pool with `workers.theta: node`, `hold_theta`)."""
        self.config, self.names, self.say = config, list(members.names), say
        self.cpus = members.cpus
        spare, taken = answering(spare or ()), []
        for c in members.cpus:  # a kept worker for each member that reserves its CPUs, else None
            k = next((k for k, (cpus, _) in enumerate(spare) if cpus == c), None)
            taken.append(None if k is None else spare.pop(k)[1])
        for _, worker in spare:  # first, so that the new members can have their CPUs
            ray.kill(worker)
        self.members = []
        for i, (c, worker) in enumerate(zip(members.cpus, taken, strict=True)):
            if worker is None:
                worker = Worker.options(num_cpus=c).remote(config, i)
            else:
                worker.reset.remote(config, i)  # before `attach`: an actor runs one caller's calls in order
            self.members.append(worker)
        # A member whose process died is out until Ray has restarted it and it answers a ping:
        # calls to a restarting actor would queue, and on a lost node wait for a free CPU.
        self.available = [True] * len(self.members)
        self.membership = 0  # counts changes of `available`: the node groups are made again after one
        # offspring dealt in whole groups of this many: a run kind whose lockstep batches must not be split
        self.group_size = config.workers.lockstep if kind_of(config).whole_lockstep_groups else 1
        self.pings: dict = {}  # ping ref -> member index
        self.refs, self.starting, self.infos = None, [], []
        self.dispatchers: dict[tuple, object] = {}  # (node id, group) -> its NodeDispatcher (per_node)
        self.relays: dict[tuple, object] = {}  # ("relay", node id, group) -> its Relay (relayed)
        self.deals = 0  # calls of `dispatch`, so that a relay tells one dealing from the next
        self.node_members: dict[tuple, set[int]] = {}  # (node id, group) -> the members its dispatcher holds
        self.group_of: dict[int, tuple] = {}  # member -> its (node id, group) when last grouped: groups are stable
        self.requests = self.worker_requests = 0  # Ray calls the driver / anyone made to play offspring
        self.pace = Pace()  # what an offspring plays and a round trip costs, for how many chunks a member holds
        self.in_flight = 1  # chunks a member held at once in the last dealing
        # workers.theta: node: the dispatchers hold θ; `replica_state` (from the caller, `hold_theta`)
        # puts the driver's for a new one, `held` has each dispatcher's last answer (a NodeHeld ref)
        self.theta = theta
        self.replica_state: Callable[[], object] | None = None
        self.held: dict[tuple, object] = {}
        if refs is not None:
            self.attach(refs)

    def attach(self, refs: list) -> None:
        """Hand every member the shared arrays (`refs` = [noise table or None])."""
        self.refs = refs
        self.starting = [m.attach.remote(refs, self.config, i) for i, m in enumerate(self.members)]

    def start(self, timeout: float | None) -> int:
        """Wait up to `timeout` s for the members to start; return how many are still pending
        (at 0, `infos` holds each member's WorkerInfo)."""
        if self.starting:
            _, pending = ray.wait(self.starting, num_returns=len(self.starting), timeout=timeout)
            if pending:
                return len(pending)
            self.infos, self.starting = ray.get(self.starting), []
            self.check_numerics()
        return 0

    def check_numerics(self) -> None:
        """Every member's numeric fingerprint the same: else NumericsDiffer, or (with
        `workers.require_identical_numerics: false`) a warning line, and the run goes on."""
        line = numerics_line(self.infos, self.names)
        if line is None:
            return
        if self.config.workers.require_identical_numerics:
            raise NumericsDiffer(f"{line}; θ would depend on which node plays which offspring: {NUMERICS_FIX}")
        self.say(f"warning: {line}; θ now depends on which node plays which offspring")

    def dispatch(
        self,
        generation: int,
        search_ref,
        offspring: list[Offspring],
        members: Sequence[int],
        chunk_size: int | None,
        policy_state_ref=None,
        training: bool = True,
        behaviour: str | None = None,
    ) -> list[Score]:
        """Score `offspring` on `members` in chunks (`chunk_sizes`); see the module docstring.
        The tasks carry `policy_state_ref` (the policy state of this generation), `training` and
        `behaviour`. Dealt by the driver itself, or through node dispatchers (`dispatch_mode`)."""
        self.deals += 1
        if self.infos and dispatch_mode(self.config.workers.dispatch, len(members), self.theta) != "direct":
            return self._dispatch_by_node(
                generation, search_ref, offspring, members, chunk_size, policy_state_ref, training, behaviour
            )
        group = group_of(self.group_size, lambda o: o.id)
        dealer = Dealer((w for w in members if self.available[w]), self.pace.in_flight(chunk_size or 1), group)
        dealer.add(offspring, chunk_size)
        self.in_flight = dealer.in_flight

        def task(chunk) -> Task:
            return Task(generation, search_ref, chunk, policy_state_ref, training, behaviour)

        def lost(w: int, why: str, restarted: bool) -> None:
            if restarted:  # restarted by the loop (silent, or past workers.timeout_s)
                self.lost(w)
                self.say(f"{self.names[w]} {why} in generation {generation}; restarted, its offspring dealt again")
            elif self.available[w]:
                self.lost(w)
                self.say(f"{self.names[w]} {why}; its offspring are handed out again, the worker restarts")

        dealing = ChunkDealing(
            dealer, task, lost, saw=self.pace.saw, joining=lambda: [w for w in members if self.available[w]]
        )
        workers = self.config.workers
        loop = DealingLoop(WorkerTransport(self.members, lambda: generation), workers.stall_s, workers.timeout_s)
        try:
            loop.run(dealing, lambda: not loop.calls and dealer.idle(), self._ping_answers, generation=generation)
        except RayTaskError as exc:
            raise run_failed(exc, self.config.env.id) from None
        scores, _, requests = dealing.take_scores()
        self.requests += requests
        self.worker_requests += requests
        return in_order(offspring, {s.id: s for s in scores})

    def _ping_answers(self) -> dict:
        """The pings of restarting members, each with what to do with its answer (the loop's `extra`)."""
        return {ref: self._answer_ping for ref in self.pings}

    def _dispatch_by_node(
        self, generation, search_ref, offspring, members, chunk_size, policy_state_ref, training, behaviour
    ) -> list[Score]:
        """`dispatch` through node dispatchers, one for each group of at most
        WORKERS_PER_DISPATCHER available members on a node (`dispatch_groups`): each group gets
        batches (dealing.batch_size) and answers with their scores; a group whose dispatcher dies
        (with its node) has its unscored offspring handed out again to the others."""
        members = list(members)
        depth = self.pace.in_flight(chunk_size or 1)
        group = group_of(self.group_size, lambda o: o.id)
        dealer = NodeDealer(deque(offspring), chunk_size, depth, ident=lambda o: o.id, group=group)
        self.in_flight = depth
        grouping = Grouping()
        setting, per_relay = self.config.workers.dispatch, self.config.workers.dispatchers_per_relay

        def targets() -> dict:
            if grouping.membership != self.membership:  # made once, and again only when a member comes or goes
                groups = self._node_groups(members)
                relays = grouping.relays
                if relays is None and (setting == "relayed" or (setting == "auto" and len(groups) >= RELAY_FROM)):
                    relays = relay_groups(groups, per_relay)
                    for key in [k for k in self.relays if k not in relays]:  # the last dealing's, unused now
                        ray.kill(self.relays.pop(key))
                elif relays is not None:  # a dispatcher keeps its relay for the whole dealing
                    relays = keep_relays(relays, groups)
                grouping.membership, grouping.groups, grouping.relays = self.membership, groups, relays
            if grouping.relays is None:
                return grouping.groups
            return {r: [w for k in keys for w in grouping.groups[k]] for r, keys in grouping.relays.items()}

        def request(b):
            self.requests += 1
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
                group_size=self.group_size,
            )
            if grouping.relays is None:
                _, joined, gone = self._regroup(b.group, b.members)
                return replace(batch, joined=joined, left=gone)
            groups = grouping.groups
            keys = grouping.relays[b.group]
            children = tuple(RelayChild(k, tuple(groups[k]), *self._regroup(k, groups[k])) for k in keys)
            if b.group not in self.relays:
                self._new_relay(b.group)
            return RelayBatch(batch, children, self.deals)

        def report(key, r: NodeReport) -> None:
            self.pace.saw(len(r.scores), r.play_s, r.round_trip_s)
            self.worker_requests += r.requests
            for k in r.dead:  # a relay's dispatcher that died: its workers are in `lost`
                self._drop_dispatcher(k)
            for w, why in r.lost:
                for held in self.node_members.values():
                    held.discard(w)
                if self.available[w]:
                    self.lost(w)
                    self.say(f"{self.names[w]} {why}; its offspring are handed out again, the worker restarts")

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
                self.say(
                    f"the relay on node {key[1][:12]} {why} in generation {generation}; "
                    f"its {len(back)} offspring are handed out again"
                )
                return
            if key in self.dispatchers:
                ray.kill(self.dispatchers[key])
            self._drop_dispatcher(key, lose_members=True)
            self.say(
                f"the dispatcher of node {key[0][:12]} {why} in generation {generation}; "
                f"its {len(back)} offspring are handed out again, its workers restart"
            )

        dealing = BatchDealing(dealer, targets, request, report, gone)
        handle = lambda key: self.relays.get(key) or self.dispatchers.get(key)  # noqa: E731
        loop = DealingLoop(GroupTransport(handle), self.config.workers.stall_s)
        try:
            loop.run(
                dealing,
                lambda: not loop.calls and not dealer.pending,
                self._ping_answers,
                generation=generation,
                where="the node dispatchers",
            )
        except RayTaskError as exc:
            raise run_failed(exc, self.config.env.id) from None
        return in_order(offspring, dealing.scores)

    def _node_groups(self, members: Sequence[int]) -> dict[tuple, list[int]]:
        """The available `members` in node groups (`dispatch_groups`), each member kept in the
        group it had, so that one lost or back moves no other between its node's dispatchers."""
        available = [(w, self.infos[w].node_id) for w in members if self.available[w]]
        groups = dispatch_groups(available, self.group_of)
        self.group_of.update((w, key) for key, ws in groups.items() for w in ws)
        return groups

    def _regroup(self, key: tuple[str, int], group: Sequence[int]) -> tuple:
        """The dispatcher of group `key` (made if none), and the members that joined it and left
        it since it was last told: it holds `group` from now on."""
        dispatcher = self.dispatchers.get(key) or self._new_dispatcher(key)
        have = self.node_members[key]
        joined = tuple((w, self.members[w]) for w in group if w not in have)
        gone = tuple(sorted(have - set(group)))
        self.node_members[key] = set(group)
        return dispatcher, joined, gone

    def _drop_dispatcher(self, key: tuple, lose_members: bool = False) -> None:
        """Forget the dispatcher of `key` (it died); with `lose_members`, its workers restart."""
        self.dispatchers.pop(key, None)
        self.held.pop(key, None)
        for w in sorted(self.node_members.pop(key, set())):
            if lose_members and self.available[w]:
                self.lost(w)

    def _new_relay(self, key: tuple):
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        on_node = NodeAffinitySchedulingStrategy(key[1], soft=False)  # its first dispatcher's node
        self.relays[key] = RelayActor.options(scheduling_strategy=on_node).remote(self.config.workers.stall_s)
        return self.relays[key]

    def _new_dispatcher(self, key: tuple[str, int]):
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        # hard affinity: with soft, Ray places it elsewhere whenever the node has no CPU free (measured)
        on_node = NodeAffinitySchedulingStrategy(key[0], soft=False)
        workers = self.config.workers
        dispatcher = NodeDispatcherActor.options(scheduling_strategy=on_node).remote(workers.timeout_s, workers.stall_s)
        self.dispatchers[key] = dispatcher
        self.node_members[key] = set()
        if self.theta == "node":  # before its first batch: an actor runs one caller's calls in order
            self.held[key] = dispatcher.hold.remote(self.config, self.replica_state(), self.refs)
        return dispatcher

    # ------------------------------------------------ workers.theta: node (the dispatchers hold θ)
    def hold_theta(self, replica_state: Callable[[], object]) -> None:
        """θ lives on the nodes: `replica_state()` gives the ref of the driver's ReplicaState at
        its current generation, for each dispatcher made from now on."""
        self.replica_state = replica_state

    def advance_theta(self, plan) -> None:
        """Every dispatcher applies the driver's StepPlan (put once), while the driver applies it
        too; `sync_theta` collects their answers."""
        plan_ref = ray.put(plan)
        for key, dispatcher in self.dispatchers.items():
            self.held[key] = dispatcher.advance.remote(plan_ref)

    def sync_theta(self, generation: int, checksum: int, members: Sequence[int]) -> None:
        """Before a generation's dealing: a dispatcher for every node group of `members`, each at
        θ_generation with the driver's `checksum`; else ReplicaDiverged. A dispatcher that died
        meanwhile goes (with its node, its workers are brought back elsewhere)."""
        if not self.infos:
            return
        for key in self._node_groups(members):
            if key not in self.dispatchers:
                self._new_dispatcher(key)
        for key in list(self.held):
            try:
                held = ray.get(self.held[key], timeout=self.config.workers.stall_s)
            except (RayActorError, ActorUnschedulableError, GetTimeoutError) as exc:
                if isinstance(exc, GetTimeoutError):  # alive but silent (stopped): it goes as a dead one would
                    ray.kill(self.dispatchers[key])
                    self.say(f"the dispatcher of node {key[0][:12]} did not answer for workers.stall_s; restarted")
                self.held.pop(key)
                self.dispatchers.pop(key, None)
                for w in sorted(self.node_members.pop(key, set())):
                    if self.available[w]:
                        self.lost(w)
                continue
            if held.generation != generation or held.checksum != checksum:
                raise ReplicaDiverged(
                    f"the dispatcher of node {key[0][:12]} holds θ_{held.generation} with checksum "
                    f"{held.checksum:#x}, the driver θ_{generation} with {checksum:#x}: the node computes "
                    "the update differently: give every node the same numeric settings (cluster/README.md, "
                    "'The same numbers on every node') or set workers.theta: driver"
                )

    def theta_ref(self, w: int):
        """The ref of θ_t as held on member `w`'s node (another node's if none holds it there):
        for the evaluation worker, with `workers.theta: node`, after `sync_theta`."""
        node = self.infos[w].node_id if self.infos else None
        keys = sorted(self.held, key=lambda k: k[0] != node)
        if not keys:
            raise RuntimeError("no node dispatcher holds θ: sync_theta first")
        return ray.get(self.held[keys[0]]).search[0]

    def take_requests(self) -> tuple[int, int]:
        """(the driver's requests, every request to a worker) since the last call."""
        counts, self.requests, self.worker_requests = (self.requests, self.worker_requests), 0, 0
        return counts

    def submit(self, w: int, task: Task):
        """One task for member `w` alone (the evaluation worker's θ_t); None when `w` is not
        back yet from a restart. Collect it with `result`."""
        if not self.available[w]:
            self.say(f"{self.names[w]} not back yet; generation {task.generation} goes without it")
            return None
        return self.members[w].evaluate.remote(task)

    def result(self, ref, w: int):
        """The TaskResult of a `submit`, or None (said why) when member `w` died, was restarted
        or ran past workers.timeout_s, which restarts it."""
        if ref is None:
            return None
        timeout, live, t0 = self.config.workers.timeout_s, Liveness(self.config.workers.stall_s), clock()
        while ref not in (ready := ray.wait([ref, *live.beats], num_returns=1, timeout=TICK_S)[0]):
            for beat in ready:
                live.heard(beat, clock(), ray.get)
            now = clock()
            if timeout and now - t0 > timeout:
                self.restart(w)
                self.say(f"{self.names[w]} exceeded workers.timeout_s; restarted, its result is dropped")
                return None
            if live.watch({w}, now, lambda w: self.members[w].heartbeat.remote()):
                self.restart(w)
                self.say(f"{self.names[w]} answered no heartbeat (workers.stall_s); restarted, its result is dropped")
                return None
        try:
            return ray.get(ref)
        except RayActorError:
            self.lost(w)
            self.say(f"{self.names[w]} died; its result is dropped")
        except ObjectLostError:  # θ_t held by a node (workers.theta: node) that was lost meanwhile
            self.say(f"{self.names[w]}'s θ_t was lost with its node; its result is dropped")
        except RayTaskError as exc:
            if not isinstance(exc.as_instanceof_cause(), NotAttached):
                raise run_failed(exc, self.config.env.id) from None
            self.lost(w)
            self.say(f"{self.names[w]} was restarted by Ray; its result is dropped")
        return None

    def restart(self, w: int) -> None:
        ray.kill(self.members[w], no_restart=False)
        self.lost(w)

    def lost(self, w: int) -> None:
        self.available[w] = False
        self.membership += 1
        self.pings[self.members[w].attach.remote(self.refs, self.config, w)] = w  # answers once restarted and attached

    def _answer_ping(self, ref) -> None:
        w = self.pings.pop(ref)
        try:
            info = ray.get(ref)
        except RayActorError:
            # died again while restarting: ask again
            self.pings[self.members[w].attach.remote(self.refs, self.config, w)] = w
            return
        if self.infos:
            self.infos[w] = info
            line = numerics_line(self.infos, self.names)
            if line is not None and self.config.workers.require_identical_numerics:
                self.say(f"{self.names[w]} rejoined where {line}: it stays out of the run ({NUMERICS_FIX})")
                return
            if line is not None:
                self.say(f"warning: {self.names[w]} rejoined where {line}; θ now depends on placement")
        self.available[w] = True
        self.membership += 1
        self.say(f"{self.names[w]} rejoined (pid {info.pid}, node {info.node_id[:12]})")

    def collect_pings(self, timeout: float) -> None:
        if self.pings:
            ready, _ = ray.wait(list(self.pings), num_returns=len(self.pings), timeout=timeout)
            for ref in ready:
                self._answer_ping(ref)

    def kill(self) -> None:
        for m in self.members:
            ray.kill(m)
        self._end_dispatchers()

    def _end_dispatchers(self) -> None:
        for d in [*self.dispatchers.values(), *self.relays.values()]:
            ray.kill(d)
        self.dispatchers, self.node_members, self.held, self.relays = {}, {}, {}, {}

    def release(self) -> list:
        """End the run keeping the members for another (es_ray.runtime.kept): (cpus, Worker)
        of each that is up and idle; one that is restarting or was lost ends."""
        self._end_dispatchers()
        kept = []
        for w, (member, cpus) in enumerate(zip(self.members, self.cpus, strict=True)):
            if self.available[w] and not self.starting:
                kept.append((cpus, member))
            else:
                ray.kill(member)
        return kept
