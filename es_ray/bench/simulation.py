"""One generation of es_ray's dealing as a discrete-event simulation, fed with costs (`Costs`).

It replays a generation's episode durations through the same dealer as the pool
(es_ray.runtime.dealing: `direct`, the driver sending every chunk, or `per_node`, node
dispatchers taking batches, optionally under relays), with what each step costs: the CPU its
sender spends on each request and on each answer, a message's one-way latency, a worker's own
cost per task, the fetch of θ_t by each node, and what the driver does once a generation. The
driver and each dispatcher are serial: a request waits until its sender is free. With every
cost zero it is the zero-cost makespan of `es_ray.bench.scale`. es_ray.bench.fitting fits the
costs to measured runs, es_ray.bench.model predicts with them.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from es_ray.play.protocol import TaskResult
from es_ray.runtime.dealing import Dealer, NodeDealer, dispatch_groups, in_flight
from es_ray.runtime.dealing_loop import ChunkDealing, DealingLoop

DISPATCHERS_PER_RELAY = 16  # workers.dispatchers_per_relay's default


@dataclass(frozen=True)
class Costs:
    send_s: float = 0.0  # CPU of a sender (driver or dispatcher) per request it sends
    receive_s: float = 0.0  # CPU of a sender per answer it takes in
    latency_s: float = 0.0  # one way, every message
    task_s: float = 0.0  # a worker's own CPU per task, besides its episodes
    first_task_s: float = 0.0  # a worker's CPU on its first task of a generation (θ_t fetched and mapped)
    fetch_s: float = 0.0  # θ_t to one node; the nodes fetch one after the other
    fixed_s: float = 0.0  # the driver's own work once a generation (put θ_t, update, log)
    per_offspring_s: float = 0.0  # the driver's own work per offspring (its seed, its message, its score)
    driver_background: float = 0.0  # CPU-s a second Ray's threads burn in the driver's process (not serial)
    node_send_s: float | None = None  # a node dispatcher's, per request to a worker (None: send_s)
    node_receive_s: float | None = None  # a node dispatcher's, per answer (None: receive_s)
    sender_cpus: int | None = None  # CPUs the driver and the dispatchers share (None: each its own)
    sender_slowdown: float = 1.0  # each CPU step (a sender's, a worker's own) takes this much longer (shared CPUs)

    @property
    def node_costs(self) -> tuple[float, float]:
        send = self.send_s if self.node_send_s is None else self.node_send_s
        return send, self.receive_s if self.node_receive_s is None else self.node_receive_s


def _nodes(workers: int, per_node: int) -> list[list[int]]:
    return [list(range(k, min(k + per_node, workers))) for k in range(0, workers, per_node)]


class _Generation:
    """The state of one simulated generation; `run` returns its wall time."""

    def __init__(self, durations, workers, per_node, chunk_size, costs: Costs, jitter=None, in_flight=1, relay=None):
        self.d, self.c, self.chunk_size = np.asarray(durations, dtype=np.float64), costs, chunk_size
        self.relay = relay  # dispatchers a relay deals to (None: the driver deals to them all)
        self.in_flight = in_flight  # chunks a worker holds at once (es_ray.runtime.dealing.Pace)
        self.sent: list[tuple[int, tuple]] = []  # (worker, chunk) in the order sent
        self.answered: list[tuple[int, tuple]] = []  # (worker, chunk) in the order the answers came
        self.jitter = jitter  # a np.random.Generator: each message's latency is exponential about latency_s
        self.spans: list[list[tuple[float, float]]] = [[] for _ in range(workers)]  # each worker's chunks played
        self.nodes = _nodes(workers, per_node)
        self.node_of = {w: k for k, ws in enumerate(self.nodes) for w in ws}
        # the node dispatchers' groups, as the pool forms them
        self.groups = list(dispatch_groups([(w, str(self.node_of[w])) for w in range(workers)]).values())
        self.fetched = [(k + 1) * costs.fetch_s for k in range(len(self.nodes))]  # θ_t on node k from then
        if relay:  # θ_t goes through the relays: each relay's node from the driver's, the others from their relay's
            self.fetched = self._fetched_through_relays(relay, costs.fetch_s)
        self.worker_free = [0.0] * workers
        self.events: list = []
        self.seq = itertools.count()
        self.driver_requests = self.worker_requests = 0
        self.fixed_s = costs.fixed_s + costs.per_offspring_s * len(self.d)
        self.driver_busy_s = self.fixed_s
        self.cpus = [0.0] * costs.sender_cpus if costs.sender_cpus else None

    def _fetched_through_relays(self, relay: int, fetch_s: float) -> list[float]:
        """When θ_t is on each node when it goes through relays (es_ray.runtime.node_dispatch.Relay
        puts the copy it fetched for its dispatchers): the relays' nodes fetch from the driver's
        one after the other, every other node from its relay's node, one after the other there."""
        node_of_group = [self.node_of[ws[0]] for ws in self.groups]
        relays = [node_of_group[i : i + relay] for i in range(0, len(node_of_group), relay)]
        fetched = [float("inf")] * len(self.nodes)
        for j, nodes in enumerate(relays):
            fetched[nodes[0]] = min(fetched[nodes[0]], (j + 1) * fetch_s)
        for nodes in relays:
            rest = [n for n in dict.fromkeys(nodes[1:]) if n != nodes[0]]
            for i, n in enumerate(rest):
                fetched[n] = min(fetched[n], fetched[nodes[0]] + (i + 1) * fetch_s)
        return fetched

    def cpu(self, ready: float, cost: float) -> float:
        """A sender's step of `cost` CPU-seconds, ready at `ready`: when it is done. With shared
        sender CPUs (one machine, as the harness's), it waits for one of them."""
        cost *= self.c.sender_slowdown
        if self.cpus is None:
            return ready + cost
        i = min(range(len(self.cpus)), key=self.cpus.__getitem__)
        self.cpus[i] = max(ready, self.cpus[i]) + cost
        return self.cpus[i]

    def latency(self) -> float:
        """A message's one-way latency: latency_s, or with `jitter` an exponential draw of that
        mean (timing noise decides which of two workers that finish together gets the next chunk)."""
        return self.c.latency_s if self.jitter is None else self.c.latency_s * self.jitter.exponential()

    def at(self, t: float, *event) -> None:
        heapq.heappush(self.events, (t, next(self.seq), *event))

    def play(self, w: int, chunk: Sequence[int], arrive: float) -> float:
        """Worker `w` plays `chunk` after what it holds; when its answer is sent."""
        start = max(arrive, self.worker_free[w], self.fetched[self.node_of[w]])
        if not self.spans[w] and self.c.first_task_s:
            # its first task of the generation maps θ_t: on the harness's one machine every
            # worker does it at once on the same CPUs (a wave), elsewhere on its own CPU
            start = self.cpu(start, self.c.first_task_s) if self.cpus is not None else start + self.c.first_task_s
        # the worker's own work on a task (taking it in, its answer), slowed as every CPU step is
        # on one machine (a worker's CPU is its own: it is not one of the senders' CPUs)
        start += self.c.task_s * self.c.sender_slowdown
        self.worker_free[w] = start + float(self.d[list(chunk)].sum())
        self.spans[w].append((start, self.worker_free[w]))
        return self.worker_free[w]

    def timeline(self, wall: float) -> dict:
        """As es_ray.bench.sleeping.timeline_summary, of the simulated generation."""
        played = [sorted(spans) for spans in self.spans if spans]
        first = [spans[0][0] for spans in played]
        gaps = sum(max(b[0] - a[1], 0.0) for spans in played for a, b in zip(spans, spans[1:], strict=False))
        last = max(spans[-1][1] for spans in played)
        return {
            "first_start_median_s": float(np.median(first)),
            "first_start_max_s": float(max(first)),
            "idle_between_s": gaps,
            "tail_s": wall - last,
        }


