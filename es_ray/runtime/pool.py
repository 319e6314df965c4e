"""A pool of Ray workers and what it takes to keep them busy, for training and evaluation alike.

Each member is an `es_ray.runtime.worker.Worker` (one environment, one network, the noise table). The
pool starts them in the background (`start`, which a caller can poll to say what it waits for),
hands out chunks of offspring to whichever member is free first (`dispatch`, driving the one
dealing loop of es_ray.runtime.dealing_loop with the dealer of es_ray.runtime.dealing: episode
lengths vary 100×, so a static split would wait on the slowest; by default the chunks shrink
towards the end of a generation, and a member holds a second chunk only where a round trip costs
more than a twentieth of a chunk's play), or through node dispatchers (es_ray.runtime.node_groups);
hands out again a chunk whose member died, went silent (workers.stall_s) or ran past
`workers.timeout_s`, and lets a member that Ray restarted rejoin once it answers a ping. Scores
come back in offspring order, whatever the arrival order.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import ray
from ray.exceptions import ObjectLostError, RayActorError, RayTaskError

from es_ray.config import Config
from es_ray.errors import RunError
from es_ray.play.kinds import kind_of
from es_ray.play.numerics import mismatch_line
from es_ray.play.protocol import (
    Offspring,
    Score,
    Task,
    WorkerInfo,
)
from es_ray.runtime import resources
from es_ray.runtime.dealing import Dealer, Pace, group_of
from es_ray.runtime.dealing_loop import ChunkDealing, DealingLoop, in_order, run_failed
from es_ray.runtime.node_groups import NodeGroups
from es_ray.runtime.transport import WorkerTransport, wait_alive
from es_ray.runtime.worker import NotAttached, Worker

PER_NODE_FROM = 32  # `workers.dispatch: auto` deals through node dispatchers from this many members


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
        self.deals = 0  # calls of `dispatch`, so that a relay tells one dealing from the next
        self.requests = self.worker_requests = 0  # Ray calls the driver / anyone made to play offspring
        self.pace = Pace()  # what an offspring plays and a round trip costs, for how many chunks a member holds
        self.in_flight = 1  # chunks a member held at once in the last dealing
        self.theta = theta  # workers.theta: node: the node dispatchers hold θ (es_ray.runtime.node_groups)
        self.nodes = NodeGroups(self)  # its node dispatchers and relays, for per_node and relayed dealing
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
            return self.nodes.dispatch(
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

    # ------------------------------------------------ workers.theta: node (es_ray.runtime.node_groups)
    def hold_theta(self, replica_state: Callable[[], object]) -> None:
        self.nodes.hold_theta(replica_state)

    def advance_theta(self, plan) -> None:
        self.nodes.advance_theta(plan)

    def sync_theta(self, generation: int, checksum: int, members: Sequence[int]) -> None:
        self.nodes.sync_theta(generation, checksum, members)

    def theta_ref(self, w: int):
        return self.nodes.theta_ref(w)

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
        workers = self.config.workers
        late = wait_alive(ref, self.members[w].heartbeat.remote, workers.stall_s, workers.timeout_s)
        if late is not None:
            self.restart(w)
            why = "exceeded workers.timeout_s" if late == "timeout" else "answered no heartbeat (workers.stall_s)"
            self.say(f"{self.names[w]} {why}; restarted, its result is dropped")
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
        self.nodes.end()

    def release(self) -> list:
        """End the run keeping the members for another (es_ray.runtime.kept): (cpus, Worker)
        of each that is up and idle; one that is restarting or was lost ends."""
        self.nodes.end()
        kept = []
        for w, (member, cpus) in enumerate(zip(self.members, self.cpus, strict=True)):
            if self.available[w] and not self.starting:
                kept.append((cpus, member))
            else:
                ray.kill(member)
        return kept
