"""The policy-state channel and observation normalisation, its accumulated user."""

import json
import shutil

import gymnasium as gym
import numpy as np
import pytest

from es_ray.config import PolicyConfig, load_config
from es_ray.play.rollout import Evaluator
from es_ray.policies import obs_norm
from es_ray.policies import state as policy_state
from es_ray.policies.networks import make_policy
from es_ray.policies.obs_norm import CLIP, MIN_VAR, Moments, ObservationStatistic
from es_ray.runs import checkpoint as ckpt
from es_ray.runs.policy_source import load_source
from es_ray.runtime.launch import run_training as train
from es_ray.seeding import TRAIN_EPISODE, episode_seed
from tests.helpers import assert_same_theta, quiet

QUIET = {"echo": quiet}


def obs_norm_run(*sets):
    base = [
        "env.id=Pendulum-v1",  # Box observations and actions: observation normalisation is on by default
        "env.max_episode_steps=60",
        "optimizer.lam=8",
        "optimizer.mu=3",
        "workers.chunk_size=1",
        "noise.size=1000000",
        "stop.generations=3",
        "stop.eval_return=null",
        "eval.episodes=1",
        "eval.num_cpus=0",
        "policy.hidden=[8]",
        "policy.obs_norm_prob=0.3",
        "checkpoint.every=1",
        "checkpoint.keep=null",
    ]
    return load_config(None, base + list(sets))


# ---------------------------------------------------------------- the moments and their merge


@pytest.mark.unit
def test_pairwise_merge_equals_numpy_on_the_concatenation_even_far_from_zero():
    rng = np.random.default_rng(0)
    # A large offset and a small spread: sum and sum of squares would lose every digit here.
    chunks = [1e6 + rng.standard_normal((int(n), 3)) * [1e-3, 1.0, 10.0] for n in rng.integers(1, 40, size=25)]
    total = Moments.of(chunks[0])
    for c in chunks[1:]:
        total = total.merge(Moments.of(c))
    x = np.concatenate(chunks)
    assert total.count == len(x)
    np.testing.assert_allclose(total.mean, x.mean(axis=0), rtol=1e-14)
    np.testing.assert_allclose(total.m2 / total.count, x.var(axis=0), rtol=1e-8)
    naive = (x * x).mean(axis=0) - x.mean(axis=0) ** 2
    assert abs(naive[0] - x.var(axis=0)[0]) > 1e-3 * x.var(axis=0)[0]  # what the merge avoids
    empty = Moments(0.0, np.zeros(3), np.zeros(3))
    assert empty.merge(total) is total and total.merge(empty) is total


@pytest.mark.unit
def test_an_episode_keeps_the_same_steps_wherever_it_is_played():
    stat = ObservationStatistic(0.25)
    obs = np.random.default_rng(1).standard_normal((400, 2))
    a, b, other = stat.recorder(7), stat.recorder(7), stat.recorder(8)
    for o in obs:
        a.observe(o), b.observe(o), other.observe(o)
    ra, rb, rother = a.result(), b.result(), other.result()
    assert policy_state.same_state(ra, rb) and not policy_state.same_state(ra, rother)
    assert 60 < ra["obs_count"] < 140  # about a quarter of 400
    assert ObservationStatistic(1e-9).recorder(3).result() is None  # kept nothing: adds nothing


