"""`env.reset`: Atari episodes from one power-on snapshot (the default) or a ROM reload each
(runs saved before it). The emulator-level equalities (each pipeline against its step-by-step
computation, after another episode on the same env; fast steps against the wrapper stacks) are
in test_atari.py; here: the config, and whole runs."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from es_ray.config import ConfigError, config_from_dict, load_config
from es_ray.runtime.launch import run_training
from es_ray.seeding import POWER_ON, episode_seed
from tests.helpers import assert_same_theta, edit_saved_configs, quiet


@pytest.mark.unit
def test_new_atari_runs_reset_from_a_snapshot_whose_seed_comes_from_the_run():
    pong = load_config(None, ["env.id=ALE/Pong-v5"])
    assert pong.env.reset == "snapshot" and pong.env.power_on_seed == episode_seed(0, POWER_ON, 0, 0)
    assert load_config(None, ["env.id=ALE/Pong-v5", "seed=5"]).env.power_on_seed == episode_seed(5, POWER_ON, 0, 0)
    assert load_config(None, ["env.id=ALE/Pong-v5", "env.power_on_seed=17"]).env.power_on_seed == 17
    assert load_config(None, ["env.id=ALE/Pong-v5", "env.reset=reload"]).env.power_on_seed is None
    assert load_config(None, []).env.power_on_seed is None  # CartPole: no emulator to power on


@pytest.mark.unit
def test_a_run_saved_before_env_reset_existed_resets_by_reloading():
    saved = {"env": {"id": "ALE/Pong-v5", "preprocessing": "paper"}, "seed": 3}
    config = config_from_dict(saved, saved=True)
    assert config.env.reset == "reload" and config.env.power_on_seed is None
    fresh = config_from_dict({"env": {"id": "ALE/Pong-v5", "preprocessing": "paper"}, "seed": 3})
    assert fresh.env.reset == "snapshot"


@pytest.mark.unit
def test_reset_errors_name_the_key_and_the_fix():
    with pytest.raises(ConfigError, match=r"env.reset: 'again' \(allowed: snapshot \| reload\)"):
        load_config(None, ["env.id=ALE/Pong-v5", "env.reset=again"])
    with pytest.raises(ConfigError, match="env.sticky_actions: 0.25 with env.reset: snapshot.*env.reset: reload"):
        load_config(None, ["env.id=ALE/Pong-v5", "env.sticky_actions=0.25"])
    assert load_config(None, ["env.id=ALE/Pong-v5", "env.sticky_actions=0.25", "env.reset=reload"])


def qbert(preprocessing: str, workers: int, generations: int, *extra: str):
    """Qbert made small (the game whose reset state ALE ≤ 0.12 clones incompletely): λ 6, 100-step
    episodes (their returns differ, unlike Pong's), a 16-state reference batch, one evaluation episode."""
    sets = [
        "env.id=ALE/Qbert-v5",
        f"env.preprocessing={preprocessing}",
        "env.max_episode_steps=100",
        "optimizer.lam=6",
        "optimizer.mu=3",
        "optimizer.sigma=0.02",
        "noise.size=3000000",
        f"workers.num={workers}",
        "eval.episodes=1",
        "eval.num_cpus=0",
        f"stop.generations={generations}",
        "stop.eval_return=null",
        "stop.time_s=null",
        "checkpoint.every=1",
        "policy.reference_prob=0.2",
        "policy.reference_size=16",
        *extra,
    ]
    return load_config(None, sets)


@pytest.mark.slow
@pytest.mark.parametrize("preprocessing", ["paper", "gymnasium"])
def test_snapshot_runs_are_bit_identical_on_1_2_and_3_workers_fast_or_library_steps_and_resumed(
    kept_actors, tmp_path, preprocessing
):
    """1 worker with the fast step for 2 generations; 3 workers with the library's wrapper stack
    for 1, resumed on 2 workers for the second: the same θ (every worker plays several episodes
    one after the other on its one emulator)."""
    one = tmp_path / "one"
    run_training(qbert(preprocessing, 1, 2), one, echo=quiet, actors=kept_actors)
    three = tmp_path / "three"
    run_training(qbert(preprocessing, 3, 1, "policy.fast=false"), three, echo=quiet, actors=kept_actors)
    resumed = qbert(preprocessing, 2, 2, "policy.fast=false")
    run_training(resumed, three, echo=quiet, resume=True, actors=kept_actors)
    assert np.any(assert_same_theta(one, three))
    rows = [json.loads(line) for line in (one / "metrics.jsonl").read_text().splitlines()]
    assert any(r["train_max"] > r["train_min"] for r in rows)  # the ranking, hence θ, depends on the episodes
    saved = yaml.safe_load((one / "config.yaml").read_text())["env"]
    assert saved["reset"] == "snapshot" and saved["power_on_seed"] == episode_seed(0, POWER_ON, 0, 0)


@pytest.mark.slow
def test_a_reload_run_saved_before_env_reset_resumes_as_it_ran(kept_actors, tmp_path):
    """A run of `env.reset: reload` whose saved configs lack the key (as es_ray 0.2 wrote them):
    resumed, it goes on reloading and ends where an uninterrupted reload run ends, which is not
    where the snapshot run of the same seed ends."""
    whole, old = tmp_path / "whole", tmp_path / "old"
    run_training(qbert("paper", 2, 2, "env.reset=reload"), whole, echo=quiet, actors=kept_actors)
    run_training(qbert("paper", 2, 1, "env.reset=reload"), old, echo=quiet, actors=kept_actors)

    def as_0_2_wrote_it(data):  # keys that 0.3 added: 0.2's file had none of them
        del data["env"]["reset"], data["env"]["power_on_seed"], data["policy"]["backend"]

    edit_saved_configs(old, as_0_2_wrote_it)
    from es_ray.api import prepare

    config, _ = prepare(resume=old, overrides=["stop.generations=2"], echo=quiet)
    assert config.env.reset == "reload"
    run_training(config, old, echo=quiet, resume=True, actors=kept_actors)
    snapshot = tmp_path / "snapshot"
    run_training(qbert("paper", 2, 2), snapshot, echo=quiet, actors=kept_actors)
    assert_same_theta(whole, old, unlike=[snapshot])


@pytest.mark.parametrize("preprocessing", ["paper", "gymnasium"])
@pytest.mark.parametrize("game", ["Qbert", "Tetris"])
def test_an_episode_after_a_long_one_on_the_same_emulator_is_a_fresh_emulators(game, preprocessing):
    """The games whose reset state ALE ≤ 0.12 clones incompletely: after 3,000 steps of play on
    one (fast) env (a long Tetris episode; Qbert's random play dies sooner, so several), an
    episode equals the same episode on a fresh env, observation by observation."""
    from es_ray.config import EnvConfig
    from es_ray.envs.make import make_fast_env

    config = EnvConfig(id=f"ALE/{game}-v5", preprocessing=preprocessing, max_episode_steps=3000, power_on_seed=7)

    def episode(env, seed, steps):
        rng = np.random.default_rng(seed)
        obs, _ = env.reset(seed=seed)
        seen = [np.array(obs)]
        for _ in range(steps):
            obs, reward, terminated, truncated, _ = env.step(int(rng.integers(env.action_space.n)))
            seen.append(np.array(obs))
            if terminated or truncated:
                break
        return np.stack(seen)

    used, played, seed = make_fast_env(config), 0, 100
    while played < 3000:
        played, seed = played + len(episode(used, seed, 3000 - played)) - 1, seed + 1
    after, fresh = episode(used, 2, 300), episode(make_fast_env(config), 2, 300)
    assert after.shape == fresh.shape and np.array_equal(after, fresh)
