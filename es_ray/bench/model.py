"""A model of one generation: a discrete-event simulation of es_ray's dealing, fed with costs.

    python -m es_ray.bench.model --fit scale.json [scale2.json …] [--predict 400 1440 8192]
                                 [--recorded es_ray/bench/data/pong_early.json] [--dim 1700000]

It replays a generation's episode durations through the same dealing as the pool
(es_ray.runtime.dealing: `direct`, the driver sending every chunk, or `per_node`, node
dispatchers taking batches), with what each step costs (`Costs`): the CPU its sender spends on
each request and on each answer, a message's one-way latency, a worker's own cost per task, the
fetch of θ_t by each node, and what the driver does once a generation (put θ_t, update, log).
The driver and each dispatcher are serial: a request waits until its sender is free. With every
cost zero it is the zero-cost makespan of `es_ray.bench.scale`.

`--fit` takes the costs from the harness's own figures (es_ray.bench.scale --json): the driver's
CPU-seconds a generation against the requests it sent, a least-squares line whose slope is the
cost of a request and whose intercept is the driver's fixed work; from runs with timelines
(--timeline) a worker's first task of a generation, by when its first episode began; it then
replays each measured configuration and prints the model's wall time beside the measured one. `--predict` runs the
fitted model at larger W (λ = 2W and λ = 798, Atari's θ of `--dim` parameters fetched once a
node over `--gbit` Gbit/s, serially: every node asks the driver's node at once).
"""

from __future__ import annotations

import argparse
import heapq
import itertools
import json
import os
import statistics
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from es_ray.runtime.dealing import IN_FLIGHT_PER_WORKER, Dealer, NodeDealer, dispatch_groups, in_flight

DISPATCHERS_PER_RELAY = 16  # workers.dispatchers_per_relay's default
NATURE_PARAMS = 1_700_000  # the paper's Nature network (es_ray.policies.nature: 1.69M)
DATA = Path(__file__).parent / "data"
OSDI_2018_PER_DOUBLING = 1.6  # Moritz et al. 2018 (Ray), §5.3.1: ES speed-up per doubling of cores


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


def _direct(g: _Generation) -> float:
    c, workers = g.c, len(g.worker_free)
    dealer = Dealer(range(workers), g.in_flight)
    dealer.add(list(range(len(g.d))), g.chunk_size)
    driver = 0.0  # when the driver is free

    def send(now: float) -> float:
        t = max(now, driver)
        for s in dealer.deal():
            t = g.cpu(t, c.send_s)
            g.driver_busy_s += c.send_s
            g.driver_requests += 1
            g.worker_requests += 1
            g.sent.append((s.member, s.chunk))
            g.at(g.play(s.member, s.chunk, t + g.latency()) + g.latency(), s.member, s.chunk)
        return t

    driver = send(0.0)
    end = 0.0
    while g.events:
        t, _, w, chunk = heapq.heappop(g.events)
        g.answered.append((w, chunk))
        driver = g.cpu(max(t, driver), c.receive_s)
        g.driver_busy_s += c.receive_s
        dealer.done(w, chunk)
        end = driver
        driver = send(driver)
    return end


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
                nodes[x].in_flight = b.in_flight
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
def driver_work(dim: int, lam: int = 798, table: int = 20_000_000, repeats: int = 3) -> dict:
    """What the driver does once a generation at θ of `dim` parameters, measured here: per
    offspring, its seed, its message out and its score's back (pickled and unpickled); ray.put
    of θ_t (a local Ray of one CPU); each strategy's ask + tell for `lam` offspring (the paper's
    Canonical ES, μ = 50, and OpenAI ES); medians of `repeats`, seconds."""
    import ray
    from ray import cloudpickle

    from es_ray.config import load_config
    from es_ray.optimizers import make_optimizer
    from es_ray.optimizers.lowrank import noise_of_run
    from es_ray.optimizers.noise import Perturbation
    from es_ray.play.protocol import NodeBatch, NodeReport, Offspring, Score
    from es_ray.seeding import TRAIN_EPISODE, episode_seed

    times = []
    for _ in range(repeats):  # an offspring's seed and message, its score's message, as the driver makes them
        t = time.perf_counter()
        offspring = tuple(
            Offspring(k, Perturbation(10**8 + k, 1), episode_seed(0, TRAIN_EPISODE, 1, k)) for k in range(lam)
        )
        cloudpickle.loads(cloudpickle.dumps(NodeBatch(1, None, offspring)))
        scores = cloudpickle.loads(cloudpickle.dumps(NodeReport(tuple(Score(k, -1.0, 1, 1) for k in range(lam)))))
        _ = {s.id: s for s in scores.scores}
        times.append(time.perf_counter() - t)
    per_offspring = statistics.median(times) / lam
    noise_table = np.random.default_rng(0).standard_normal(table, dtype=np.float32)
    theta = np.zeros(dim, np.float32)
    out: dict = {"dim": dim, "lambda": lam, "per_offspring_s": per_offspring}
    for name, sets in {"canonical": ["optimizer.mu=50"], "openai": []}.items():
        cfg = load_config(None, [f"optimizer.name={name}", f"optimizer.lam={lam}", *sets]).optimizer
        opt = make_optimizer(cfg, theta.copy(), noise_of_run(noise_table, [(dim,)], cfg))
        rng, times = np.random.default_rng(1), []
        for _ in range(repeats):
            t = time.perf_counter()
            perturbations = opt.ask(rng)
            opt.tell(perturbations, rng.standard_normal(len(perturbations)))
            times.append(time.perf_counter() - t)
        out[f"update_{name}_s"] = statistics.median(times)
    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level="ERROR")  # a Ray of its own
    try:
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            ref = ray.put(theta)
            times.append(time.perf_counter() - t)
            del ref
        out["put_s"] = statistics.median(times)
        # A whole generation's serial part, as a run's driver does it (es_ray.runtime.training:
        # a step less its dealing, `deal_s`): at `dim` for each strategy, and its growth with λ
        # at a small θ (offspring, seeds, ranking; Canonical ES's update reads μ slices whatever λ)
        for name in ("canonical", "openai"):
            out[f"serial_{name}_s"] = serial_step_s(dim, lam, name, table)
        small = [serial_step_s(1000, n, "canonical", table) for n in (lam, 4 * lam)]
        out["serial_per_offspring_s"] = max((small[1] - small[0]) / (3 * lam), 0.0)
    finally:
        ray.shutdown()
    return out


