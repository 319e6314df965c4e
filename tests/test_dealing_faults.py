"""Faults in the middle of a generation, replayed on a virtual clock (tests/sim_ray.py) through
the pool's own dealing loops: direct, per_node and relayed. Every generation completes with
every offspring scored once, in offspring order, whatever dies, stops, leaves or rejoins."""

from __future__ import annotations

import numpy as np
import pytest

from es_ray.config import load_config
from es_ray.play.protocol import Offspring
from es_ray.runtime import node_dispatch, node_groups, pool, transport
from es_ray.runtime.dealing_loop import GenerationStalled
from es_ray.runtime.node_dispatch import NodeDispatcher, Relay
from tests.sim_ray import ActorFactory, SimRay, SimWorker

pytestmark = pytest.mark.unit


def sim_pool(monkeypatch, workers: int, per_node: int, dispatch: str, durations, *sets: str, slow=None, restart_s=0.5):
    sim = SimRay()
    monkeypatch.setattr(pool, "ray", sim)
    monkeypatch.setattr(node_dispatch, "ray", sim)
    monkeypatch.setattr(transport, "ray", sim)
    monkeypatch.setattr(transport, "clock", lambda: sim.now)
    monkeypatch.setattr(node_groups, "ray", sim)
    monkeypatch.setattr(node_groups, "NodeDispatcherActor", ActorFactory(sim, NodeDispatcher))
    monkeypatch.setattr(node_groups, "RelayActor", ActorFactory(sim, Relay))
    made: list[SimWorker] = []

    class Workers:
        @staticmethod
        def options(**_):
            return Workers

        @staticmethod
        def remote(config, i):
            node = f"{i // per_node:056x}"
            made.append(SimWorker(sim, i, node, durations, restart_s=restart_s, slow=(slow or {}).get(i, 1.0)))
            return made[-1]

    monkeypatch.setattr(pool, "Worker", Workers)
    relays = ["workers.dispatchers_per_relay=2"] if dispatch == "relayed" else []
    config = load_config(None, [f"workers.dispatch={dispatch}", *relays, *sets])
    members = pool.Members((1.0,) * workers, tuple(f"worker {i}" for i in range(workers)), f"{workers} workers")
    lines: list[str] = []
    p = pool.WorkerPool(config, [None], members, lines.append)
    assert p.start(10.0) == 0
    return sim, p, made, lines


def generation(p, lam: int, gen: int = 0):
    offspring = [Offspring(k, None, k) for k in range(lam)]
    p.collect_pings(timeout=0)  # as es_ray.runtime.training does: workers back from a restart take work
    scores = p.dispatch(gen, None, offspring, range(len(p.members)), None)
    assert [s.id for s in scores] == list(range(lam))
    return scores


@pytest.mark.parametrize("dispatch", ["direct", "per_node", "relayed"])
@pytest.mark.parametrize("per_node", [24, 40])
def test_workers_killed_mid_generation_on_nodes_of_two_or_three_groups(monkeypatch, dispatch, per_node):
    """A tenth of the workers SIGKILLed in the second generation, restarted by Ray, rejoining in
    the third: every generation completes. On nodes of more than 16 workers, a member lost or
    back would once move others between its node's two groups, and the old group's dispatcher
    answered without the chunk it still had in flight: the driver dealt to it forever."""
    workers = 2 * per_node
    durations = np.random.default_rng(per_node).lognormal(-1.0, 1.0, 2 * workers)
    sim, p, made, lines = sim_pool(monkeypatch, workers, per_node, dispatch, durations)
    generation(p, 2 * workers)
    for w in range(1, workers, 10):
        sim.at(sim.now + 0.3, "kill", made[w])
    generation(p, 2 * workers, 1)
    assert sum("died" in line or "restarted" in line for line in lines) >= workers // 10
    for gen in (2, 3):
        sim.now += 2.0  # they are back from their restart
        generation(p, 2 * workers, gen)
    assert all(p.available)


