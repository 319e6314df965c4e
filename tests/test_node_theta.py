"""θ never broadcast (`workers.theta: node`): the node dispatchers hold θ and move it by the
driver's step plan.

In the fast tier: for every strategy that has `plan` and `apply`, a copy made from the driver's
state and moved by its plans holds the same θ and state, to the bit, as the strategy told
the scores, for the noise table, counters and low-rank noise; a plan is a few numbers per
offspring; a plan of another generation is refused; the config says which strategies qualify.
With Ray: on 4 `cluster_utils` nodes θ equals one worker's whose driver puts θ_t (Canonical ES
and OpenAI ES, and after a resume); a node's object store holds θ_t once (the state its copy was
made from gone), and a node whose θ differs from the driver's stops the run.
"""

import dataclasses
import json
import time

import numpy as np
import pytest

from es_ray.config import load_config
from es_ray.errors import ConfigError
from es_ray.optimizers import make_optimizer
from es_ray.optimizers.counter_noise import CounterNoise
from es_ray.optimizers.lowrank import LowRankLayout, LowRankNoise
from es_ray.optimizers.noise import NoiseTable, make_table
from es_ray.optimizers.replica import PlanOutOfOrder, Replica, ReplicaState, theta_checksum
from es_ray.registry import STRATEGIES
from tests.helpers import assert_same_theta, quiet, small_cartpole_overrides
from tests.test_dispatch import STRATEGIES as STRATEGY_SETS
from tests.test_dispatch import _four_nodes, _one_worker_runs, _run

SHAPES = [(6, 5), (5,), (5, 3), (3,)]  # a small network's parameter arrays
DIM = sum(int(np.prod(s)) for s in SHAPES)
TABLE = make_table(20_000, seed=3)

CASES = {
    "canonical, CSA": ["optimizer.name=canonical", "optimizer.lam=12", "optimizer.mu=4", "optimizer.csa=true"],
    "openai, adam": ["optimizer.name=openai", "optimizer.lam=12", "optimizer.weight_decay=0.01"],
    "openai, sgd": ["optimizer.name=openai", "optimizer.lam=12", "optimizer.step=sgd"],
    "ars": ["optimizer.name=ars", "optimizer.lam=12", "optimizer.top=3", "policy.obs_norm=true"],
}
NOISES = {
    "table": lambda cfg: NoiseTable(TABLE, DIM),
    "counter": lambda cfg: CounterNoise(11, SHAPES),
    "lowrank": lambda cfg: LowRankNoise(TABLE, LowRankLayout(SHAPES, 2)),
}


def _strategy(sets, noise):
    cfg = load_config(None, sets).optimizer
    theta0 = np.random.default_rng(0).standard_normal(DIM).astype(np.float32)
    return make_optimizer(cfg, theta0, NOISES[noise](cfg))


def _equal_states(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(np.asarray(a[k]), np.asarray(b[k])) for k in a)


@pytest.mark.unit
@pytest.mark.parametrize("noise", list(NOISES))
@pytest.mark.parametrize("case", list(CASES))
def test_a_copy_moved_by_the_plans_holds_the_strategys_theta_and_state_to_the_bit(case, noise):
    told, planner = _strategy(CASES[case], noise), _strategy(CASES[case], noise)
    replica = None
    rng_a, rng_b, scores_rng = np.random.default_rng(1), np.random.default_rng(1), np.random.default_rng(2)
    for gen in range(6):
        if gen == 2:  # made mid-run from the planner's state, as a dispatcher of a new node is:
            # the state sent less θ, θ as the mean of the stored search state, kept from there
            sent = ReplicaState.of(planner, gen, SHAPES).without_theta()
            assert "theta" not in sent.optimizer and "theta" in planner.state_dict()
            stored = _stored(planner.search_state())
            replica = Replica(_strategy(CASES[case], noise), sent.with_theta(stored.mean))
            assert replica.checksum == theta_checksum(planner.theta)
            replica.keep(stored)
            assert replica.opt.theta is stored.mean
        offspring = told.ask(rng_a)
        assert offspring == planner.ask(rng_b)
        scores = scores_rng.standard_normal(len(offspring))
        if gen == 3:
            scores[:] = 1.0  # every return ties (ARS: no step)
        told.tell(offspring, scores)
        before = planner.theta.copy()
        plan = planner.plan(offspring, scores, gen)
        assert np.array_equal(planner.theta, before)  # a plan moves nothing
        planner.apply(plan)
        if replica is not None:
            checksum = replica.apply(plan)
            assert checksum == theta_checksum(told.theta)
            assert np.array_equal(replica.opt.theta, told.theta)
            assert _equal_states(replica.opt.state_dict(), told.state_dict())
            if gen % 2:  # θ held as a dispatcher holds it: the read-only copy read back from its store
                stored = _stored(replica.search_state())
                replica.keep(stored)
                assert replica.opt.theta is stored.mean and replica.checksum == checksum
        assert np.array_equal(planner.theta, told.theta)
        assert _equal_states(planner.state_dict(), told.state_dict())
    with pytest.raises(PlanOutOfOrder, match="generation 0"):
        replica.apply(planner.plan(offspring, scores, 0))