def serial_step_s(dim: int, lam: int, strategy: str, table: int, generations: int = 4) -> float:
    """The median serial part of a generation (its wall less `deal_s`) of a run on this
    process's Ray: 2 workers, candidates that sleep 0.1 ms, θ of `dim`, λ = `lam`."""
    import tempfile

    from es_ray.config import load_config
    from es_ray.runtime.training import Training

    sets = {
        "objective.function": "es_ray.bench.sleeping:sleep_episode",
        "objective.dim": dim,
        "objective.kwargs": {"median": 0.0001, "sigma": 0.1},
        "optimizer.name": strategy,
        "optimizer.lam": lam,
        "optimizer.sigma": 0.01,
        **({"optimizer.mu": 50} if strategy == "canonical" else {}),
        "workers.num": 2,
        "workers.dispatch": "direct",
        "eval.episodes": 0,
        "noise.size": table,
        "checkpoint.every": None,
        "stop.generations": generations + 10,
        "stop.eval_return": None,
    }
    with tempfile.TemporaryDirectory() as tmp:
        config = load_config(None, [f"{key}={json.dumps(value)}" for key, value in sets.items()])  # as --set takes them
        run = Training(config, str(Path(tmp) / "run"))
        try:
            run.start(None)
            run.step()  # the warm-up
            serial = []
            for _ in range(generations):
                t = time.perf_counter()
                row = run.step()
                serial.append(time.perf_counter() - t - row["deal_s"])
        finally:
            run.close()
    return statistics.median(serial)


IDLE_PROCESS_CPU = 0.007  # CPU-s a second an idle Ray actor process burns (its own threads), measured here


def on_harness_machine(costs: Costs, result: dict, cpus: int) -> Costs:
    """`costs` on the harness's one machine: the driver and every dispatcher share its `cpus`,
    and what the workers leave of them slows each CPU step (`harness_slowdown`)."""
    return replace(costs, sender_cpus=cpus, sender_slowdown=harness_slowdown(result, cpus))


def harness_slowdown(result: dict, cpus: int) -> float:
    """How much longer a CPU step takes on the harness's machine during `result`'s run: 1 over
    the share of its `cpus` that the workers leave (their CPU a second, as the harness measured
    it, or IDLE_PROCESS_CPU each where it did not), less the idle threads of the driver and
    the dispatchers."""
    median = result.get("median", {})
    if "workers_cpu_s" in median:
        workers = median["workers_cpu_s"] / median["wall_s"]
    else:
        workers = result["workers"] * IDLE_PROCESS_CPU
    load = workers + (1 + _groups(result)) * IDLE_PROCESS_CPU
    return 1.0 / max(1.0 - load / cpus, 0.1)


