"""A pool of Ray workers and what it takes to keep them busy, for training and evaluation alike.

Each member is an `es_ray.runtime.worker.Worker` (one environment, one network, the noise table). The
pool starts them in the background (`start`, which a caller can poll to say what it waits for),
hands out chunks of offspring to whichever member is free (`dispatch`: episode lengths vary
100×, so a static split would wait on the slowest; by default the chunks shrink towards the end
of a generation), hands out again a chunk whose member died or ran past `workers.timeout_s`,
and lets a member that Ray restarted rejoin once it answers a ping. Scores come back in
offspring order, whatever the arrival order.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import ray
from ray.exceptions import GetTimeoutError, RayActorError, RayTaskError

from es_ray.config import Config
from es_ray.errors import RunError
from es_ray.play.numerics import mismatch_line
from es_ray.play.protocol import EpisodeError, Offspring, Score, Task, WorkerInfo
from es_ray.runtime import resources
from es_ray.runtime.worker import NotAttached, Worker

IN_FLIGHT_PER_WORKER = 2  # a second queued chunk hides the round trip between chunks


def chunk_sizes(n: int, members: int, chunk_size: int | None) -> list[int]:
    """How `n` offspring are cut into requests, in the order they are handed out: `chunk_size`
    each, or (None) in decreasing sizes after the "factoring" schedule (Hummel, Schonberg and
    Flynn 1992): `members` chunks at a time, each ⌈remaining / (4 · members)⌉. Large chunks
    while much is left cost few requests (each one costs the driver about 2 ms of CPU); single
    offspring at the end let the members finish nearly together. The divisor is 4, not the
    paper's 2, because each member holds two chunks at once."""
    if chunk_size is not None:
        return [min(chunk_size, n - i) for i in range(0, n, chunk_size)]
    sizes, left = [], n
    while left:
        size = -(-left // (4 * members))
        for _ in range(members):
            take = min(size, left)
            if take:
                sizes.append(take)
                left -= take
    return sizes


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


class WorkerPool:
    def __init__(
        self,
        config: Config,
        refs: list | None,
        members: Members,
        say: Callable[[str], None],
        spare: list | None = None,
    ):
        """One Worker actor per member, called by its name in the lines the pool passes to
        `say`; `refs` = [noise table or None], or None to `attach` them later (the actors start
        meanwhile). `spare`: (cpus, Worker) pairs kept from another run (es_ray.runtime.kept):
        a member takes one that reserves its CPUs and resets it to this run; those left over end."""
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
        self.pings: dict = {}  # ping ref -> member index
        self.refs, self.starting, self.infos = None, [], []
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
        `behaviour`."""
        timeout = self.config.workers.timeout_s
        chunks, start = deque(), 0
        for size in chunk_sizes(len(offspring), len(members), chunk_size):
            chunks.append(tuple(offspring[start : start + size]))
            start += size
        inflight: dict = {}  # ref -> (member, chunk, submit time)
        load = dict.fromkeys(members, 0)
        results: dict[int, Score] = {}

        def fill() -> None:
            # Breadth first: every free member gets a chunk before any gets its second, so that
            # as few chunks as members (lockstep's) still go one to each.
            for depth in range(IN_FLIGHT_PER_WORKER):
                for w in members:
                    if not (chunks and self.available[w] and load[w] <= depth):
                        continue
                    chunk = chunks.popleft()
                    task = Task(generation, search_ref, chunk, policy_state_ref, training, behaviour)
                    inflight[self.members[w].evaluate.remote(task)] = (
                        w,
                        chunk,
                        time.time(),
                    )
                    load[w] += 1

        def requeue(ref) -> None:
            w, chunk, _ = inflight.pop(ref)
            load[w] -= 1
            chunks.appendleft(chunk)

        fill()
        while inflight or chunks:
            waiting = list(inflight) + list(self.pings)
            ready, _ = ray.wait(waiting, num_returns=1, timeout=1.0 if timeout or self.pings else None)
            for ref in ready:
                if ref in self.pings:
                    self._answer_ping(ref)
                    continue
                w, chunk, _ = inflight[ref]
                try:
                    reply = ray.get(ref)
                except RayActorError as exc:
                    requeue(ref)
                    if self.available[w]:
                        self.lost(w)
                        self.say(
                            f"{self.names[w]} died in generation {generation} ({type(exc).__name__}); "
                            f"its offspring are handed out again, the worker restarts"
                        )
                    continue
                except RayTaskError as exc:
                    if not isinstance(exc.as_instanceof_cause(), NotAttached):
                        raise run_failed(exc, self.config.env.id) from None
                    requeue(ref)  # it was restarted while idle: attach it again first
                    if self.available[w]:
                        self.lost(w)
                        self.say(f"{self.names[w]} was restarted by Ray; attaching it again")
                    continue
                del inflight[ref]
                load[w] -= 1
                for s in reply.scores:
                    results[s.id] = s
            if timeout:
                now = time.time()
                for w in {w for w, _, t0 in inflight.values() if now - t0 > timeout}:
                    for ref in [r for r, (x, _, _) in inflight.items() if x == w]:
                        requeue(ref)
                    self.restart(w)
                    self.say(
                        f"{self.names[w]} exceeded workers.timeout_s = {timeout:g} s in generation "
                        f"{generation}; restarted, its offspring handed out again"
                    )
            fill()
        return [results[o.id] for o in offspring]  # offspring order, whatever the arrival order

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
        try:
            return ray.get(ref, timeout=self.config.workers.timeout_s)
        except GetTimeoutError:
            self.restart(w)
            self.say(f"{self.names[w]} exceeded workers.timeout_s; restarted, its result is dropped")
        except RayActorError:
            self.lost(w)
            self.say(f"{self.names[w]} died; its result is dropped")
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
        self.say(f"{self.names[w]} rejoined (pid {info.pid}, node {info.node_id[:12]})")

    def collect_pings(self, timeout: float) -> None:
        if self.pings:
            ready, _ = ray.wait(list(self.pings), num_returns=len(self.pings), timeout=timeout)
            for ref in ready:
                self._answer_ping(ref)

    def kill(self) -> None:
        for m in self.members:
            ray.kill(m)

    def release(self) -> list:
        """End the run keeping the members for another (es_ray.runtime.kept): (cpus, Worker)
        of each that is up and idle; one that is restarting or was lost ends."""
        kept = []
        for w, (member, cpus) in enumerate(zip(self.members, self.cpus, strict=True)):
            if self.available[w] and not self.starting:
                kept.append((cpus, member))
            else:
                ray.kill(member)
        return kept