def _stored(search):
    """`search` as ray.get gives it back from the object store: its θ a read-only array."""
    mean = search.mean.copy()
    mean.flags.writeable = False
    return dataclasses.replace(search, mean=mean)


@pytest.mark.unit
def test_a_replica_keeps_only_its_own_theta_from_the_store():
    replica = Replica(
        _strategy(CASES["canonical, CSA"], "table"),
        ReplicaState.of(_strategy(CASES["canonical, CSA"], "table"), 0, SHAPES),
    )
    other = _stored(replica.search_state())
    other.mean.flags.writeable = True
    other.mean[3] += np.float32(1e-3)
    other.mean.flags.writeable = False
    with pytest.raises(ValueError, match="not this replica"):
        replica.keep(other)
    stored = _stored(replica.search_state())
    replica.keep(stored)
    before = stored.mean.copy()
    offspring = replica.opt.ask(np.random.default_rng(0))
    replica.apply(replica.opt.plan(offspring, np.arange(len(offspring), dtype=float), 0))
    assert np.array_equal(stored.mean, before) and not np.array_equal(replica.opt.theta, before)


@pytest.mark.unit
def test_a_state_sent_without_theta_sends_an_all_zero_array_as_its_shape():
    """Canonical ES without CSA keeps a path of zeros as large as θ: it crosses as its shape
    (a θ of zeros in the store otherwise), and comes back equal; a path that moved is sent."""
    from es_ray.optimizers.replica import Zeros

    opt = _strategy(["optimizer.name=canonical", "optimizer.lam=12", "optimizer.mu=4"], "table")
    sent = ReplicaState.of(opt, 0, SHAPES).without_theta()
    assert "theta" not in sent.optimizer
    assert sent.optimizer["path"] == Zeros((DIM,), opt.path.dtype.str)
    back = sent.with_theta(opt.theta)
    assert back.optimizer["path"].shape == opt.path.shape and not back.optimizer["path"].any()
    assert back.optimizer["path"].dtype == opt.path.dtype
    replica = Replica(_strategy(["optimizer.name=canonical", "optimizer.lam=12", "optimizer.mu=4"], "table"), back)
    assert replica.checksum == theta_checksum(opt.theta)

    moved = _strategy(CASES["canonical, CSA"], "table")
    offspring = moved.ask(np.random.default_rng(0))
    moved.tell(offspring, np.arange(len(offspring), dtype=float))
    assert moved.path.any()
    kept = ReplicaState.of(moved, 1, SHAPES).without_theta().optimizer["path"]
    assert isinstance(kept, np.ndarray) and np.array_equal(kept, moved.path)


@pytest.mark.unit
def test_a_plan_is_a_few_numbers_per_offspring_whatever_the_size_of_theta():
    big = [(1000, 1000)]
    for sets in CASES.values():
        cfg = load_config(None, sets).optimizer
        opt = make_optimizer(cfg, np.zeros(10**6, np.float32), CounterNoise(0, big))
        offspring = opt.ask(np.random.default_rng(0))
        plan = opt.plan(offspring, np.arange(len(offspring), dtype=float), 0)
        assert plan.indices.size <= len(offspring) and plan.nbytes <= 16 * len(offspring) + 16


@pytest.mark.unit
def test_theta_checksum_is_of_the_bits():
    theta = np.random.default_rng(0).standard_normal(1000).astype(np.float32)
    other = theta.copy()
    assert theta_checksum(theta) == theta_checksum(other)
    other.view(np.uint32)[500] ^= 1  # the last bit of one entry
    assert theta_checksum(theta) != theta_checksum(other)
    assert theta_checksum(np.float32([0.0])) != theta_checksum(np.float32([-0.0]))


@pytest.mark.unit
def test_the_config_names_the_strategies_that_can_hold_theta_on_the_nodes():
    assert {n for n in STRATEGIES.names() if STRATEGIES.get(n).replicable()} >= {"canonical", "openai", "ars"}
    assert not STRATEGIES.get("sep_cma_es").replicable() and not STRATEGIES.get("ga").replicable()
    assert load_config(None, ["workers.theta=node", "optimizer.name=openai"]).workers.theta == "node"
    with pytest.raises(ConfigError, match=r"workers.theta: node with strategy sep_cma_es.*canonical, openai"):
        load_config(None, ["workers.theta=node", "optimizer.name=sep_cma_es"])
    with pytest.raises(ConfigError, match="workers.dispatch: direct"):
        load_config(None, ["workers.theta=node", "workers.dispatch=direct"])
    with pytest.raises(ConfigError, match="workers.theta"):
        load_config(None, ["workers.theta=everywhere"])