@pytest.mark.unit
def test_mlp_normalises_and_clips_by_the_installed_moments():
    box = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
    policy = make_policy(PolicyConfig(hidden=[4]), box, box)
    assert policy.obs_norm and policy.state_names  # on by default for Box observations and actions
    assert not make_policy(PolicyConfig(hidden=[4], obs_norm=False), box, box).state_names
    assert not make_policy(PolicyConfig(hidden=[4]), box, gym.spaces.Discrete(2)).obs_norm
    with pytest.raises(ValueError, match="needs policy state"):
        policy.set_state({})
    state = Moments(10.0, np.array([1.0, -2.0, 0.5]), np.array([40.0, 1e-4, 2.5])).as_state()
    policy.set_state(state)
    obs = np.array([3.0, -2.0005, 100.0])
    std = np.sqrt(np.maximum(state["obs_m2"] / 10.0, MIN_VAR))  # 2, 0.1 (the floor), 0.5
    np.testing.assert_allclose(policy.normalise(obs), [1.0, -0.005, CLIP], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(std, [2.0, 0.1, 0.5])


# ---------------------------------------------------------------- the channel through a run


@pytest.mark.slow
def test_observation_moments_are_those_of_the_kept_steps_and_identical_across_workers(kept_actors, tmp_path):
    runs = {}
    for n in (1, 2, 3):
        train(obs_norm_run(f"workers.num={n}"), tmp_path / f"w{n}", **QUIET, actors=kept_actors)
        runs[n] = (
            np.load(tmp_path / f"w{n}" / "theta.npy"),
            policy_state.load(tmp_path / f"w{n}" / policy_state.STATE_FILE),
        )
    theta, state = runs[1]
    assert_same_theta(*(tmp_path / f"w{n}" for n in (1, 2, 3)))
    for n in (2, 3):
        assert policy_state.same_state(runs[n][1], state)
    assert state["obs_count"] > 0 and np.all(state["obs_m2"] > 0)

    # Step by step, in this process: generation 0's offspring with the initial state, every
    # observation the policy acted on, kept where the episode's own draws say so.
    config = obs_norm_run("workers.num=1")
    first = ckpt.load(tmp_path / "w1" / "checkpoints" / "gen_000001")
    evaluator = Evaluator(config, None)
    evaluator.set_state(evaluator.policy.initial_state(None, None))  # mean 0, std 1: generation 0's
    from es_ray.optimizers import make_optimizer
    from es_ray.optimizers.noise import NoiseTable, make_table
    from es_ray.seeding import INIT, NOISE_INDICES, stream

    theta0 = evaluator.policy.init_theta(stream(config.seed, INIT))
    noise = NoiseTable(make_table(config.noise.size, config.seed), evaluator.policy.num_params)
    opt = make_optimizer(config.optimizer, theta0, noise)
    kept = []
    for k, p in enumerate(opt.ask(stream(config.seed, NOISE_INDICES))):
        opt.search_state().write(noise, p, out=evaluator.policy.flat_numpy)
        env, rng = evaluator.env, np.random.default_rng([0x0B5, episode_seed(config.seed, TRAIN_EPISODE, 0, k)])
        obs, _ = env.reset(seed=episode_seed(config.seed, TRAIN_EPISODE, 0, k))
        while True:
            if rng.random() < config.policy.obs_norm_prob:
                kept.append(obs.astype(np.float64))
            obs, _, terminated, truncated, _ = env.step(evaluator.policy.act(obs))
            if terminated or truncated:
                break
    x = np.stack(kept)
    assert first.policy_state["obs_count"] == len(x)
    np.testing.assert_allclose(first.policy_state["obs_mean"], x.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(first.policy_state["obs_m2"], ((x - x.mean(axis=0)) ** 2).sum(axis=0), rtol=1e-10)


@pytest.mark.slow
def test_observation_moments_resume_bit_identically_and_reach_evaluate(kept_actors, tmp_path):
    full, part = tmp_path / "full", tmp_path / "part"
    train(obs_norm_run("workers.num=2", "stop.generations=4"), full, **QUIET, actors=kept_actors)
    train(obs_norm_run("workers.num=2", "stop.generations=2"), part, **QUIET, actors=kept_actors)
    train(obs_norm_run("workers.num=1", "stop.generations=4"), part, resume=True, **QUIET, actors=kept_actors)
    kept_actors.end()  # the evaluation below starts workers of its own: all the CPUs free
    assert_same_theta(full, part)
    final = policy_state.load(full / policy_state.STATE_FILE)
    assert policy_state.same_state(policy_state.load(part / policy_state.STATE_FILE), final)
    last = ckpt.load(full / "checkpoints" / "gen_000004")
    assert policy_state.same_state(last.policy_state, final)
    manifest = json.loads((full / "checkpoints" / "gen_000004" / ckpt.MANIFEST).read_text())
    assert manifest["policy_state"] == policy_state.describe(final)
    # Each generation's moments differ from the last: they are accumulated, not fixed.
    second = ckpt.load(full / "checkpoints" / "gen_000002").policy_state
    assert second["obs_count"] < final["obs_count"]

    # es_ray.evaluate plays θ with the stored moments: the same returns as in this process.
    from es_ray.commands.evaluate import evaluate_parallel

    source = load_source(full)
    assert policy_state.same_state(source.policy_state, final)
    scores = evaluate_parallel(source.config, source.theta, source.policy_state, 2, seed=5, num_workers=2)
    here = Evaluator(source.config, None, final)
    from es_ray.seeding import EVALUATE

    assert [s.ret for s in scores] == [
        here.score_theta(source.theta, episode_seed(5, EVALUATE, 0, k)).ret for k in (0, 1)
    ]
    assert all(s.statistic is None for s in scores)  # evaluation episodes never record
    without = Evaluator(source.config, None, obs_norm.initial_state(final["obs_mean"].shape))
    assert without.score_theta(source.theta, episode_seed(5, EVALUATE, 0, 0)).ret != scores[0].ret


@pytest.mark.unit
def test_a_policy_with_state_cannot_play_before_it_has_one():
    config = obs_norm_run()
    evaluator = Evaluator(config, None)
    with pytest.raises(ValueError, match="needs its policy state"):
        evaluator.score_theta(np.zeros(evaluator.policy.num_params, np.float32), 0)


# ---------------------------------------------------------------- files of older runs


@pytest.mark.unit
def test_checkpoints_and_run_directories_from_before_the_channel_still_load(tmp_path):
    reference = np.arange(2 * 4 * 84 * 84, dtype=np.uint8).reshape(2, 4, 84, 84)
    config = load_config(None, ["env.id=ALE/Pong-v5"])
    theta = np.zeros(5, np.float32)
    path = ckpt.save(
        tmp_path, ckpt.Checkpoint(1, 2, 3, 4.0, theta, {"t": theta}, {"s": 1}, config, {"reference_batch": reference})
    )
    assert ckpt.load(path).policy_state["reference_batch"].tobytes() == reference.tobytes()
    # Rewrite it as an es_ray of before the channel wrote it: reference_batch.npy, reference_shape.
    (path / policy_state.STATE_FILE).unlink()
    np.save(path / "reference_batch.npy", reference)
    manifest = json.loads((path / ckpt.MANIFEST).read_text())
    del manifest["files"][policy_state.STATE_FILE], manifest["policy_state"]
    manifest["files"]["reference_batch.npy"] = {"sha256": ckpt._sha256(path / "reference_batch.npy"), "bytes": 0}
    manifest["reference_shape"] = list(reference.shape)
    (path / ckpt.MANIFEST).write_text(json.dumps(manifest))
    old = ckpt.load(path)
    assert list(old.policy_state) == ["reference_batch"]
    assert old.policy_state["reference_batch"].tobytes() == reference.tobytes()
    run = tmp_path / "run"
    run.mkdir()
    shutil.copy(path / "reference_batch.npy", run / "reference_batch.npy")
    assert policy_state.load_run_state(run)["reference_batch"].tobytes() == reference.tobytes()
    assert policy_state.load_run_state(tmp_path / "nothing") == {}


@pytest.mark.unit
def test_the_merge_order_matters_so_the_driver_fixes_it():
    """Floating-point merges in another order differ in the last bits: hence offspring order
    (es_ray.runtime.pool.dispatch returns scores in it), never arrival order."""
    stat = ObservationStatistic(1.0)
    rng = np.random.default_rng(2)
    episodes = [Moments.of(1e3 + rng.standard_normal((int(n), 2))).as_state() for n in rng.integers(1, 9, 12)]

    class Scored:
        def __init__(self, statistic):
            self.statistic = statistic

    start = obs_norm.initial_state((2,))
    forward = policy_state.advance(stat, start, [Scored(e) for e in episodes])
    backward = policy_state.advance(stat, start, [Scored(e) for e in reversed(episodes)])
    np.testing.assert_allclose(forward["obs_mean"], backward["obs_mean"], rtol=1e-13)
    assert not policy_state.same_state(forward, backward)
    assert policy_state.advance(None, start, [Scored(e) for e in episodes]) is start  # accumulates nothing
    assert policy_state.advance(stat, start, [Scored(None)]) is start  # no episode kept a step
