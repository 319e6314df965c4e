"""Lockstep play under low-rank noise (es_ray.play.lockstep, es_ray.policies.lockstep_nets): an offspring's
outputs and episode do not depend on its slot or its companions, they match the offspring's
materialised network, and runs are identical whatever the number of workers and after resume."""

import json
import time

import gymnasium as gym
import numpy as np
import pytest
import torch

from es_ray.config import load_config
from es_ray.errors import ConfigError
from es_ray.optimizers.lowrank import LowRankLayout, LowRankNoise
from es_ray.optimizers.noise import Perturbation, make_table
from es_ray.optimizers.search import IsotropicSearch
from es_ray.play.lockstep import LockstepPlayer
from es_ray.play.protocol import Offspring
from es_ray.play.rollout import Evaluator
from es_ray.policies.networks import MLPPolicy, NaturePolicy
from es_ray.runtime.launch import run_training as train
from tests.helpers import assert_same_theta, bit_identity_runs, quiet, small_cartpole

SIGMA = 0.05


def nature_slots(k: int, rank: int):
    rng = np.random.default_rng(0)
    policy = NaturePolicy(4, 6)
    theta = policy.init_theta(rng)
    policy.set_flat(theta)
    policy.set_reference(rng.integers(0, 256, (16, 4, 84, 84), dtype=np.uint8))
    layout = LowRankLayout(policy.param_shapes(), rank)
    noise = LowRankNoise(make_table(500_000, seed=1), layout)
    perturbations = [Perturbation(int(i), s) for i, s in zip(noise.sample_indices(rng, k), [1, -1] * k, strict=False)]
    obs = rng.integers(0, 256, (k, 4, 84, 84), dtype=np.uint8)
    return policy, theta, layout, noise, perturbations, obs


def lockstep_outputs(policy, layout, noise, perturbations, obs) -> np.ndarray:
    net = policy.lockstep(len(perturbations), layout)
    net.set_theta(policy.get_flat())
    for k, p in enumerate(perturbations):
        net.load(k, p.sign * SIGMA, noise.slice(p.index) if p.sign else None)
    x = torch.from_numpy(obs.astype(np.float32)).contiguous(memory_format=torch.channels_last)
    return net.forward(x).numpy().copy()


# 10: configs/atari/qbert_lowrank.yaml; the others, other blockings of the kernels' rows and channels
@pytest.mark.unit
@pytest.mark.parametrize("slots,rank", [(4, 1), (4, 2), (10, 1), (3, 3), (7, 1), (16, 2)])
def test_nature_slot_outputs_ignore_position_and_companions(slots, rank):
    policy, theta, layout, noise, perturbations, obs = nature_slots(slots, rank)
    perturbations[min(3, slots - 1)] = Perturbation(0, 0)  # θ_t itself in a slot
    y = lockstep_outputs(policy, layout, noise, perturbations, obs)
    perm = list(np.random.default_rng(slots).permutation(slots))
    y_perm = lockstep_outputs(policy, layout, noise, [perturbations[j] for j in perm], obs[perm])
    assert np.array_equal(y_perm, y[perm])  # bit for bit, in any slot
    others = [Perturbation(int(i), 1) for i in noise.sample_indices(np.random.default_rng(9), slots - 1)]
    x_other = obs[::-1].copy()
    x_other[slots - 2] = obs[0]
    y_other = lockstep_outputs(policy, layout, noise, [*others[:-1], perturbations[0], others[-1]], x_other)
    assert np.array_equal(y_other[slots - 2], y[0])  # whatever the companions play, in another slot
    for k, p in enumerate(perturbations):  # and it is the offspring's own network
        alone = NaturePolicy(4, 6)
        alone.set_reference(policy.reference.numpy())
        noise.perturb(theta, p, SIGMA, alone.flat_numpy)
        alone.refresh()
        np.testing.assert_allclose(y[k], alone.forward_batch(obs[k : k + 1])[0], rtol=1e-4, atol=1e-5)


