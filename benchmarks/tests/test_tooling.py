"""Tests of the measuring scripts in benchmarks/ (not the package): `python -m pytest benchmarks/tests`,
apart from the suite (CONTRIBUTING.md)."""

import importlib.util
import time
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parents[1]


def load_benchmark(name: str):
    """A script of benchmarks/ (not a package) as a module, for tests of its functions."""
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_peer_comparison_puts_the_survival_bonus_back_into_ars_training_returns(tmp_path):
    """benchmarks/peer_comparison.py compares learning curves on the environment's own rewards:
    an ARS run's training returns lost reward_shift per step, which its curve adds back with
    each generation's mean episode length (steps over episodes); steps to the threshold follow."""
    import json

    peers = load_benchmark("peer_comparison")
    run = tmp_path / "ars_s0_run"
    run.mkdir()
    (run / "config.yaml").write_text("env:\n  id: Hopper-v5\n  reward_shift: 1\n")
    rows = [  # generation 0: 16 episodes of 100 steps; generation 1: 16 of 1,000 steps
        {"frames": 1600, "episodes": 16, "time_s": 1.0, "train_mean": 150.0},
        {"frames": 17600, "episodes": 16, "time_s": 2.0, "train_mean": 2500.0},
    ]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    curve = peers.es_ray_curve(run)
    assert [c["train_mean"] for c in curve] == [250.0, 3500.0] and [c["steps"] for c in curve] == [1600, 17600]
    assert peers.steps_to(curve, 3120) == 17600 and peers.steps_to(curve, 3120, "episodes") == 32
    assert peers.steps_to(curve, 4000) is None
    (run / "config.yaml").write_text("env:\n  id: HalfCheetah-v5\n  reward_shift: 0\n")
    assert [c["train_mean"] for c in peers.es_ray_curve(run)] == [150.0, 2500.0]


def test_suite_cpu_charges_a_child_to_the_running_test_and_skips_strangers(monkeypatch, tmp_path):
    """benchmarks/suite_cpu.py (where the suite's CPU goes): a process started while test "A" runs
    is charged to "A" by its kind; one without the sampler's tag in its environment is not."""
    import os
    import subprocess
    import sys

    suite_cpu = load_benchmark("suite_cpu")
    monkeypatch.setenv(suite_cpu.TAG, "before")  # restored (removed) after the test
    sampler = suite_cpu.Sampler("hygiene-test")
    sampler.test = "A"
    burn = "import time\nt = time.process_time()\nwhile time.process_time() - t < 1.0: pass"
    stranger_env = {k: v for k, v in os.environ.items() if k != suite_cpu.TAG}
    stranger = subprocess.Popen([sys.executable, "-c", burn], env=stranger_env)
    child = subprocess.Popen([sys.executable, "-c", burn])
    while child.poll() is None:
        sampler.sample()
        time.sleep(0.05)
    stranger.wait(timeout=60)
    assert sampler.started["A"]["python"] == 1  # the child, not the stranger
    assert 0.5 <= sampler.cpu["A"]["python"] <= 1.5  # its 1 CPU-s, less what came after the last sample
    sampler.write(tmp_path / "t.jsonl")
    assert "| A |" in suite_cpu.report(tmp_path)


def test_every_system_of_the_peer_comparison_trains_on_the_ars_configs_reward_shift(tmp_path):
    """The survival-bonus shift of the environment's ARS config (1 on Hopper) reaches es_ray's
    config, for ARS and PGPE alike, and EvoTorch's problem: an episode of EvoTorch's rollout
    scores its return less 1 a step, against the same episode with no shift."""
    import torch

    from es_ray.config import load_config

    peers = load_benchmark("peer_comparison")
    shift = peers.training_shift("Hopper-v5")
    assert shift == 1.0 and peers.training_shift("HalfCheetah-v5") == 0.0
    for system in ("ars", "pgpe"):
        command = peers.es_ray_command("Hopper-v5", system, 0, 60.0, tmp_path / system, shift)
        sets = [command[k + 1] for k, a in enumerate(command) if a == "--set"]
        config = load_config(command[command.index("--config") + 1], sets)
        assert config.env.reward_shift == 1.0 and config.env.id == "Hopper-v5", system
    assert load_config(peers.config_path("Hopper-v5", "pgpe")).env.reward_shift == 0.0  # its own config has none

    episodes = {}
    for s in (shift, 0.0):
        problem = peers.evotorch_problem("Hopper-v5", s, num_actors=None)
        problem._get_env().reset(seed=0)  # the rollout's own resets then follow this seed
        episodes[s] = problem.run(torch.zeros(problem.solution_length))
    shifted, raw = episodes[shift], episodes[0.0]
    assert shifted["interaction_count"] == raw["interaction_count"] > 0
    expected = raw["cumulative_reward"] - shift * raw["interaction_count"]
    assert abs(shifted["cumulative_reward"] - expected) < 1e-6 * abs(expected)


def test_the_peer_comparison_report_names_the_reward_each_run_trained_on(tmp_path):
    import json

    peers = load_benchmark("peer_comparison")
    (tmp_path / "ars_s0.json").write_text(json.dumps({"train_reward_shift": 1.0}))
    (tmp_path / "evotorch_s0.json").write_text(json.dumps({"train_reward_shift": 0.0}))
    (tmp_path / "pgpe_s0.json").write_text(json.dumps({}))  # the older form: its run's config says
    (tmp_path / "pgpe_s0_run").mkdir()
    (tmp_path / "pgpe_s0_run" / "config.yaml").write_text("env:\n  reward_shift: 0.0\n")
    assert peers.trained_on(tmp_path, [tmp_path / "ars_s0.json"]) == "the reward less 1 a step (ARS's shift)"
    assert peers.trained_on(tmp_path, [tmp_path / "evotorch_s0.json"]) == "the environment's own reward"
    assert peers.trained_on(tmp_path, [tmp_path / "pgpe_s0.json"]) == "the environment's own reward"