def fault_script(seed: int, workers: int, per_node: int, dispatch: str, monkeypatch):
    """One seeded schedule: λ of 2, 4 or 6 a worker, lognormal episodes, one worker of node 0's
    second group slower, a tenth of the workers killed at random moments of generations 1-3."""
    rng = np.random.default_rng(seed)
    lam = int(rng.choice([2, 4, 6])) * workers
    slow = {int(rng.integers(16, per_node)): float(rng.choice([1.0, 5.0, 20.0]))}
    sim, p, made, lines = sim_pool(monkeypatch, workers, per_node, dispatch, rng.lognormal(-1, 1, lam), slow=slow)
    generation(p, lam)
    for w in rng.choice(workers, workers // 10, replace=False):
        sim.at(sim.now + float(rng.uniform(0, 1.5)), "kill", made[int(w)])
    for gen in (1, 2, 3):
        generation(p, lam, gen)
        sim.now += float(rng.uniform(0, 1))
    return p, lines


@pytest.mark.parametrize("dispatch", ["direct", "per_node", "relayed"])
@pytest.mark.parametrize("per_node", [24, 40])
def test_random_kills_on_nodes_of_several_dispatchers_never_hang(monkeypatch, dispatch, per_node):
    """Nodes of 24 and 40 workers have two or three dispatchers each. A member lost or back
    regroups its node; a member that moved to another group while its old one still counted
    its chunk in flight once left that dispatcher answering the driver without it, and the
    driver dealt it empty batches for ever (3 of these 5 schedules hung, per_node and relayed)."""
    for seed in range(5):
        fault_script(seed, 2 * per_node, per_node, dispatch, monkeypatch)


@pytest.mark.parametrize("dispatch", ["direct", "per_node", "relayed"])
def test_a_stopped_worker_is_found_restarted_and_its_offspring_dealt_again(monkeypatch, dispatch):
    """SIGSTOP leaves a worker alive to Ray but silent: its heartbeat goes unanswered for
    workers.stall_s, the loop that deals to it restarts it and hands its chunk to another."""
    sim, p, made, lines = sim_pool(monkeypatch, 40, 20, dispatch, np.full(80, 1.0), "workers.stall_s=10")
    sim.at(0.5, "stop", made[7])
    generation(p, 80)
    assert [line for line in lines if "worker 7" in line and "no heartbeat" in line]
    assert 10.0 <= sim.now < 20.0  # found within the bound, not at the end of time


@pytest.mark.parametrize("dispatch", ["direct", "per_node"])
def test_a_long_episode_that_answers_its_heartbeats_is_never_cut(monkeypatch, dispatch):
    sim, p, made, lines = sim_pool(monkeypatch, 8, 8, dispatch, np.full(16, 1.0), "workers.stall_s=10", slow={3: 100.0})
    generation(p, 16)
    assert sim.now >= 100.0 and not [line for line in lines if "heartbeat" in line or "died" in line]


@pytest.mark.parametrize("dispatch", ["per_node", "relayed"])
def test_a_stopped_dispatcher_is_found_and_its_offspring_dealt_again(monkeypatch, dispatch):
    sim, p, made, lines = sim_pool(monkeypatch, 48, 24, dispatch, np.full(96, 1.0), "workers.stall_s=10")
    generation(p, 96)  # the dispatchers are made
    dispatcher = next(d for d in node_groups.NodeDispatcherActor.made if 5 in d.obj.members)
    sim.at(sim.now + 0.5, "stop", dispatcher)
    generation(p, 96, 1)
    assert [line for line in lines if "no heartbeat" in line and "dispatcher" in line or "relay" in line]


@pytest.mark.parametrize("dispatch", ["direct", "per_node"])
def test_a_generation_nobody_can_finish_ends_in_one_line(monkeypatch, dispatch):
    """Every worker killed and none back from its restart: after workers.stall_s the run ends
    with one line naming the generation, the offspring missing and since when."""
    sim, p, made, lines = sim_pool(
        monkeypatch, 4, 4, dispatch, np.full(8, 1.0), "workers.stall_s=10", restart_s=float("inf")
    )
    for w in made:
        sim.at(0.5, "kill", w)
    with pytest.raises(GenerationStalled, match=r"generation 0 cannot finish: 8 offspring \(0, 1, .*since"):
        generation(p, 8)


def test_one_script_of_faults_gives_the_same_results_through_every_way_of_dealing(monkeypatch):
    """The same generation and the same faults (two workers killed, one stopped, all rejoining)
    dealt directly, per node and through relays: the same scores, in offspring order, and the
    same workers lost; only who played what differs."""
    outcomes = {}
    for dispatch in ("direct", "per_node", "relayed"):
        durations = np.random.default_rng(5).lognormal(-1, 1, 192)
        sim, p, made, lines = sim_pool(monkeypatch, 48, 24, dispatch, durations, "workers.stall_s=5")
        sim.at(0.4, "kill", made[3])
        sim.at(0.6, "kill", made[30])
        sim.at(0.8, "stop", made[17])
        first = generation(p, 192)
        sim.now += 5.0
        second = generation(p, 192, 1)
        lost = sorted({w for w in range(48) for line in lines if line.startswith(f"worker {w} ")})
        outcomes[dispatch] = ([(s.id, s.ret) for s in first + second], lost)
        monkeypatch.undo()
    assert outcomes["direct"] == outcomes["per_node"] == outcomes["relayed"]
    assert outcomes["direct"][1] == [3, 17, 30]


@pytest.mark.parametrize("dispatch", ["direct", "per_node", "relayed"])
def test_a_chunk_past_workers_timeout_s_is_dealt_again_however_alive_its_worker(monkeypatch, dispatch):
    """workers.timeout_s caps a chunk: worker 9 answers its heartbeats but plays 50 times too
    slowly; past 3 s it is restarted and its chunk played by another, on a node of 24."""
    sim, p, made, lines = sim_pool(
        monkeypatch, 48, 24, dispatch, np.full(96, 0.5), "workers.timeout_s=3", slow={9: 50.0}
    )
    generation(p, 96)
    assert [line for line in lines if line.startswith("worker 9 exceeded workers.timeout_s = 3 s")], lines
    assert sim.now < 10.0