@dataclass(frozen=True)
class Simulated:
    wall_s: float
    driver_busy_s: float  # what the driver spent: its requests, their answers, its fixed work
    driver_requests: int
    worker_requests: int
    timeline: dict  # where the time went (es_ray.bench.sleeping.timeline_summary)
    in_flight: int = 1  # chunks a worker held at once
    sent: tuple = ()  # (worker, chunk) in the order sent
    answered: tuple = ()  # (worker, chunk) in the order the answers came


def round_trip_s(costs: Costs, mode: str = "direct") -> float:
    """What a chunk sent to an idle worker waits besides its play: the message there and back,
    its sender's CPU on both (a node dispatcher's with `per_node`) and the worker's own."""
    send, receive = (costs.send_s, costs.receive_s) if mode == "direct" else costs.node_costs
    return 2 * costs.latency_s + send + receive + costs.task_s


def steady_in_flight(durations, costs: Costs, mode: str = "direct") -> int:
    """The chunks a worker holds at once once the pool's `Pace` has seen such episodes: from
    their mean and the round trip of `costs` (es_ray.runtime.dealing.in_flight)."""
    return in_flight(float(np.mean(durations)), round_trip_s(costs, mode))


def simulate(
    durations: Sequence[float],
    workers: int,
    per_node: int,
    mode: str = "direct",
    chunk_size: int | None = None,
    costs: Costs = Costs(),
    in_flight: int | None = None,
) -> float:
    """The wall time of one generation of these durations (in offspring order) on `workers`
    workers, `per_node` a node, dealt `direct` or `per_node`, each worker holding `in_flight`
    chunks at once (None: as the pool would, `steady_in_flight`)."""
    return simulate_detail(durations, workers, per_node, mode, chunk_size, costs, in_flight=in_flight).wall_s


