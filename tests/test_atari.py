"""The paper's Atari pipeline and the Nature network with virtual batch norm."""

import json
from collections import deque
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from es_ray.config import EnvConfig, PolicyConfig, load_config
from es_ray.envs.make import make_env
from es_ray.play.rollout import Evaluator
from es_ray.policies.networks import NaturePolicy, collect_reference_batch, make_policy
from es_ray.seeding import EVAL_EPISODE, INIT, REFERENCE, episode_seed, stream
from tests.helpers import assert_same_theta, quiet

ROOT = Path(__file__).resolve().parents[1]


POWER_ON = 2024  # env.power_on_seed of the snapshot cases


def raw_atari(env_id, seed, reset="reload"):
    """gymnasium's AtariEnv, one emulator frame per call, at the start of episode `seed`: only
    for the ROM, the seeds and the ALE handle; everything the pipelines do on top is written out
    by hand below. `reload`: the ROM loaded with the episode's seed. `snapshot`: loaded once with
    POWER_ON, one NOOP frame, the whole state cloned; then 600 random frames played (a previous
    episode), the clone restored and the generator the no-ops come from seeded as
    AtariEnv.seed_game seeds it. Returns the env, ALE, the action set and the function that
    starts the episode again (a game over during the no-ops)."""
    import ale_py
    from gymnasium.utils import seeding

    gym.register_envs(ale_py)
    atari = gym.make(env_id, frameskip=1, repeat_action_probability=0.0).unwrapped
    if reset == "reload":

        def start():
            atari.reset(seed=seed)

    else:
        atari.reset(seed=POWER_ON)
        atari.ale.act(atari._action_set[0], 1.0)
        clone = atari.ale.cloneState(include_rng=True)
        rng = np.random.default_rng(seed + 1)
        for _ in range(600):
            atari.ale.act(atari._action_set[int(rng.integers(len(atari._action_set)))], 1.0)

        def start():
            atari.ale.restoreState(clone)
            np_seed = np.random.SeedSequence(seed).generate_state(n_words=2)[0]
            atari._np_random, _ = seeding.np_random(int(np_seed))

    start()
    return atari, atari.ale, atari._action_set, start


def atari_preprocessing_by_hand(env_id, seed, actions, skip, noop_max=30, reset="reload"):
    """gymnasium's AtariPreprocessing(noop_max, frame_skip=skip, screen_size=84, grayscale) and a
    4-frame stack, step by step on the emulator: grayscale screens of the last two frames of
    each step (stale on an early stop, the max kept in place), INTER_AREA to 84×84.
    Yields (stack, reward, terminated, truncated), the reset first."""
    import cv2

    atari, ale, action_set, start = raw_atari(env_id, seed, reset)
    for _ in range(int(atari.np_random.integers(1, noop_max + 1))):
        ale.act(action_set[0], 1.0)
        if ale.game_over():
            start()
    newest, older = ale.getScreenGrayscale().copy(), np.zeros((210, 160), np.uint8)

    def observe():
        np.maximum(newest, older, out=newest)
        return cv2.resize(newest, (84, 84), interpolation=cv2.INTER_AREA)

    frames = [observe()] * 4
    yield np.stack(frames), 0.0, False, False
    for a in actions:
        reward = 0.0
        for t in range(skip):
            reward += ale.act(action_set[a], 1.0)
            terminated, truncated = ale.game_over(with_truncation=False), ale.game_truncated()
            if terminated or truncated:
                break
            if t == skip - 2:
                older[:] = ale.getScreenGrayscale()
            elif t == skip - 1:
                newest[:] = ale.getScreenGrayscale()
        frames = frames[1:] + [observe()]
        yield np.stack(frames), reward, terminated, truncated
        if terminated or truncated:
            return