@pytest.mark.slow
def test_theta_held_on_four_nodes_equals_one_workers_whose_driver_puts_it(no_ray, tmp_path):
    import ray

    base = {**small_cartpole_overrides(3), "checkpoint.every": None, "workers.chunk_size": None}
    alone = _one_worker_runs(base, tmp_path)
    cluster, _ = _four_nodes()
    try:
        for name, sets in STRATEGY_SETS.items():
            run = _run({**base, **sets, "workers.num": 7, "workers.theta": "node"}, tmp_path / name, cluster.address)
            info = json.loads((run.path / "run.json").read_text())
            assert len({w["node_id"] for w in info["workers"]}) == 4, name
            assert_same_theta(run, alone[name])
            # the evaluation worker played θ_t as a node held it: the same returns
            assert [r["eval_return"] for r in run.metrics] == [r["eval_return"] for r in alone[name].metrics]
        # stopped after one generation and resumed: the dispatchers start from the checkpoint's θ
        # and Adam moments
        sets = {**base, **STRATEGY_SETS["openai"], "workers.num": 7, "workers.theta": "node"}
        part = tmp_path / "openai-resumed"
        _run({**sets, "stop.generations": 1}, part, cluster.address)
        resumed = _run({"stop.generations": 3}, part, cluster.address, resume=True)
        assert_same_theta(resumed, alone["openai"])
        # the run evaluates as any other (its evaluation workers get θ from the caller)
        from es_ray.api import evaluate

        try:
            scores = evaluate(part, episodes=2, workers=2, address=cluster.address, echo=quiet)
        finally:
            ray.shutdown()
        assert len(scores["returns"]) == 2
    finally:
        cluster.shutdown()


def _store_bytes_used(at_least: int, at_most: int, wait_s: float = 10.0) -> int:
    """The bytes of the objects alive in this (one-node) Ray's object store, as Ray counts them,
    once they are between `at_least` and `at_most` or after `wait_s`: Ray deletes the objects no
    one holds a little after their last reference goes, and a node dispatcher lets θ_g go before
    it puts θ_{g+1}, so for a moment after a step the store may hold less than one θ."""
    import ray
    from ray._private.internal_api import node_stats

    (node,) = ray.nodes()
    deadline = time.monotonic() + wait_s
    while True:
        stats = node_stats(node["NodeManagerAddress"], node["NodeManagerPort"], include_memory_info=False)
        used = stats.store_stats.object_store_bytes_used
        if at_least <= used <= at_most or time.monotonic() > deadline:
            return used
        time.sleep(0.2)


@pytest.mark.slow
def test_the_node_stores_theta_once_and_a_node_whose_theta_is_not_the_drivers_stops_the_run(no_ray, tmp_path):
    import ray

    from es_ray.runtime.node_groups import ReplicaDiverged
    from es_ray.runtime.training import Training

    dim = 2_000_000  # 8 MB of θ: far above every other object of the run
    sets = [
        "objective.function=es_ray.objectives:sphere",
        f"objective.dim={dim}",
        "optimizer.name=openai",  # its state is θ and Adam's two moments
        "optimizer.lam=8",
        "workers.num=2",
        "workers.theta=node",
        "eval.episodes=0",
        "noise.source=counter",
        "checkpoint.every=null",
        "stop.generations=5",
    ]
    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level="ERROR")
    try:
        run = Training(load_config(None, sets), str(tmp_path / "run"))
        try:
            run.start(None)
            for _ in range(2):  # after each, the node holds θ_t, and the state it was made from is gone
                run.step()
                assert 4 * dim <= _store_bytes_used(4 * dim, int(1.25 * 4 * dim)) <= 1.25 * 4 * dim
            run.opt.theta.view(np.uint32)[7] ^= 1  # one bit of the driver's θ_2
            with pytest.raises(ReplicaDiverged, match=r"holds θ_2 with checksum"):
                run.step()
        finally:
            run.close()
    finally:
        ray.shutdown()


@pytest.mark.slow
def test_the_node_stores_theta_once_when_worker_0_made_the_policy(no_ray, tmp_path):
    """A policy's θ₀ comes from training worker 0 (PolicyFacts): once the driver's strategy holds
    it, neither worker 0's copy nor the driver's stays in the store."""
    import ray

    from es_ray.policies.causal_lm import make_random_model
    from es_ray.runtime.training import Training

    model = make_random_model(tmp_path / "model", seed=0, n_embd=64, n_layer=2)
    sets = {
        "llm.model": str(model),
        "llm.problems": 1,
        "llm.max_new_tokens": 2,
        "optimizer.name": "canonical",
        "optimizer.lam": 4,
        "optimizer.mu": 2,
        "noise.source": "counter",
        "workers.num": 2,
        "workers.theta": "node",
        "eval.episodes": 0,
        "checkpoint.every": None,
        "stop.generations": 3,
    }
    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level="ERROR")
    try:
        run = Training(load_config(None, [f"{k}={json.dumps(v)}" for k, v in sets.items()]), str(tmp_path / "run"))
        try:
            run.start(None)
            theta_bytes = 4 * run.opt.theta.size
            for _ in range(2):
                run.step()
                assert theta_bytes <= _store_bytes_used(theta_bytes, int(1.25 * theta_bytes)) <= 1.25 * theta_bytes
        finally:
            run.close()
    finally:
        ray.shutdown()