def simulate_detail(
    durations,
    workers,
    per_node,
    mode="direct",
    chunk_size=None,
    costs: Costs = Costs(),
    jitter=None,
    in_flight=None,
    relay=None,
) -> Simulated:
    """`simulate`, with what the driver did; `jitter`: a np.random.Generator for the messages'
    latencies (`_Generation.latency`), None: every message takes latency_s; `relay`: with
    `per_node`, the dispatchers each relay deals to (a second level, `_per_node`); mode
    `relayed` is `per_node` with `relay` (default: the config's workers.dispatchers_per_relay)."""
    if mode == "relayed":
        mode, relay = "per_node", relay or DISPATCHERS_PER_RELAY
    depth = steady_in_flight(durations, costs, mode) if in_flight is None else in_flight
    g = _Generation(durations, workers, per_node, chunk_size, costs, jitter, depth, relay)
    end = _direct(g) if mode == "direct" else _per_node(g)
    serial = g.fixed_s * costs.sender_slowdown  # on one machine it is slowed as every step of the driver's
    wall = end + serial
    return Simulated(
        wall,
        g.driver_busy_s,
        g.driver_requests,
        g.worker_requests,
        g.timeline(wall),
        depth,
        tuple(g.sent),
        tuple(g.answered),
    )


class _Answer:
    """An answer on its way to the model's driver: when it arrives, in which order it was sent."""

    def __init__(self, arrive: float, seq: int, value):
        self.arrive, self.seq, self.value = arrive, seq, value


class _ModelDriver:
    """The model's driver as the transport of the one dealing loop (es_ray.runtime.dealing_loop):
    each request it sends costs it `send_s` of serial CPU, each answer `receive_s`; a chunk
    reaches its worker a latency later, its answer comes back a latency after its play. Its
    clock is when the driver is free."""

    def __init__(self, g: _Generation):
        self.g, self.clock = g, 0.0

    def send(self, member, chunk) -> _Answer:
        g = self.g
        self.clock = g.cpu(self.clock, g.c.send_s)
        g.driver_busy_s += g.c.send_s
        g.driver_requests += 1
        g.worker_requests += 1
        g.sent.append((member, chunk))
        arrive = g.play(member, chunk, self.clock + g.latency()) + g.latency()
        return _Answer(arrive, next(g.seq), TaskResult(0, member, (), 0.0))

    def heartbeat(self, member) -> _Answer:  # answered at once, at no cost
        return _Answer(self.clock, next(self.g.seq), self.clock)

    def wait(self, refs: list, timeout: float) -> list:
        """The next answer to arrive, the clock at it (the model never waits on nothing)."""
        first = min(refs, key=lambda r: (r.arrive, r.seq))
        self.clock = max(self.clock, first.arrive)
        return [first]

    def get(self, ref: _Answer):
        if isinstance(ref.value, TaskResult):
            self.clock = self.g.cpu(self.clock, self.g.c.receive_s)
            self.g.driver_busy_s += self.g.c.receive_s
        return ref.value

    def restart(self, member) -> None:  # no faults in the model
        raise AssertionError("the model's workers never stall")

    def now(self) -> float:
        return self.clock


def _direct(g: _Generation) -> float:
    """The driver deals every chunk itself (`workers.dispatch: direct`), through the one dealing
    loop, as the pool does; the generation ends with its last answer taken in."""
    dealer = Dealer(range(len(g.worker_free)), g.in_flight)
    dealer.add(list(range(len(g.d))), g.chunk_size)
    driver = _ModelDriver(g)
    dealing = ChunkDealing(dealer, lambda chunk: chunk, lambda *lost: None, chunk_of=lambda chunk: chunk)

    def answered(call, answer, now: float) -> None:
        g.answered.append((call.member, call.work))
        dealer.done(call.member, call.work)

    dealing.answered = answered
    loop = DealingLoop(driver, stall_s=math.inf)
    loop.run(dealing, lambda: not loop.calls and dealer.idle())
    return driver.clock


