"""Dealing a generation: by the driver or through node dispatchers (`workers.dispatch`).

The dealing's arithmetic (es_ray.runtime.dealing) and the model of a generation
(es_ray.bench.model) run in the fast tier. On a 4-node `cluster_utils` cluster, θ dealt through
node dispatchers equals θ of one worker dealt by the driver, for Canonical ES and OpenAI ES;
and with a tenth of the workers killed and one whole node removed in the middle of generations,
every generation completes and θ equals a run without faults.
"""

import json
import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from es_ray.bench.fitting import IDLE_PROCESS_CPU, fit, harness_slowdown
from es_ray.bench.scale import node_of_pid, socket_bytes
from es_ray.bench.simulation import Costs, simulate, simulate_detail
from es_ray.bench.sleeping import oracle_bound
from es_ray.config import load_config
from es_ray.runtime.dealing import (
    IN_FLIGHT_PER_WORKER,
    WORKERS_PER_DISPATCHER,
    Dealer,
    batch_size,
    chunk_sizes,
    dispatch_groups,
)
from es_ray.runtime.pool import PER_NODE_FROM, dispatch_mode
from tests.helpers import assert_same_theta, list_schedule_makespan, quiet, small_cartpole_overrides


@pytest.mark.unit
def test_batch_size_fills_a_node_first_then_shares_what_is_left():
    # a node of 16 of 400 workers holding nothing, two chunks a worker: its 32 slots, though its
    # share of 798 is 16; one chunk a worker: its 16
    assert batch_size(798, 16, 400, held=0, in_flight=2) == 32
    assert batch_size(798, 16, 400, held=0, in_flight=1) == 16
    # of 64 workers on 4 nodes, λ = 798: half the node's share (798 · 16 / 64 / 2 = 99.75)
    assert batch_size(798, 16, 64, held=0) == 100
    assert batch_size(10, 16, 64, held=0) == 3  # its share of what is left: 10 · 16 / 64
    assert batch_size(1, 16, 64, held=0) == 1
    assert batch_size(3, 16, 64, held=40) == 1  # at least one
    dealer = Dealer([0, 1], in_flight=2)
    dealer.add([10, 11, 12, 13, 14], 1)
    # a second chunk while more than one a member waits; the last wave (13, 14) to whoever is free
    assert [(s.member, s.chunk, s.behind) for s in dealer.deal()] == [(0, (10,), 0), (1, (11,), 0), (0, (12,), 1)]
    assert not dealer.hungry()  # two queued
    dealer.done(0, (10,))
    assert [(s.member, s.chunk) for s in dealer.deal()] == [] and not dealer.hungry()  # 0 holds 12
    dealer.last = False  # more to come (a dispatcher's batch with others after it): prefetch all
    assert [(s.member, s.chunk, s.behind) for s in dealer.deal()] == [(0, (13,), 1), (1, (14,), 1)]
    dealer = Dealer([0, 1], in_flight=2)
    dealer.last = False
    dealer.add([10, 11, 12, 13, 14], 1)
    assert [(s.member, s.chunk, s.behind) for s in dealer.deal()] == [
        (0, (10,), 0),
        (1, (11,), 0),
        (0, (12,), 1),
        (1, (13,), 1),
    ]
    assert not dealer.hungry()  # one queued
    dealer.done(1, (11,))
    assert [(s.member, s.chunk) for s in dealer.deal()] == [(1, (14,))] and not dealer.hungry()
    dealer.done(0, (10,))
    assert dealer.hungry() and not dealer.idle()  # nothing queued, worker 0 has a free place
    assert dealer.lose(1) == [(13,), (14,)]  # back to the front, in order, to whoever is free
    assert [(s.member, s.chunk) for s in dealer.deal()] == [(0, (13,))]


@pytest.mark.unit
def test_dispatch_groups_split_a_node_into_groups_of_at_most_sixteen_in_index_order():
    members = [(w, "a" if w < 40 else "b") for w in range(45)][::-1]  # any order in, index order out
    groups = dispatch_groups(members)
    assert list(groups) == [("a", 0), ("a", 1), ("a", 2), ("b", 0)]
    assert groups[("a", 0)] == list(range(16)) and groups[("a", 2)] == list(range(32, 40))
    assert groups[("b", 0)] == list(range(40, 45))
    assert max(map(len, groups.values())) == WORKERS_PER_DISPATCHER


