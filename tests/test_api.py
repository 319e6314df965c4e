"""The Python API (es_ray.api): es_ray.train → Run, callbacks that stop or raise, es_ray.evaluate,
es_ray.load_policy; the commands are thin layers over it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import es_ray
from es_ray.config import ConfigError, load_config, to_dict
from tests.helpers import assert_same_theta, quiet, small_cartpole_overrides

ROOT = Path(__file__).resolve().parents[1]

SMALL = small_cartpole_overrides(generations=4)


def test_train_takes_a_path_a_mapping_or_a_config_and_returns_the_run(kept_actors, tmp_path):
    """The same config three ways gives the same θ; Run holds θ, the policy state, the metrics."""
    sets = [f"{k}={json.dumps(v)}" for k, v in SMALL.items()] + ["stop.generations=2"]
    by_path = es_ray.train(
        ROOT / "configs/cartpole.yaml", overrides=sets, out=tmp_path / "a", echo=quiet, actors=kept_actors
    )
    data = to_dict(load_config(ROOT / "configs/cartpole.yaml"))
    by_mapping = es_ray.train(
        data, overrides={**SMALL, "stop.generations": 2}, out=tmp_path / "b", echo=quiet, actors=kept_actors
    )
    by_config = es_ray.train(by_path.config, out=tmp_path / "c", echo=quiet, actors=kept_actors)
    assert by_path.stop == by_mapping.stop == by_config.stop == "generations"
    assert_same_theta(by_path, by_mapping, by_config, tmp_path / "a")
    assert [m["generation"] for m in by_path.metrics] == [0, 1]
    assert by_path.policy_state == {}  # the CartPole MLP declares no state
    opened = es_ray.Run.open(tmp_path / "a")
    assert opened.config == by_path.config
    assert_same_theta(opened, by_path)
    assert data == to_dict(load_config(ROOT / "configs/cartpole.yaml"))  # the caller's mapping is untouched


@pytest.mark.unit
def test_bad_input_is_a_config_error_before_ray(tmp_path, monkeypatch):
    """Refused before es_ray connects to Ray or starts one: both would go through
    resources.connect_ray (or ray.init), and either call fails this test. The test run's Ray,
    if this process has one, is left as it is (stopping it would cost the next test a restart)."""
    import ray

    from es_ray.runtime import resources

    calls = []

    def refuse(*args, **kwargs):
        calls.append(args)
        raise AssertionError("Ray was reached before the config was checked")

    monkeypatch.setattr(resources, "connect_ray", refuse)
    monkeypatch.setattr(ray, "init", refuse)
    was_initialised = ray.is_initialized()
    with pytest.raises(ConfigError, match=r"^optimizer\.sigmaa: not a parameter of canonical"):
        es_ray.train(overrides=["optimizer.sigmaa=0.1"], out=tmp_path / "x", echo=quiet)
    with pytest.raises(ConfigError, match=r"^overrides: a single string"):
        es_ray.train(overrides="stop.generations=1", echo=quiet)
    with pytest.raises(ConfigError, match=r"^stop\.generations: cannot change when resuming|^--resume: "):
        es_ray.train(resume=tmp_path / "missing", echo=quiet)
    assert calls == [] and ray.is_initialized() == was_initialised and not (tmp_path / "x").exists()


def test_a_callback_stops_the_run_and_one_that_raises_checkpoints_and_resumes_bit_identically(kept_actors, tmp_path):
    """A callback sees every committed row in order and stops the run after generation 1
    (checkpoint, theta.npy); resumed, a callback raising after generation 2 leaves a checkpoint
    of the 3 finished generations and a CallbackError naming it; resumed again to 4
    generations, θ equals an uninterrupted 4-generation run's."""
    straight = es_ray.train(
        ROOT / "configs/cartpole.yaml", overrides=SMALL, out=tmp_path / "straight", echo=quiet, actors=kept_actors
    )
    seen = []

    def stop_after_one(row):
        seen.append(row["generation"])
        return row["generation"] == 1 and "enough for now"

    lines = []
    run = es_ray.train(
        ROOT / "configs/cartpole.yaml",
        overrides=SMALL,
        out=tmp_path / "r",
        callbacks=[stop_after_one],
        echo=lines.append,
        actors=kept_actors,
    )
    assert run.stop == "callback" and seen == [0, 1] and len(run.metrics) == 2
    assert any(
        "callback test_a_callback" in line
        and "stop_after_one stopped the run after generation 1: enough for now" in line
        for line in lines
    )
    assert (tmp_path / "r" / "checkpoints" / "gen_000002").is_dir() and (tmp_path / "r" / "theta.npy").is_file()

    def broken(row):
        if row["generation"] == 2:
            raise ValueError("the logger lost its connection")

    with pytest.raises(es_ray.CallbackError) as caught:
        es_ray.train(resume=tmp_path / "r", callbacks=[broken], echo=quiet, actors=kept_actors)
    message = str(caught.value)
    assert "\n" not in message and "broken raised ValueError: the logger lost its connection" in message
    assert f"continue with: python -m es_ray.run --resume {tmp_path / 'r'}" in message and "gen_000003" in message
    resumed = es_ray.train(resume=tmp_path / "r", echo=quiet, actors=kept_actors)
    assert resumed.stop == "generations" and [m["generation"] for m in resumed.metrics] == [0, 1, 2, 3]
    assert_same_theta(resumed, straight)