def _per_node(g: _Generation) -> float:
    """The driver deals batches to node dispatchers (NodeDealer), each dispatcher chunks to its
    workers (Dealer); with `g.relay`, the driver deals to relays, each dealing to `g.relay`
    dispatchers as the driver would (a second level: the driver's requests grow with the relays)."""
    c = g.c
    node_send, node_receive = c.node_costs
    leaves = list(range(len(g.groups)))
    nodes = [Dealer(ws, g.in_flight) for ws in g.groups]  # each dispatcher's own
    # relays: ("r", j) over leaves [j·relay, (j+1)·relay), each with its own NodeDealer
    kids = {"root": leaves}
    if g.relay:
        kids["root"] = [("r", j) for j in range(-(-len(leaves) // g.relay))]
        for j, r in enumerate(kids["root"]):
            kids[r] = leaves[j * g.relay : (j + 1) * g.relay]
    workers_of = {k: g.groups[k] for k in leaves}
    for r in kids["root"] if g.relay else ():
        workers_of[r] = [w for k in kids[r] for w in g.groups[k]]
    dealers = {r: NodeDealer(deque(), g.chunk_size, g.in_flight) for r in kids}
    dealers["root"].pending.extend(range(len(g.d)))
    parent = {k: r for r, ks in kids.items() for k in ks}
    more = dict.fromkeys(parent, False)
    open_call = dict.fromkeys(parent, False)  # a take its parent sent, not answered yet
    finished: dict = {k: [] for k in parent}  # scores since its last answer
    free_at = dict.fromkeys([*parent, "root"], 0.0)  # when each sender is free

    def costs_of(x) -> tuple[float, float]:
        return (c.send_s, c.receive_s) if x == "root" else (node_send, node_receive)

    def deal(r, now: float) -> float:
        t = max(now, free_at[r])
        send, _ = costs_of(r)
        for b in dealers[r].deal({k: workers_of[k] for k in kids[r]}):
            t = g.cpu(t, send)
            if r == "root":
                g.driver_busy_s += send
                g.driver_requests += 1
            g.at(t + g.latency(), "batch", b.group, b)
        return t

    def node_send_chunks(k: int, t: float) -> float:
        for s in nodes[k].deal():
            t = g.cpu(t, node_send)
            g.worker_requests += 1
            g.sent.append((s.member, s.chunk))
            g.at(g.play(s.member, s.chunk, t + g.latency()) + g.latency(), "done", k, s.member, s.chunk)
        return t

    def maybe_answer(x, t: float) -> None:
        # as es_ray.runtime.node_dispatch's take: more to come and a free place, or all scored
        if not open_call[x]:
            return
        if isinstance(x, int):
            ready = (more[x] and nodes[x].hungry()) or (not more[x] and nodes[x].idle())
        else:
            ready = dealers[x].should_answer(kids[x])
        if ready:
            open_call[x] = False
            free_at[x] = g.cpu(t, node_send)
            g.at(free_at[x] + g.latency(), "report", parent[x], x, tuple(finished[x]))
            finished[x] = []

    free_at["root"] = deal("root", 0.0)
    end = 0.0
    while g.events:
        t, _, kind, x, *rest = heapq.heappop(g.events)
        if kind == "batch":  # to a dispatcher (x an int) or a relay
            (b,) = rest
            more[x], open_call[x] = b.more, True
            t = g.cpu(max(t, free_at[x]), node_receive)
            if isinstance(x, int):
                nodes[x].in_flight, nodes[x].last = b.in_flight, not b.more  # as NodeDispatcher.take
                nodes[x].add(b.offspring, b.chunk_size)
                free_at[x] = node_send_chunks(x, t)
            else:
                dealers[x].pending.extend(b.offspring)
                dealers[x].upstream_more, dealers[x].chunk_size = b.more, b.chunk_size  # as Relay.take
                free_at[x] = deal(x, t)
            maybe_answer(x, free_at[x])
        elif kind == "done":
            w, chunk = rest
            g.answered.append((w, chunk))
            t = g.cpu(max(t, free_at[x]), node_receive)
            nodes[x].done(w, chunk)
            finished[x].extend(chunk)
            free_at[x] = node_send_chunks(x, t)
            maybe_answer(x, free_at[x])
        else:  # "report": relay or driver `x` takes child `k`'s answer
            k, scored = rest
            _, receive = costs_of(x)
            free_at[x] = g.cpu(max(t, free_at[x]), receive)
            if x == "root":
                g.driver_busy_s += receive
                end = free_at[x]
            else:
                finished[x].extend(scored)
            dealers[x].answered(k, scored)
            free_at[x] = deal(x, free_at[x])
            if x != "root":
                maybe_answer(x, free_at[x])
    return end


# ---------------------------------------------------------------------------------- fitting