def published_code_by_hand(env_id, seed, actions, skip, noop_max=30, reset="reload"):
    """The paper's `wrap_dqn` (NoopResetEnv → MaxAndSkipEnv → FireResetEnvLife → ProcessFrame84 →
    FrameStack(4)), step by step on the emulator, with the life count seen starting at 0 in
    each episode. Yields (stack, reward, terminated, truncated, frames), the reset first."""
    import cv2

    atari, ale, action_set, _ = raw_atari(env_id, seed, reset)
    frames_before = ale.getEpisodeFrameNumber()  # snapshot: the frame inside it, not played per episode
    seen = deque(maxlen=2)  # MaxAndSkipEnv._obs_buffer

    def noop_reset(reload):
        if reload:
            ale.reset_game()
        for _ in range(int(atari.np_random.integers(1, noop_max + 1))):
            ale.act(action_set[0], 1.0)
            if ale.game_over():
                ale.reset_game()
        seen.clear()
        seen.append(ale.getScreenRGB().copy())

    def skip_step(a):
        total = 0.0
        for _ in range(skip):
            total += ale.act(action_set[a], 1.0)
            seen.append(ale.getScreenRGB().copy())
            if ale.game_over():
                break
        return np.max(np.stack(seen), axis=0), total, ale.game_over()

    def process(frame):  # ProcessFrame84.process
        img = frame.astype(np.float32)
        img = img[:, :, 0] * 0.299 + img[:, :, 1] * 0.587 + img[:, :, 2] * 0.114
        return cv2.resize(img, (84, 110), interpolation=cv2.INTER_AREA)[18:102, :].astype(np.uint8)

    noop_reset(reload=False)
    obs, _, done = skip_step(1)
    if done:
        noop_reset(reload=True)
    obs, _, done = skip_step(2)
    if done:
        noop_reset(reload=True)
    frames, lives_seen = [process(obs)] * 4, 0
    yield np.stack(frames), 0.0, False, False, ale.getEpisodeFrameNumber() - frames_before
    for a in actions:
        obs, reward, done = skip_step(a)
        if ale.lives() != lives_seen:
            lives_seen = ale.lives()
            obs, _, done = skip_step(1)
            if not done:
                obs, _, done = skip_step(2)
        frames = frames[1:] + [process(obs)]
        terminated = ale.game_over(with_truncation=False)
        yield np.stack(frames), reward, terminated, done and not terminated, ale.getEpisodeFrameNumber() - frames_before
        if done:
            return