def test_evaluate_and_load_policy_use_a_trained_policy(kept_actors, tmp_path):
    sets = {**SMALL, "stop.generations": 2}
    config = ROOT / "configs/cartpole.yaml"
    run = es_ray.train(config, overrides=sets, out=tmp_path / "r", echo=quiet, actors=kept_actors)
    kept_actors.end()  # the evaluations below start workers of their own: all the CPUs free
    result = es_ray.evaluate(run, episodes=3, workers=2, max_steps=60)
    assert result["episodes"] == 3 and len(result["returns"]) == 3 and result["max_episode_steps"] == 60
    assert result["mean"] == pytest.approx(np.mean(result["returns"]))
    checkpoint = tmp_path / "r" / "checkpoints" / "gen_000001"
    assert es_ray.evaluate(checkpoint, episodes=2, workers=1)["source"] == str(checkpoint)
    random = es_ray.evaluate(run, episodes=2, random=True)
    assert random["source"] == "random actions" and len(random["returns"]) == 2
    with pytest.raises(ConfigError, match=r"^episodes: 0"):
        es_ray.evaluate(run, episodes=0)

    policy = es_ray.load_policy(run)
    env = policy.make_env()
    obs, _ = env.reset(seed=3)
    total, done = 0.0, False
    while not done:  # the policy plays a whole episode outside es_ray
        action = policy.act(obs)
        assert action in (0, 1)
        obs, reward, terminated, truncated, _ = env.step(action)
        total, done = total + reward, terminated or truncated
    assert_same_theta(policy, run)
    assert total >= 1
    # what the policy does is what es_ray's own evaluation plays: the same return from the same seed
    from es_ray.play.rollout import run_episode

    assert run_episode(policy.make_env(), policy.network, 3)[0] == total


def test_the_run_command_is_a_thin_layer_over_the_api(tmp_path):
    """`es-ray train` (`python -m es_ray.run`) goes through es_ray.api.prepare and
    es_ray.runtime.launch.run_training."""
    source = (ROOT / "es_ray" / "commands" / "train.py").read_text()
    assert "from es_ray.api import prepare" in source and "run_training(" in source
    assert len(source.splitlines()) < 100
    proc = subprocess.run(
        [sys.executable, "-m", "es_ray.run", "--runtime-env", str(tmp_path / "none.yaml")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert proc.returncode == 2 and proc.stderr.startswith("error: --runtime-env: no such file"), proc.stderr
    (tmp_path / "list.yaml").write_text("[1, 2]\n")
    proc = subprocess.run(
        [sys.executable, "-m", "es_ray.tune", "--grid", "seed=1,2", "--runtime-env", str(tmp_path / "list.yaml")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert proc.returncode == 2 and proc.stderr.startswith("error: --runtime-env: "), proc.stderr
    assert "does not hold a mapping" in proc.stderr