@pytest.mark.unit
@pytest.mark.parametrize(
    "slots,hidden,activation,rank",
    [(5, [16, 16], "tanh", 2), (5, [7, 13], "tanh", 1), (3, [8], "elu", 1), (9, [33, 5], "relu", 3)],
)
def test_mlp_slot_outputs_ignore_position_and_match_the_materialised_network(slots, hidden, activation, rank):
    rng = np.random.default_rng(2)

    def mlp():
        return MLPPolicy(5, gym.spaces.Box(-1, 1, (3,)), hidden, activation=activation, obs_norm=False)

    policy = mlp()
    theta = policy.init_theta(rng) + 0.1
    policy.set_flat(theta)
    layout = LowRankLayout(policy.param_shapes(), rank)
    noise = LowRankNoise(make_table(100_000, seed=2), layout)
    signs = [(1, -1)[k % 2] for k in range(slots - 1)] + [0]
    perturbations = [Perturbation(int(i), s) for i, s in zip(noise.sample_indices(rng, slots), signs, strict=True)]
    obs = (3 * rng.standard_normal((slots, 5))).astype(np.float32)

    def outputs(ps, x):
        net = policy.lockstep(len(ps), layout)
        net.set_theta(theta)
        for k, p in enumerate(ps):
            net.load(k, p.sign * SIGMA, noise.slice(p.index) if p.sign else None)
        return net.forward(torch.from_numpy(x)).numpy().copy()

    y = outputs(perturbations, obs)
    for seed in range(3):
        perm = list(np.random.default_rng(seed).permutation(slots))
        assert np.array_equal(outputs([perturbations[j] for j in perm], obs[perm]), y[perm])
    for k, p in enumerate(perturbations):
        alone = mlp()
        noise.perturb(theta, p, SIGMA, alone.flat_numpy)
        np.testing.assert_allclose(y[k], alone.outputs(obs[k]), rtol=1e-5, atol=1e-6)


def chunk_scores(config, order):
    evaluator = Evaluator(config, make_table(1_000_000, seed=0))
    rng = np.random.default_rng(3)
    if evaluator.policy.state_names:
        evaluator.set_state(evaluator.policy.initial_state(evaluator.env, rng))
    search = IsotropicSearch(evaluator.policy.init_theta(rng), config.optimizer.params.sigma)
    indices = evaluator.noise.sample_indices(rng, 5)
    offspring = [Offspring(k, Perturbation(int(indices[k]), (-1) ** k), 50 + k) for k in range(5)]
    scores = evaluator.play_chunk(search, [offspring[j] for j in order], behaviour="final_obs")
    statistic = {s.id: {k: v.tolist() for k, v in (s.statistic or {}).items()} for s in scores}
    return {s.id: (s.ret, s.steps, s.frames, s.behaviour.tobytes(), json.dumps(statistic[s.id])) for s in scores}


@pytest.mark.parametrize(
    "sets",
    [
        ["env.id=CartPole-v1", "policy.hidden=[8]", "optimizer.sigma=0.5"],
        # Box actions, observation statistics and action noise: each slot records its own episode
        [
            "env.id=Pendulum-v1",
            "policy.name=linear",
            "policy.action_noise=0.1",
            "policy.obs_norm_prob=0.5",
            "optimizer.sigma=0.5",
            "env.max_episode_steps=60",
        ],
        [
            "env.id=ALE/Pong-v5",
            "policy.name=nature",
            "env.max_episode_steps=40",
            "policy.reference_size=8",
            "policy.reference_prob=0.3",
            "optimizer.sigma=0.05",
        ],
    ],
    ids=["cartpole", "pendulum_obs_norm", "pong"],
)
def test_an_episode_does_not_depend_on_its_slot(sets):
    config = load_config(None, [*sets, "optimizer.noise=lowrank", "workers.lockstep=3"])
    first = chunk_scores(config, [0, 1, 2, 3, 4])
    assert chunk_scores(config, [3, 0, 4, 2, 1]) == first  # other slots, other companions, other order
    assert len({last for _, _, _, last, _ in first.values()}) > 1  # the offspring play differently


