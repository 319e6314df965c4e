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