def _groups(result: dict) -> int:
    """The node dispatchers a harness run had (none when the driver dealt)."""
    if result["dispatch_mode"] == "direct":
        return 0
    return len(dispatch_groups([(w, str(w // result["per_node"])) for w in range(result["workers"])]))


def fit(results: Sequence[dict], sender_cpus: int | None = None) -> Costs:
    """Costs from harness results (es_ray.bench.scale --json), by least squares on the medians:
    the driver's CPU-seconds a generation = fixed + a · its requests + b · the generation's wall
    (each request's CPU split evenly between sending it and taking its answer; b is what Ray's
    own threads in the driver's process burn a second, beside its main thread, so no step
    waits for it); the dispatchers' CPU-seconds, less their idle CPU (IDLE_PROCESS_CPU each a
    second), = a_node · the requests to workers. Half the harness's measured round trip is the
    latency. The driver's serial work (what a generation takes besides its dealing, the
    harness's `serial_s`, less this machine's slowdown: `harness_slowdown`) = fixed + per
    offspring · λ, by least squares too; the workers' CPU-seconds, less their idle CPU, = task ·
    the requests to workers + idle · W · wall (both fitted; task at least 0). Results without
    `serial_s` (older harness files) leave the fixed work at the CPU line's intercept and the
    per-offspring cost at 0 (`driver_work` measures it). `sender_cpus`: as `Costs` (the
    harness's machine, when replaying it)."""
    x = np.array([[1.0, r["median"]["driver_requests"], r["median"]["wall_s"]] for r in results])
    y = np.array([r["median"]["driver_cpu_s"] for r in results])
    fixed, per_request, background = np.linalg.lstsq(x, y, rcond=None)[0]
    node = [r for r in results if r["dispatch_mode"] != "direct"]
    node_request = None
    if node:
        xs = np.array([r["median"]["worker_requests"] for r in node])
        ys = np.array(
            [r["median"]["dispatcher_cpu_s"] - IDLE_PROCESS_CPU * _groups(r) * r["median"]["wall_s"] for r in node]
        )
        node_request = float(xs @ ys / (xs @ xs))
    latency = statistics.median(r.get("round_trip_s", 0.0) for r in results) / 2
    per_offspring, task = 0.0, 0.0
    if all("serial_s" in r["median"] for r in results):
        # as measured, slowed by the machine's other processes; the fit is of the work itself
        x = np.array([[1.0, r["lambda"]] for r in results])
        y = np.array([r["median"]["serial_s"] / harness_slowdown(r, r.get("machine_cpus") or 2) for r in results])
        fixed, per_offspring = np.linalg.lstsq(x, y, rcond=None)[0]
    if all("workers_cpu_s" in r["median"] for r in results):
        # the workers' CPU = their own threads' (idle · W · wall) + task · their requests
        x = np.array([[r["workers"] * r["median"]["wall_s"], r["median"]["worker_requests"]] for r in results])
        y = np.array([r["median"]["workers_cpu_s"] for r in results])
        task = max(float(np.linalg.lstsq(x, y, rcond=None)[0][1]), 0.0)
    return Costs(
        task_s=task,
        per_offspring_s=max(float(per_offspring), 0.0),
        send_s=float(per_request) / 2,
        receive_s=float(per_request) / 2,
        latency_s=latency,
        fixed_s=max(float(fixed), 0.0),
        driver_background=max(float(background), 0.0),
        node_send_s=None if node_request is None else node_request / 2,
        node_receive_s=None if node_request is None else node_request / 2,
        sender_cpus=sender_cpus,
    )


REPLICAS = 8  # jittered replays of each generation (`replay`)


def replay(result: dict, costs: Costs, replicas: int = REPLICAS) -> dict:
    """The model of one harness result, on its own durations: each measured generation replayed
    `replicas` times with jittered latencies (`_Generation.latency`; seeded by generation and
    replica), since which worker gets the next chunk when two finish together changes a
    generation with long episodes by a third. The median wall time (`wall_s`) and the median of
    each `timeline` figure over all replays."""
    from es_ray.bench.sleeping import generation_durations

    runs = []
    for g in result["generations"]:
        durations = generation_durations(result["seed"], g["generation"], result["lambda"], result["distribution"])
        for k in range(replicas):
            runs.append(
                simulate_detail(
                    durations,
                    result["workers"],
                    result["per_node"],
                    "direct" if result.get("dispatch_mode", "direct") == "direct" else "per_node",
                    result.get("chunk_size"),
                    costs,
                    np.random.default_rng([g["generation"], k]),
                    g.get("in_flight", IN_FLIGHT_PER_WORKER),  # as the run dealt it (older results: always 2)
                    result.get("per_relay"),
                )
            )
    timeline = {key: statistics.median(r.timeline[key] for r in runs) for key in runs[0].timeline}
    return {"wall_s": statistics.median(r.wall_s for r in runs), "timeline": timeline}


def fit_first_task(results: Sequence[dict], costs: Costs, cpus: int, largest: float = 0.02) -> float:
    """A worker's CPU on its first task of a generation (`Costs.first_task_s`), from harness
    results with timelines (`es_ray.bench.scale --timeline`): the value, in steps of 0.25 ms up
    to `largest`, at which the model's median wait of a worker for its first episode is closest
    to the measured one (least squares over the results, replayed on the harness's machine)."""
    measured = np.array([measured_timeline(r)["first_start_median_s"] for r in results])

    def error(first: float) -> float:
        c = replace(costs, first_task_s=first)
        model = [
            replay(r, on_harness_machine(c, r, cpus), replicas=2)["timeline"]["first_start_median_s"] for r in results
        ]
        return float(np.sum((np.array(model) - measured) ** 2))

    grid = np.arange(0.0, largest + 1e-12, 0.00025)
    return float(min(grid, key=error))


def measured_timeline(result: dict) -> dict | None:
    """The median of each timeline figure over a harness result's generations (with --timeline)."""
    rows = [g["timeline"] for g in result["generations"] if g.get("timeline")]
    return {key: statistics.median(r[key] for r in rows) for key in rows[0]} if rows else None


def predict(
    workers: int,
    lam: int,
    mode: str,
    costs: Costs,
    spec: dict,
    per_node: int,
    generations: int = 5,
    in_flight: int | None = None,
    relay: int | None = None,
) -> dict:
    """The fitted model at `workers`: wall, zero-cost makespan, bound, both efficiencies, the
    driver's busy fraction; medians over `generations` draws of `spec`'s durations. Each worker
    holds `in_flight` chunks at once (None: as the pool decides, `steady_in_flight`)."""
    from es_ray.bench.sleeping import episode_duration, oracle_bound

    rows = []
    for gen in range(generations):
        d = np.array([episode_duration(10**6 * gen + k, **spec) for k in range(lam)])
        run = simulate_detail(d, workers, per_node, mode, None, costs, np.random.default_rng(gen), in_flight, relay)
        zero = simulate_detail(d, workers, per_node, mode, None, Costs(), None, run.in_flight, relay).wall_s
        rows.append((run.wall_s, zero, oracle_bound(d, workers), run.driver_busy_s / run.wall_s, run.driver_requests))
    wall, zero, bound, busy, requests = (statistics.median(r[i] for r in rows) for i in range(5))
    return {
        "workers": workers,
        "lambda": lam,
        "dispatch": mode,
        "wall_s": wall,
        "zero_cost_makespan_s": zero,
        "bound_s": bound,
        "framework_efficiency": zero / wall,
        "scheduling_efficiency": bound / zero,
        "driver_busy_fraction": busy,
        "driver_requests": requests,
        "in_flight": run.in_flight,
        "relay": relay,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m es_ray.bench.model", description=__doc__.split("\n\n")[0])
    p.add_argument("--fit", nargs="+", required=True, help="harness results (es_ray.bench.scale --json)")
    p.add_argument("--predict", type=int, nargs="*", default=[400, 1440, 8192], help="W to predict")
    p.add_argument(
        "--recorded",
        nargs="+",
        default=[str(DATA / "pong_early.json"), str(DATA / "qbert_early.json"), str(DATA / "pong_late_scripted.json")],
        help="episode times for the predictions",
    )
    p.add_argument("--dim", type=int, default=NATURE_PARAMS, help="θ's parameters in the predictions")
    p.add_argument("--gbit", type=float, default=25.0, help="network bandwidth, Gbit/s, for θ's fetch")
    p.add_argument("--per-node", type=int, default=72, help="workers a node in the predictions")
    p.add_argument(
        "--in-flight",
        type=int,
        choices=[1, 2],
        help="chunks a worker holds at once in the predictions (default: as the pool decides; 2: the dealing "
        "before greedy, every worker two chunks from the start)",
    )
    p.add_argument(
        "--per-relay",
        type=int,
        default=DISPATCHERS_PER_RELAY,
        help="node dispatchers each relay deals to, in the relayed predictions",
    )
    p.add_argument("--draws", type=int, default=5, help="generations drawn for each prediction (medians)")
    p.add_argument(
        "--modes",
        nargs="+",
        default=["direct", "per_node", "relayed"],
        choices=["direct", "per_node", "relayed"],
        help="predicted dealings",
    )
    p.add_argument("--no-saturation", action="store_true", help="skip the search for the W that saturates the driver")
    p.add_argument(
        "--strategy", default="canonical", choices=["canonical", "openai"], help="whose update the driver makes"
    )
    p.add_argument(
        "--driver-work",
        help="the driver's own work as an earlier --json recorded it (its driver_work), instead of measuring it now",
    )
    p.add_argument("--json", help="write the fit, the replays and the predictions here")
    p.add_argument("--plot", help="draw framework efficiency against W here (a .png)")
    args = p.parse_args(argv)
    results = [r for f in args.fit for r in json.loads(Path(f).read_text()) if not r.get("faults")]
    cpus = results[0].get("machine_cpus") or os.cpu_count()
    if args.driver_work:
        work = json.loads(Path(args.driver_work).read_text())["driver_work"]
        if work["dim"] != args.dim:
            p.error(f"--driver-work: {args.driver_work} measured d = {work['dim']}, not --dim {args.dim}")
        print(f"the driver's own work, as {args.driver_work} recorded it: {work}")
    else:
        work = driver_work(args.dim)
        print(f"the driver's own work, measured: {work}")
    costs = fit(results)
    if not costs.per_offspring_s:  # results without the driver's serial time: the measured one
        costs = replace(costs, per_offspring_s=work["per_offspring_s"])
    timed = [r for r in results if measured_timeline(r)]
    if timed:  # the workers' first task of a generation, from when their first episodes began
        costs = replace(costs, first_task_s=fit_first_task(timed, costs, cpus))
    print(f"fitted from {len(results)} runs ({len(timed)} with timelines): {costs}")
    out = {"costs": asdict(costs), "replays": [], "predictions": [], "saturation": []}
    for r in results:  # on the harness's machine: the driver and dispatchers share its CPUs
        modelled, wall = replay(r, on_harness_machine(costs, r, cpus)), r["median"]["wall_s"]
        model = modelled["wall_s"]
        row = {k: r[k] for k in ("workers", "lambda", "nodes", "dispatch_mode", "distribution")}
        seen = measured_timeline(r)
        out["replays"].append(
            {
                **row,
                "generations": len(r["generations"]),
                "measured_s": wall,
                "model_s": model,
                "error": model / wall - 1,
                "model_timeline": modelled["timeline"],
                "measured_timeline": seen,
            }
        )
        print(
            f"  W = {r['workers']:4d} λ = {r['lambda']:4d} {r['nodes']} nodes {r['dispatch_mode']:8s}: "
            f"measured {wall:.2f} s, model {model:.2f} s ({100 * (model / wall - 1):+.0f} %)"
        )
        for name, t in (("measured", seen), ("model", modelled["timeline"])) if seen else ():
            print(
                f"      {name:8s}: first episode after {t['first_start_median_s']:.3f} s (median worker), "
                f"{t['first_start_max_s']:.3f} s (last); idle between {t['idle_between_s']:.2f} worker-s; "
                f"tail {t['tail_s']:.3f} s"
            )
    # At Atari's θ: each node fetches 4·d bytes, and the driver puts θ_t and updates it at d
    out["driver_work"] = work
    # the driver's serial work as measured alone at d (a cluster's driver has its CPU to itself),
    # and its return of the row to the caller
    per_offspring = work["serial_per_offspring_s"]
    serial = work[f"serial_{args.strategy}_s"] - per_offspring * work["lambda"] + 2 * costs.latency_s
    atari = replace(costs, fetch_s=4 * args.dim / (args.gbit * 1e9 / 8), fixed_s=serial, per_offspring_s=per_offspring)
    out["prediction_costs"] = asdict(atari)
    for recorded in args.recorded:
        for w in args.predict:
            for lam in (2 * w, 798):
                for mode in args.modes:
                    row = predict(
                        w,
                        lam,
                        mode,
                        atari,
                        {"recorded": recorded},
                        args.per_node,
                        args.draws,
                        args.in_flight,
                        args.per_relay if mode == "relayed" else None,
                    )
                    out["predictions"].append(
                        {**row, "recorded": Path(recorded).name, "per_node": args.per_node, "strategy": args.strategy}
                    )
                    print(
                        f"  {Path(recorded).stem}: W = {w:5d} λ = {lam:5d} {mode:8s}: wall {row['wall_s']:.2f} s, "
                        f"framework efficiency {row['framework_efficiency']:.3f}, "
                        f"scheduling {row['scheduling_efficiency']:.2f}, "
                        f"driver busy {100 * row['driver_busy_fraction']:.1f} %"
                    )
    for recorded in [] if args.no_saturation else args.recorded:
        for mode in args.modes:
            w = saturation(mode, atari, {"recorded": recorded}, args.per_node)
            out["saturation"].append({"recorded": Path(recorded).name, "dispatch": mode, "workers": w})
            print(f"  {Path(recorded).stem} {mode:8s}: the driver saturates at W = {w} (λ = 2W)")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    if args.plot:
        plot(out, results, args.plot)
    return 0


def saturation(mode: str, costs: Costs, spec: dict, per_node: int, largest: int = 2**17) -> int | None:
    """The smallest W (a power of two from 64, λ = 2W) at which the driver is busy for as long
    as the episodes take (its busy time ≥ the zero-cost makespan): past it the driver, not the
    workers, sets the pace. None: not up to `largest`."""
    from es_ray.bench.sleeping import episode_duration

    w = 64
    while w <= largest:
        d = np.array([episode_duration(k, **spec) for k in range(2 * w)])
        run = simulate_detail(d, w, per_node, mode, None, costs)
        if run.driver_busy_s >= simulate(d, w, per_node, mode, None, Costs(), run.in_flight):
            return w
        w *= 2
    return None


def osdi_2018_efficiency(workers: float, base: int = 256) -> float:
    """Ray's ES in Moritz et al. 2018 (§5.3.1) as an efficiency against the ideal: about 1.6×
    per doubling of cores instead of 2×, counted from `base` cores (the smallest of its figure)."""
    return (OSDI_2018_PER_DOUBLING / 2) ** max(np.log2(workers / base), 0.0)


def plot(out: dict, results: Sequence[dict], path: str) -> None:
    """Framework efficiency against W (log axis): the harness's points, the model's predictions
    (λ = 2W, each recorded distribution), the ideal and the OSDI 2018 curve."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10.5, 4.5))
    span = [8, max([p["workers"] for p in out["predictions"]] + [r["workers"] for r in results])]
    ax.plot(span, [1, 1], color="black", lw=1, label="ideal")
    xs = np.geomspace(256, span[1], 20)
    ax.plot(
        xs, [osdi_2018_efficiency(x) for x in xs], color="grey", ls=":", label="Ray ES, OSDI 2018 (1.6× a doubling)"
    )
    style = {
        "direct": ("tab:red", "o", "driver deals"),
        "per_node": ("tab:blue", "s", "node dispatchers"),
        "relayed": ("tab:green", "^", "relays over node dispatchers"),
    }
    for mode, (color, marker, name) in style.items():
        measured = sorted(
            (r["workers"], r["median"]["framework_efficiency"])
            for r in results
            if r["dispatch_mode"] == mode and r["lambda"] == 2 * r["workers"]
        )
        if measured:
            ax.plot(
                *zip(*measured, strict=True),
                marker=marker,
                color=color,
                ls="none",
                label=f"{name}: measured here (λ = 2W)",
            )
        for recorded, ls in zip(sorted({p["recorded"] for p in out["predictions"]}), ("-", "--", "-."), strict=False):
            pred = sorted(
                (p["workers"], p["framework_efficiency"])
                for p in out["predictions"]
                if p["dispatch"] == mode and p["recorded"] == recorded and p["lambda"] == 2 * p["workers"]
            )
            if pred:
                ax.plot(
                    *zip(*pred, strict=True), color=color, ls=ls, label=f"{name}: model, {Path(recorded).stem} (λ = 2W)"
                )
    ax.set_xscale("log", base=2)
    ax.set_xlabel("workers W")
    ax.set_ylabel("framework efficiency (zero-cost makespan / wall)")
    ax.set_ylim(0, 1.05)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # beside: the points reach every corner
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    raise SystemExit(main())