def lockstep_cartpole(strategy: str, workers: int, generations: int):
    sets = [f"optimizer.name={strategy}", "optimizer.lam=12", "optimizer.sigma=0.1", "optimizer.noise=lowrank"]
    sets += ["optimizer.mu=4"] if strategy == "canonical" else []
    return small_cartpole(sets, workers, generations, "workers.lockstep=4", "workers.chunk_size=5")


@pytest.mark.slow
@pytest.mark.parametrize("strategy", ["canonical", "openai"])
def test_lockstep_runs_are_worker_count_independent_and_resume(kept_actors, tmp_path, strategy):
    silent = dict(echo=quiet, actors=kept_actors)
    bit_identity_runs(
        lambda out, n, gens, resume: train(lockstep_cartpole(strategy, n, gens), out, resume=resume, **silent),
        tmp_path,
        workers=(1, 2, 3),
        generations=4,
        stop_after=2,
        stop_on=2,
        resume_on=3,
    )
    rows = [json.loads(line) for line in (tmp_path / "w1" / "metrics.jsonl").read_text().splitlines()]
    assert all(r["episodes"] == 12 for r in rows) and rows[-1]["theta_norm"] != rows[0]["theta_norm"]


@pytest.mark.unit
def test_lockstep_needs_lowrank_noise():
    with pytest.raises(ConfigError, match="workers.lockstep"):
        load_config(None, ["workers.lockstep=4"])
    with pytest.raises(ConfigError, match="workers.lockstep"):
        load_config(None, ["optimizer.noise=lowrank", "workers.lockstep=0"])
    assert load_config(None, ["optimizer.noise=lowrank", "workers.lockstep=4"]).workers.lockstep == 4


@pytest.mark.slow
def test_atari_lockstep_run_is_worker_count_independent(kept_actors, tmp_path):
    sets = [
        "env.id=ALE/Pong-v5",
        "policy.name=nature",
        "env.max_episode_steps=60",
        "policy.reference_size=16",
        "policy.reference_prob=0.3",
        "optimizer.lam=6",
        "optimizer.mu=2",
        "optimizer.sigma=0.05",
        "optimizer.noise=lowrank",
        "workers.lockstep=3",
        "noise.size=2000000",
        "stop.generations=2",
        "stop.eval_return=null",
        "eval.episodes=1",
    ]
    for n in (1, 2):
        train(load_config(None, [*sets, f"workers.num={n}"]), tmp_path / f"w{n}", echo=quiet, actors=kept_actors)
    assert_same_theta(tmp_path / "w1", tmp_path / "w2")


class SlowReset(gym.Wrapper):
    """A reset that takes RESET_S, as an Atari ROM reload does; steps stay instant."""

    RESET_S = 0.02

    def reset(self, **kwargs):
        time.sleep(self.RESET_S)
        return self.env.reset(**kwargs)


@pytest.mark.unit
def test_lockstep_split_counts_an_entering_offspring_apart_from_the_emulator():
    config = load_config(None, ["env.id=CartPole-v1", "policy.hidden=[8]", "optimizer.noise=lowrank"])
    evaluator = Evaluator(config, make_table(100_000, seed=0))
    rng = np.random.default_rng(0)
    player = LockstepPlayer(
        evaluator.policy,
        evaluator.noise,
        2,
        lambda: SlowReset(gym.make("CartPole-v1", max_episode_steps=5)),
        lambda env, steps: steps,
    )
    search = IsotropicSearch(evaluator.policy.init_theta(rng), 0.1)
    indices = evaluator.noise.sample_indices(rng, 6)
    offspring = [Offspring(k, Perturbation(int(indices[k]), 1), 10 + k) for k in range(6)]
    scores = player.play(search, offspring, training=True)
    assert [s.id for s in scores] == list(range(6))
    split = player.take_timings()
    # 6 resets, 4 of them while the other slot plays: none of them is emulator time
    assert split["reset"] >= 6 * SlowReset.RESET_S
    assert split["entering"] >= split["reset"] + split["reference"]
    assert split["emulator"] < 2 * SlowReset.RESET_S
    assert split["slot_steps"] == sum(s.steps for s in scores)