def play(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    yield np.array(obs), 0.0, False, False
    for a in actions:
        obs, reward, terminated, truncated, _ = env.step(int(a))
        yield np.array(obs), reward, terminated, truncated
        if terminated or truncated:
            return


def atari_config(game: str, reset: str, **keys) -> EnvConfig:
    return EnvConfig(id=f"ALE/{game}-v5", reset=reset, power_on_seed=POWER_ON if reset == "snapshot" else None, **keys)


@pytest.mark.parametrize("reset", ["snapshot", "reload"])
@pytest.mark.parametrize("game,skip", [("Pong", 4), ("SpaceInvaders", 3), ("Qbert", 4)])
@pytest.mark.parametrize("seed", [0, 7])
def test_gymnasium_pipeline_equals_a_step_by_step_computation(game, skip, seed, reset):
    env = make_env(atari_config(game, reset, max_episode_steps=25000, preprocessing="gymnasium"))
    if reset == "snapshot":  # a previous episode on the same env changes nothing
        list(play(env, seed + 100, np.random.default_rng(seed + 100).integers(env.action_space.n, size=400)))
    actions = np.random.default_rng(seed).integers(env.action_space.n, size=300)
    ours = list(play(env, seed, actions))
    theirs = list(atari_preprocessing_by_hand(f"ALE/{game}-v5", seed, actions, skip, reset=reset))
    assert len(ours) == len(theirs) and ours[0][0].shape == (4, 84, 84) and ours[0][0].dtype == np.uint8
    for k, ((o1, *rest1), (o2, *rest2)) in enumerate(zip(ours, theirs, strict=True)):
        np.testing.assert_array_equal(o1, o2, err_msg=f"step {k}")
        assert rest1 == rest2, k
    assert np.any(ours[-1][0] != ours[-1][0][0])  # the frames of the stack differ: the screen moved


@pytest.mark.parametrize("reset", ["snapshot", "reload"])
@pytest.mark.parametrize("game,skip", [("Breakout", 4), ("SpaceInvaders", 3), ("Qbert", 4), ("Pong", 4)])
@pytest.mark.parametrize("seed", [0, 7])
def test_paper_pipeline_equals_the_published_code_step_by_step(game, skip, seed, reset):
    """Observations, rewards, flags and emulator frames of `preprocessing: paper` (the default
    for ALE ids) against the published wrappers written out by hand; Breakout and Qbert lose
    lives within 400 random steps, so the FIRE-on-life-change path is exercised. With the
    snapshot reset, the episode is played after another one on the same env."""
    from es_ray.envs.make import episode_frames

    config = atari_config(game, reset, max_episode_steps=25000)
    assert config.preprocessing == "paper"
    env = make_env(config)
    if reset == "snapshot":
        list(play(env, seed + 100, np.random.default_rng(seed + 100).integers(env.action_space.n, size=400)))
    actions = np.random.default_rng(seed).integers(env.action_space.n, size=400)
    ours = [(o, r, t, u, episode_frames(config, env, 0)) for o, r, t, u in play(env, seed, actions)]
    theirs = list(published_code_by_hand(f"ALE/{game}-v5", seed, actions, skip, reset=reset))
    assert len(ours) == len(theirs) and ours[0][0].shape == (4, 84, 84) and ours[0][0].dtype == np.uint8
    for k, ((o1, *rest1), (o2, *rest2)) in enumerate(zip(ours, theirs, strict=True)):
        np.testing.assert_array_equal(o1, o2, err_msg=f"step {k}")
        assert rest1 == rest2, k
    assert np.any(ours[-1][0] != ours[-1][0][0])


def test_paper_frames_count_the_fire_steps_and_no_life_history():
    """Breakout: FIRE + action 2 after reset, FIRE + 2 again after the first step (5 lives ≠ the
    0 seen); every one of those emulator frames counts. An episode does not depend on the one
    played before it on the same env (here: one cut by the step cap with lives left)."""
    from es_ray.envs.atari_reset import snapshot_of
    from es_ray.envs.make import episode_frames

    config = EnvConfig(id="ALE/Breakout-v5", max_episode_steps=3)
    env = make_env(config)
    env.reset(seed=1)
    in_snapshot = snapshot_of(env).frames_before  # the NOOP frame in the power-on snapshot: not this episode's

    def since_reset():
        return env.unwrapped.ale.getEpisodeFrameNumber() - in_snapshot

    after_reset = since_reset()
    assert 8 < after_reset <= 30 + 8  # 1-30 no-ops, then two agent steps of 4 frames
    env.step(0)
    assert since_reset() == after_reset + 4 + 8
    env.step(0)
    *_, truncated, _ = env.step(0)
    assert truncated and env.unwrapped.ale.lives() == 5
    assert episode_frames(config, env, 3) == after_reset + 3 * 4 + 8
    again = list(play(env, 1, [0, 3, 2]))
    fresh = list(play(make_env(config), 1, [0, 3, 2]))
    for (o1, *r1), (o2, *r2) in zip(again, fresh, strict=True):
        np.testing.assert_array_equal(o1, o2)
        assert r1 == r2


@pytest.mark.unit
def test_unknown_preprocessing_is_a_config_error():
    from es_ray.config import ConfigError

    with pytest.raises(ConfigError, match="env.preprocessing: unknown Atari pipeline 'dqn'"):
        load_config(None, ["env.id=ALE/Pong-v5", "env.preprocessing=dqn"])


def test_episode_cap_and_raw_rewards():
    env = make_env(EnvConfig(id="ALE/Pong-v5", max_episode_steps=50))
    env.reset(seed=0)
    steps, truncated = 0, False
    while not truncated:
        _, reward, terminated, truncated, _ = env.step(0)
        assert reward in (-1.0, 0.0, 1.0)  # Pong's raw points, not clipped or scaled
        steps += 1
        assert not terminated
    assert steps == 50


def nature(actions=6):
    env = make_env(EnvConfig(id="ALE/Pong-v5"))
    return make_policy(PolicyConfig(name="nature"), env.observation_space, env.action_space), env


def test_nature_network_size_and_layout():
    torch.set_num_threads(1)
    policy, _ = nature()
    assert isinstance(policy, NaturePolicy)
    assert 1_600_000 <= policy.num_params <= 1_800_000
    expected = 4 * 32 * 64 + 32 * 64 * 16 + 64 * 64 * 9 + 3136 * 512 + 512 * 6 + (32 + 64 + 64 + 512 + 6) + 6
    assert policy.num_params == expected
    theta = policy.init_theta(np.random.default_rng(0))
    weights = theta[: 4 * 32 * 64]
    assert abs(weights.std() - 0.05) < 0.002 and abs(weights.mean()) < 0.005


def test_action_does_not_depend_on_the_rest_of_the_batch():
    torch.set_num_threads(1)
    policy, env = nature()
    rng = np.random.default_rng(0)
    reference = collect_reference_batch(env, 128, 0.05, rng)
    states = collect_reference_batch(env, 16, 0.05, rng)
    policy.set_reference(reference)
    policy.set_flat(policy.init_theta(rng))
    policy.refresh()
    together = policy.forward_batch(states)
    for i in range(len(states)):
        alone = policy.forward_batch(states[i : i + 1])[0]
        np.testing.assert_allclose(alone, together[i], rtol=1e-5, atol=1e-5)
        assert policy.act(states[i]) == int(np.argmax(together[i]))
    # and the output does depend on θ through the VBN statistics: a new θ moves the outputs
    policy.set_flat(policy.init_theta(np.random.default_rng(1)))
    policy.refresh()
    assert not np.allclose(policy.forward_batch(states), together)


def test_vbn_normalises_the_reference_batch():
    torch.set_num_threads(1)
    policy, env = nature()
    rng = np.random.default_rng(3)
    policy.set_reference(collect_reference_batch(env, 64, 0.1, rng))
    policy.set_flat(policy.init_theta(rng))
    for fast in (False, True):
        policy.fast = fast
        policy.refresh()
        out = policy.forward_batch(policy.reference.numpy(), fused=fast)
        # last layer: VBN with scale 1 + 0 and shift 0 → the reference batch has mean 0, std 1 per action
        np.testing.assert_allclose(out.mean(axis=0), 0, atol=1e-3)
        np.testing.assert_allclose(out.std(axis=0), 1, atol=1e-3)


@pytest.mark.slow
def test_reference_batch_fixed_for_a_run_and_survives_reload(kept_actors, tmp_path):
    from es_ray.runtime.launch import run_training as train

    sets = [
        "env.id=ALE/Pong-v5",
        "env.max_episode_steps=100",
        "optimizer.lam=4",
        "optimizer.mu=2",
        "optimizer.sigma=0.01",
        "noise.size=3000000",
        "eval.episodes=1",
        "stop.generations=1",
        "stop.eval_return=null",
        "workers.num=1",
        "policy.reference_prob=0.2",
        "policy.reference_size=32",
    ]
    config = load_config(None, sets)
    train(config, tmp_path / "run", echo=quiet, actors=kept_actors)
    with np.load(tmp_path / "run" / "policy_state.npz", allow_pickle=False) as z:
        saved = z["reference_batch"]
    assert saved.shape == (32, 4, 84, 84) and saved.dtype == np.uint8
    # The same run seed collects the same batch again.
    env = make_env(config.env)
    again = collect_reference_batch(env, 32, 0.2, stream(config.seed, REFERENCE))
    np.testing.assert_array_equal(saved, again)
    # Reloaded, it reproduces exactly the evaluation the workers made of θ_0 with it.
    from es_ray.optimizers.noise import make_table

    evaluator = Evaluator(config, make_table(config.noise.size, config.seed), {"reference_batch": saved})
    theta0 = evaluator.policy.init_theta(stream(config.seed, INIT))
    score = evaluator.score_theta(theta0, episode_seed(config.seed, EVAL_EPISODE, 0, 0))
    row = json.loads((tmp_path / "run" / "metrics.jsonl").read_text().splitlines()[0])
    assert score.ret == row["eval_return"]
    assert json.loads((tmp_path / "run" / "run.json").read_text())["num_params"] == evaluator.policy.num_params
    # Training worker 0 made θ_0, the batch and the parameter count for the driver (PolicyFacts),
    # which itself imports no torch (its process is kept for the next test's runs).
    import ray

    assert kept_actors.driver is not None and "torch" not in ray.get(kept_actors.driver.modules.remote())


@pytest.mark.slow
def test_pong_smoke_run(kept_actors, tmp_path):
    """The CI smoke run: 2 generations of λ = 4 on Pong with a 200-step cap."""
    from es_ray.runtime.launch import run_training as train

    config = load_config(
        ROOT / "configs/atari/pong.yaml",
        [
            "env.max_episode_steps=200",
            "optimizer.lam=4",
            "optimizer.mu=2",
            "stop.generations=2",
            "stop.time_s=null",
            "noise.size=5000000",
            "eval.episodes=1",
            "policy.reference_prob=0.2",
        ],
    )
    last = train(config, tmp_path / "run", echo=quiet, actors=kept_actors)
    assert last["stop"] == "generations" and last["generation"] == 1
    rows = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    # Every Pong episode hits the cap (200 agent steps of 4 frames); the paper pipeline also counts
    # its 1-30 no-op frames and the 2 FIRE steps at reset (Pong has no lives to lose).
    episodes = 2 * 4
    assert episodes * (200 * 4 + 8 + 1) <= rows[-1]["frames"] <= episodes * (200 * 4 + 8 + 30)
    assert np.isfinite(np.load(tmp_path / "run" / "theta.npy", allow_pickle=False)).all()


PAPER_GAMES = ["Alien", "BeamRider", "Breakout", "Enduro", "Pong", "Qbert", "Seaquest", "SpaceInvaders"]


@pytest.mark.parametrize("reset", ["snapshot", "reload"])
@pytest.mark.parametrize("preprocessing", ["paper", "gymnasium"])
@pytest.mark.parametrize("game", PAPER_GAMES)
def test_fast_step_equals_the_wrapper_stack(game, preprocessing, reset):
    """One fast env reused over episodes (as a worker does) against a fresh wrapper stack each."""
    from es_ray.envs.gymnasium_atari import FastAtariStep
    from es_ray.envs.make import episode_frames, make_fast_env
    from es_ray.envs.paper_atari import FastPaperStep

    config = atari_config(game, reset, max_episode_steps=250, preprocessing=preprocessing)
    fast = make_fast_env(config)
    assert isinstance(fast, FastPaperStep if preprocessing == "paper" else FastAtariStep)
    for seed in (0, 7, 123):
        plain = make_env(config)
        o1, _ = plain.reset(seed=seed)
        o2, _ = fast.reset(seed=seed)
        np.testing.assert_array_equal(o1, o2)
        rng = np.random.default_rng(seed)
        for step in range(1000):
            a = int(rng.integers(plain.action_space.n))
            o1, r1, t1, u1, _ = plain.step(a)
            o2, r2, t2, u2, _ = fast.step(a)
            np.testing.assert_array_equal(o1, o2)
            assert (r1, t1, u1) == (r2, t2, u2), (game, seed, step)
            if t1 or u1:
                break
        assert u1 or t1  # the episode reached its end (cap 250 or game over) on both
        assert episode_frames(config, plain, step + 1) == episode_frames(config, fast, step + 1)


def test_fused_forward_matches_the_module_path():
    """Statistics (refresh) and outputs (act, forward_batch) of the fused channels-last path
    against the torch modules, each path computing its own VBN statistics."""
    torch.set_num_threads(1)
    policy, env = nature()
    rng = np.random.default_rng(5)
    policy.set_reference(collect_reference_batch(env, 128, 0.05, rng))
    states = collect_reference_batch(env, 32, 0.05, rng)
    for _ in range(3):
        policy.set_flat(policy.init_theta(rng))
        policy.fast = False
        policy.refresh()
        stats = [(m.mean.clone(), m.var.clone(), m.inv_std.clone()) for m in policy.vbn]
        plain = policy.forward_batch(states)
        actions = [policy.act(s) for s in states[:8]]
        policy.fast = True
        policy.refresh()
        for (mean, var, inv_std), m in zip(stats, policy.vbn, strict=True):
            # The mean matters relative to the spread it is normalised by. On the paper's bright
            # frames conv1's |mean| is 30–40 std: both paths round it in float32 (a few ulps of
            # |mean|), and conv2 inherits up to ~1.5e-5 std of that rounding.
            bound = 3e-5 * np.sqrt(var.numpy()) + 1e-6 * np.abs(mean.numpy())
            assert (np.abs(m.mean.numpy() - mean.numpy()) <= bound).all()
            np.testing.assert_allclose(m.var, var, rtol=1e-5)
            np.testing.assert_allclose(m.inv_std, inv_std, rtol=1e-5)
        fast = policy.forward_batch(states, fused=True)
        np.testing.assert_allclose(fast, plain, rtol=1e-5, atol=1e-5)
        assert [policy.act(s) for s in states[:8]] == actions == list(np.argmax(plain[:8], axis=1))
        assert policy.fused[0][0].is_contiguous(memory_format=torch.channels_last)


@pytest.mark.slow
def test_fast_paths_give_the_same_run(kept_actors, tmp_path):
    from es_ray.runtime.launch import run_training as train

    sets = [
        "env.max_episode_steps=150",
        "optimizer.lam=4",
        "optimizer.mu=2",
        "stop.generations=2",
        "stop.time_s=null",
        "noise.size=3000000",
        "workers.num=1",  # θ does not depend on the worker count (test_engine); one actor starts faster
        "eval.episodes=0",
        "policy.reference_prob=0.2",
        "policy.reference_size=32",
    ]
    thetas = []
    for fast in ("true", "false"):
        out = tmp_path / fast
        config = load_config(ROOT / "configs/atari/pong.yaml", sets + [f"policy.fast={fast}"])
        train(config, out, echo=quiet, actors=kept_actors)
        thetas.append(out)
    assert_same_theta(*thetas)


def test_fused_pack_never_outlives_its_weights():
    """A module-path refresh repacks the fused layers too, so a later fused forward runs on
    the current θ rather than on the copies of an older one."""
    torch.set_num_threads(1)
    policy, env = nature()
    rng = np.random.default_rng(11)
    policy.set_reference(collect_reference_batch(env, 32, 0.1, rng))
    states = collect_reference_batch(env, 4, 0.1, rng)
    policy.set_flat(policy.init_theta(rng))
    policy.refresh()  # fast: packs θ_1
    policy.fast = False
    policy.set_flat(policy.init_theta(rng))
    policy.refresh()  # module path: θ_2
    np.testing.assert_allclose(
        policy.forward_batch(states, fused=True), policy.forward_batch(states), rtol=1e-5, atol=1e-5
    )


@pytest.mark.parametrize("strategy", ["sep_cma_es", "snes"])
def test_per_coordinate_strategies_train_on_pong(kept_actors, tmp_path, strategy):
    """The laptop Pong config with its optimizer section swapped for another registered strategy."""
    import yaml

    from es_ray.config import config_from_dict
    from es_ray.runtime.launch import run_training as train

    data = yaml.safe_load((ROOT / "configs/atari/pong.yaml").read_text())
    data["optimizer"] = {"name": strategy, "lam": 4, "sigma": 0.01}
    data["env"]["max_episode_steps"] = 100
    data["stop"] = {"generations": 2, "time_s": None, "eval_return": None}
    data["noise"] = {"size": 3_000_000}
    data["eval"] = {"episodes": 1, "num_cpus": 0.0}
    data["policy"].update({"reference_prob": 0.2, "reference_size": 16})
    last = train(config_from_dict(data), tmp_path / "run", echo=quiet, actors=kept_actors)
    assert last["stop"] == "generations" and last["episodes"] == 4
    theta = np.load(tmp_path / "run" / "theta.npy", allow_pickle=False)
    assert np.isfinite(theta).all() and theta.size == 1_687_212