@pytest.mark.unit
def test_groups_stay_stable_when_a_member_leaves_and_comes_back():
    """Worker 3 of a 24-worker node is lost: no other member moves between the node's two
    groups (ranking by index would move 16 into the first). Back, it takes its old place; one
    new on the node fills a group with room, else a group of its own."""
    node = [(w, "a") for w in range(24)]
    first = dispatch_groups(node)
    where = {w: k for k, ws in first.items() for w in ws}
    without = dispatch_groups([m for m in node if m[0] != 3], where)
    assert without == {("a", 0): [w for w in range(16) if w != 3], ("a", 1): list(range(16, 24))}
    assert dispatch_groups(node, where) == first
    moved = dispatch_groups([m for m in node if m[0] != 3] + [(30, "a")], where)  # a newcomer fills 3's room
    assert moved[("a", 0)] == [w for w in range(16) if w != 3] + [30] and moved[("a", 1)] == list(range(16, 24))
    # worker 3 back on another node: a group there; its old place is not kept from others
    assert dispatch_groups([*[m for m in node if m[0] != 3], (3, "b")], where)[("b", 0)] == [3]
    full = dispatch_groups([(w, "a") for w in range(32)] + [(40, "a")], {w: ("a", w // 16) for w in range(32)})
    assert full[("a", 2)] == [40]


@pytest.mark.unit
@pytest.mark.parametrize("workers,lam,chunk", [(8, 16, None), (64, 128, None), (64, 798, None), (5, 37, 3)])
def test_the_model_with_no_costs_is_the_harness_zero_cost_makespan(workers, lam, chunk):
    d = np.random.default_rng(workers + lam).lognormal(np.log(0.5), 0.5, lam)
    for depth in (1, IN_FLIGHT_PER_WORKER):
        assert simulate(d, workers, 16, "direct", chunk, Costs(), depth) == list_schedule_makespan(
            d, chunk_sizes(lam, workers, chunk), workers, depth
        )
    # with no costs a round trip is free, so the pool's rule holds one chunk a worker: greedy
    assert simulate(d, workers, 16, "direct", chunk) == list_schedule_makespan(
        d, chunk_sizes(lam, workers, chunk), workers, 1
    )
    per_node = simulate_detail(d, workers, 16, "per_node", chunk)
    assert per_node.wall_s >= oracle_bound(d, workers) - 1e-12
    # each batch is cut on its own, so a node sends at least the chunks the driver would
    assert per_node.worker_requests >= len(chunk_sizes(lam, workers, chunk))
    nodes = -(-workers // 16)
    assert per_node.driver_requests <= nodes * (np.log2(lam) + 2)  # a few takes a node, growing as log λ


@pytest.mark.unit
def test_the_model_charges_the_driver_serially_per_request():
    # 100 single-candidate chunks of 1 s on 100 workers: the driver sends one after the other, so
    # the last one starts 100 sends in; each answer then costs it `receive_s`, serially too
    d, c = np.ones(100), Costs(send_s=0.01, receive_s=0.002)
    direct = simulate_detail(d, 100, 100, "direct", 1, c)
    assert direct.driver_requests == 100 and direct.wall_s == pytest.approx(100 * 0.01 + 1 + 0.002, abs=1e-9)
    assert direct.driver_busy_s == pytest.approx(100 * 0.012)
    # through 10 node dispatchers of 10 workers each, the sends are spread over them: one batch
    # of 10 to each node, and 10 sends on each node, the nodes in parallel
    per_node = simulate_detail(d, 100, 10, "per_node", 1, c)
    assert per_node.driver_requests == 10 and per_node.worker_requests == 100
    assert per_node.wall_s < 1 + 10 * 0.01 + 10 * 0.01 + 0.1


@pytest.mark.unit
def test_relays_cut_the_drivers_requests_and_still_deal_every_offspring_once():
    d = np.random.default_rng(3).lognormal(np.log(0.5), 0.5, 3200)
    c = Costs(send_s=0.002, receive_s=0.002, latency_s=0.0005, node_send_s=0.0005, node_receive_s=0.0005)
    flat = simulate_detail(d, 1600, 16, "per_node", None, c, in_flight=1)
    relayed = simulate_detail(d, 1600, 16, "relayed", None, c, in_flight=1, relay=10)  # 100 dispatchers, 10 relays
    for run in (flat, relayed):
        assert sorted(i for _, chunk in run.sent for i in chunk) == list(range(3200))
        assert sorted(run.sent) == sorted(run.answered)
    assert relayed.driver_requests * 5 < flat.driver_requests
    # the driver's 100 first batches, one after the other, no longer hold back the last nodes
    assert relayed.wall_s < flat.wall_s - 0.1
    # θ_t through the relays: each relay's node fetches it from the driver's, the others from
    # their relay's. 23 nodes of 72 one after the other from the driver's: the last has it after
    # 23 fetches; 111 dispatchers under 12 relays (of 10): the last after 12 (relay 11's node at
    # 11, the other node under it one later)
    fetch = Costs(fetch_s=0.05)
    flat = simulate_detail(d, 1600, 72, "per_node", None, fetch, in_flight=1)
    relayed = simulate_detail(d, 1600, 72, "relayed", None, fetch, in_flight=1, relay=10)
    assert flat.timeline["first_start_max_s"] == pytest.approx(23 * 0.05)
    assert relayed.timeline["first_start_max_s"] == pytest.approx(12 * 0.05)
    # with every cost zero a relay deals as the driver would: about the same makespan
    zero = [simulate(d, 1600, 16, mode, None, Costs(), 1) for mode in ("per_node", "relayed")]
    assert zero[1] == pytest.approx(zero[0], rel=0.05)


@pytest.mark.unit
def test_the_fit_recovers_the_costs_the_harness_figures_were_made_with():
    # harness medians made from known costs: the driver's CPU line, its serial work against λ,
    # the workers' CPU against their requests (beside their idle threads' CPU)
    truth = {"fixed": 0.012, "per_offspring": 2e-5, "request": 0.0015, "background": 0.008, "task": 0.0009}
    results = []
    for w, lam, mode in [(16, 32, "direct"), (64, 128, "per_node"), (128, 798, "direct"), (128, 256, "per_node")]:
        wall, requests, worker_requests = 2.0 + w / 100, lam // 2 + 3 * w % 7, lam // 2 + w
        results.append(
            {
                "workers": w,
                "lambda": lam,
                "per_node": 16,
                "dispatch_mode": mode,
                "round_trip_s": 0.001,
                "machine_cpus": 2,
                "median": {
                    "wall_s": wall,
                    "driver_requests": requests,
                    "worker_requests": worker_requests,
                    "driver_cpu_s": 0.03 + truth["request"] * requests + truth["background"] * wall,
                    "dispatcher_cpu_s": 0.0,
                    "serial_s": 0.0,  # below: slowed as the harness's machine slows it
                    "workers_cpu_s": IDLE_PROCESS_CPU * w * wall + truth["task"] * worker_requests,
                },
            }
        )
    for r in results:  # the serial work as measured, slowed by the machine's other processes
        r["median"]["serial_s"] = (truth["fixed"] + truth["per_offspring"] * r["lambda"]) * harness_slowdown(r, 2)
    c = fit(results)
    assert c.fixed_s == pytest.approx(truth["fixed"]) and c.per_offspring_s == pytest.approx(truth["per_offspring"])
    assert c.send_s + c.receive_s == pytest.approx(truth["request"]) and c.task_s == pytest.approx(truth["task"])
    assert c.driver_background == pytest.approx(truth["background"]) and c.latency_s == pytest.approx(0.0005)
    # the workers' own CPU, on one machine, is taken from the CPUs the senders use: slower
    d = np.full(64, 0.1)
    alone = simulate(d, 64, 16, "direct", 1, replace(c, task_s=0.0, sender_cpus=2))
    assert simulate(d, 64, 16, "direct", 1, replace(c, sender_cpus=2)) > alone


EXCHANGE = """
import socket, sys
server = socket.create_server(("127.0.0.1", 0))
client = socket.create_connection(server.getsockname())
peer, _ = server.accept()
print("ready", flush=True)
sys.stdin.readline()
client.sendall(b"x" * 100_000)
got = 0
while got < 100_000:
    got += len(peer.recv(1 << 16))
peer.sendall(b"y" * 5_000)
got = 0
while got < 5_000:
    got += len(client.recv(1 << 16))
print("done", flush=True)
sys.stdin.readline()
"""


def test_socket_bytes_are_read_from_the_kernels_counters_of_a_processs_connections():
    import subprocess
    import sys

    # a process of its own, holding both ends of one connection and nothing else (this test's
    # process also holds its Ray's connections, whose traffic would count)
    child = subprocess.Popen([sys.executable, "-c", EXCHANGE], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "ready"
        before = socket_bytes(child.pid)
        assert before is not None, "`ss` (Debian's iproute2) is not installed: .ci/run installs it"
        child.stdin.write("go\n")
        child.stdin.flush()
        assert child.stdout.readline().strip() == "done"
        sent, received = (a - b for a, b in zip(socket_bytes(child.pid), before, strict=True))
        # the process holds both ends: each byte counts once sent and once received
        assert sent == received == 105_000
    finally:
        child.kill()
        child.wait()


@pytest.mark.unit
def test_dispatch_mode_auto_goes_per_node_from_a_number_of_workers():
    assert dispatch_mode("auto", PER_NODE_FROM - 1) == "direct"
    assert dispatch_mode("auto", PER_NODE_FROM) == "per_node"
    assert dispatch_mode("direct", 1000) == "direct" and dispatch_mode("per_node", 1) == "per_node"
    with pytest.raises(Exception, match="workers.dispatch"):
        load_config(None, ["workers.dispatch=tree"])


def _four_nodes(cpus: int = 2):
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0, "include_dashboard": False})
    nodes = [cluster.add_node(num_cpus=cpus) for _ in range(4)]
    cluster.wait_for_nodes()
    return cluster, nodes


def _pids_of(title: str) -> list[int]:
    """Processes whose title (Ray's actor processes name themselves) starts with `title`."""
    import psutil

    pids = []
    for proc in psutil.process_iter(["cmdline"]):
        cmdline = proc.info["cmdline"] or []
        if cmdline and cmdline[0].startswith(title):
            pids.append(proc.pid)
    return pids


def _run(overrides, out, address=None, callbacks=(), resume=False):
    """A run of configs/cartpole.yaml with `overrides` in `out`; `resume`: go on with the run in
    `out` (its own config, `overrides` on it)."""
    import ray

    from es_ray.api import train

    where = {"resume": out} if resume else {"config": "configs/cartpole.yaml", "out": out}
    try:
        return train(**where, overrides=overrides, address=address, callbacks=callbacks, echo=quiet)
    finally:
        ray.shutdown()


STRATEGIES = {
    "canonical": {"optimizer.name": "canonical", "optimizer.lam": 24, "optimizer.mu": 6},
    "openai": {"optimizer.name": "openai", "optimizer.lam": 24},
}


def _one_worker_runs(base: dict, tmp_path) -> dict:
    """Each of STRATEGIES on `base` with one worker dealt directly: the runs many-node runs must equal."""
    return {
        name: _run({**base, **sets, "workers.num": 1, "workers.dispatch": "direct"}, tmp_path / f"{name}-1")
        for name, sets in STRATEGIES.items()
    }


@pytest.mark.slow
def test_theta_through_node_dispatchers_on_four_nodes_equals_one_workers(no_ray, tmp_path):
    base = {**small_cartpole_overrides(3), "checkpoint.every": None, "workers.chunk_size": None, "eval.episodes": 0}
    alone = _one_worker_runs(base, tmp_path)
    cluster, _ = _four_nodes()
    per_node_rows = {}
    try:
        for name, sets in STRATEGIES.items():
            run = _run(
                {**base, **sets, "workers.num": 8, "workers.dispatch": "per_node"}, tmp_path / name, cluster.address
            )
            nodes = {w["node_id"] for w in json.loads((run.path / "run.json").read_text())["workers"]}
            assert len(nodes) == 4, name  # two workers on each node, a dispatcher each
            assert_same_theta(run, alone[name])
            rows = per_node_rows[name] = run.metrics
            assert all(r["worker_requests"] == 24 and r["requests"] < r["worker_requests"] for r in rows), rows
            # each row's dealing time is part of its generation's time (time_s counts from the start)
            spans = np.diff([0.0] + [r["time_s"] for r in rows])
            assert all(0 < r["deal_s"] < span for r, span in zip(rows, spans, strict=True)), rows
        # a second level: 2 relays, each dealing to 2 of the 4 node dispatchers
        relayed = {**base, **STRATEGIES["canonical"], "workers.num": 8, "workers.dispatch": "relayed"}
        run = _run({**relayed, "workers.dispatchers_per_relay": 2}, tmp_path / "relayed", cluster.address)
        assert_same_theta(run, alone["canonical"])
        requests = [(r["requests"], r["worker_requests"]) for r in run.metrics]
        flat = [r["requests"] for r in per_node_rows["canonical"]]
        assert all(w == 24 and n <= m for (n, w), m in zip(requests, flat, strict=True)), (requests, flat)
        # stopped after one generation, then resumed, dealt through the dispatchers both times
        # (OpenAI ES: its Adam moments come back from the checkpoint too): the same θ
        sets = {**base, **STRATEGIES["openai"], "workers.num": 8, "workers.dispatch": "per_node"}
        part = tmp_path / "openai-resumed"
        _run({**sets, "stop.generations": 1}, part, cluster.address)
        resumed = _run({"stop.generations": 3}, part, cluster.address, resume=True)
        assert [r["generation"] for r in resumed.metrics] == [0, 1, 2]
        assert_same_theta(resumed, alone["openai"])
    finally:
        cluster.shutdown()


@pytest.mark.slow
@pytest.mark.parametrize("theta,dispatch", [("driver", "per_node"), ("node", "per_node"), ("driver", "relayed")])
def test_killed_workers_and_a_lost_node_in_mid_generation_leave_theta_as_without_faults(
    no_ray, tmp_path, theta, dispatch
):
    """10 workers on 4 nodes of 3 CPUs (2 spare), through node dispatchers (relayed: under 2
    relays of 2 dispatchers each): in generation 1 one worker is killed, in generation 3 one
    whole node is removed (its 3 workers restart on the spare CPUs, or the others play without
    them); each generation is scored in full. With `workers.theta: node` the lost node's θ goes
    with it, and a new dispatcher starts from the driver's."""
    import os
    import signal

    spec = {"median": 0.15, "sigma": 0.3}
    sets = {
        "seed": 3,
        "objective.function": "es_ray.bench.sleeping:sleep_episode",
        "objective.dim": 20,
        "objective.kwargs": spec,
        "optimizer.name": "canonical",
        "optimizer.lam": 40,
        "optimizer.mu": 10,
        "optimizer.sigma": 0.1,
        "workers.num": 10,
        "workers.dispatch": dispatch,
        **({"workers.dispatchers_per_relay": 2} if dispatch == "relayed" else {}),
        "workers.theta": theta,
        "eval.episodes": 0,
        "noise.size": 100_000,
        "checkpoint.every": None,
        "stop.generations": 6,
        "stop.eval_return": None,
    }
    one_worker = {k: v for k, v in sets.items() if k != "workers.dispatchers_per_relay"}
    clean = _run(
        {**one_worker, "workers.dispatch": "direct", "workers.num": 1, "workers.theta": "driver"}, tmp_path / "clean"
    )
    cluster, nodes = _four_nodes(cpus=3)
    events: list[str] = []
    faults: list[str] = []
    out = tmp_path / "faulty"

    def inject(row):
        info = json.loads((out / "run.json").read_text())
        gen = row["generation"] + 1  # the generation about to start
        events.extend(row.get("events", ()))
        if gen not in (1, 3):
            return

        def later():
            time.sleep(0.2)  # into the generation
            if gen == 1:
                os.kill(info["workers"][0]["pid"], signal.SIGKILL)
                faults.append("worker")
            else:
                driver_node = node_of_pid(info["driver_pid"], cluster)
                alive = [n for n in nodes if n.node_id != driver_node and n in cluster.worker_nodes]
                playing = set()  # nodes with workers, so that the node's dispatcher goes with it
                for pid in _pids_of("ray::Worker"):
                    try:
                        playing.add(node_of_pid(pid, cluster))
                    except Exception:  # a worker that is gone meanwhile
                        pass
                alive = [n for n in alive if n.node_id in playing] or alive
                # relayed: the node of a relay, so that the relay dies with its own dispatcher (the
                # driver once placed it there again and again: the generation never ended)
                relay_nodes = {node_of_pid(pid, cluster) for pid in _pids_of("ray::Relay")}
                doomed = next((n for n in alive if n.node_id in relay_nodes), alive[0])
                cluster.remove_node(doomed)
                faults.append("node")

        threading.Thread(target=later, daemon=True).start()

    try:
        run = _run(sets, out, cluster.address, callbacks=[inject])
    finally:
        cluster.shutdown()
    assert faults == ["worker", "node"]
    assert [r["generation"] for r in run.metrics] == list(range(6))
    assert all(r["episodes"] == 40 for r in run.metrics)
    assert any("worker" in e and "died" in e for e in events), events
    lost = ("relay on node", "lost its node dispatcher") if dispatch == "relayed" else ("dispatcher of node",)
    assert any(any(what in e for what in lost) for e in events), events
    assert_same_theta(run, clean)


@pytest.mark.unit
def test_the_first_tasks_of_a_generation_queue_on_the_harness_machines_cpus_as_a_wave():
    # 64 workers, one 1 s candidate each: each first task maps θ_t for 10 ms of CPU. On the
    # harness's 2 shared CPUs the last worker starts 64 · 10 ms / 2 in; on a cluster at once
    d = np.ones(64)
    shared = simulate_detail(d, 64, 64, "direct", 1, Costs(first_task_s=0.01, sender_cpus=2))
    assert shared.timeline["first_start_max_s"] == pytest.approx(0.32, abs=1e-9)
    assert shared.timeline["first_start_median_s"] == pytest.approx(0.165, abs=0.006)
    own = simulate_detail(d, 64, 64, "direct", 1, Costs(first_task_s=0.01))
    assert own.timeline["first_start_max_s"] == pytest.approx(0.01) and own.wall_s == pytest.approx(1.01)
    assert own.timeline["idle_between_s"] == 0.0 and own.timeline["tail_s"] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.unit
def test_jittered_latencies_reorder_who_gets_the_next_chunk_and_are_seeded():
    # two workers finishing together: with equal latencies the tie goes by index; jittered, the
    # generation depends on the draws, the same for the same seed
    d = np.random.default_rng(0).choice([1.0, 2.0, 20.0], size=60, p=[0.6, 0.35, 0.05])
    c = Costs(latency_s=0.001)
    walls = {simulate_detail(d, 8, 8, "direct", 1, c, np.random.default_rng(k)).wall_s for k in range(12)}
    assert len(walls) > 1
    again = simulate_detail(d, 8, 8, "direct", 1, c, np.random.default_rng(3)).wall_s
    assert again == simulate_detail(d, 8, 8, "direct", 1, c, np.random.default_rng(3)).wall_s


@pytest.mark.slow
@pytest.mark.parametrize("theta,dispatch", [("driver", "per_node"), ("node", "relayed")])
def test_nodes_of_24_workers_lose_a_tenth_and_a_stopped_one_and_keep_theta(no_ray, tmp_path, theta, dispatch):
    """Two nodes of 24 workers, so two node dispatchers a node (the hang's setting): a tenth of
    the workers SIGKILLed in generation 1 (regrouping as they rejoin), one SIGSTOP'd in
    generation 2 (found by its dealer after workers.stall_s, restarted); every generation is
    scored in full and θ equals the run on one worker."""
    import os
    import signal

    from ray.cluster_utils import Cluster

    sets = {
        "seed": 5,
        "objective.function": "es_ray.bench.sleeping:sleep_episode",
        "objective.dim": 20,
        "objective.kwargs": {"median": 0.1, "sigma": 0.3},
        "optimizer.name": "canonical",
        "optimizer.lam": 96,
        "optimizer.mu": 24,
        "optimizer.sigma": 0.1,
        "workers.num": 48,
        "workers.dispatch": dispatch,
        **({"workers.dispatchers_per_relay": 2} if dispatch == "relayed" else {}),
        "workers.theta": theta,
        "workers.stall_s": 5.0,
        "eval.episodes": 0,
        "noise.size": 100_000,
        "checkpoint.every": None,
        "stop.generations": 5,
        "stop.eval_return": None,
        "stop.time_s": None,  # configs/cartpole.yaml's 60 s would stop a loaded machine's run sooner
    }
    alone = {k: v for k, v in sets.items() if k != "workers.dispatchers_per_relay"}
    clean = _run({**alone, "workers.dispatch": "direct", "workers.num": 1, "workers.theta": "driver"}, tmp_path / "c")
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0, "include_dashboard": False})
    for _ in range(2):
        cluster.add_node(num_cpus=24)
    cluster.wait_for_nodes()
    out, events, faults = tmp_path / "faulty", [], []

    def inject(row):
        info = json.loads((out / "run.json").read_text())
        gen = row["generation"] + 1
        events.extend(row.get("events", ()))

        def later():
            time.sleep(0.15)  # into the generation
            for w in info["workers"][1::10]:
                os.kill(w["pid"], signal.SIGKILL)
            faults.append("kill")

        if gen == 1:
            threading.Thread(target=later, daemon=True).start()
        elif gen == 2:  # before it starts: it holds work as soon as the generation is dealt
            os.kill(info["workers"][20]["pid"], signal.SIGSTOP)
            faults.append("stop")

    try:
        run = _run(sets, out, cluster.address, callbacks=[inject])
    finally:
        cluster.shutdown()
    assert faults == ["kill", "stop"]
    assert all(r["episodes"] == 96 for r in run.metrics) and len(run.metrics) == 5
    assert sum("died" in e for e in events) >= 5, events
    assert any("no heartbeat" in e for e in events), events
    assert_same_theta(run, clean)
