"""Plug-ins from outside the package (es_ray.registry): an import path `package.module:Attribute`
or a name an installed distribution declares under an entry-point group, wherever a registered
name is accepted; a broken plug-in is one `error:` line before Ray starts."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from es_ray.config import ConfigError, load_config
from es_ray.registry import POLICIES, STRATEGIES

ROOT = Path(__file__).resolve().parents[1]

PLUGIN = '''
"""A user's own module, outside es_ray."""
from dataclasses import dataclass

import numpy as np

from es_ray.optimizers import ESOptimizer, Perturbation
from es_ray.optimizers.base import param, require


@dataclass(frozen=True)
class HillClimberParams:
    lam: int = param(8, "candidates per generation")
    sigma: float = param(0.1, "mutation step size")

    def check(self):
        require(self.lam >= 1, "lam", f"{self.lam}", "an integer >= 1")


class HillClimber(ESOptimizer):
    """(1, λ) hill climbing: θ moves to the best candidate when it beats θ's last score."""

    Params = HillClimberParams

    def __init__(self, theta0, noise, lam=8, sigma=0.1):
        super().__init__(theta0, noise, lam, sigma)
        self.best = -np.inf

    def ask(self, rng):
        return [Perturbation(int(i), +1) for i in self.noise.sample_indices(rng, self.lam)]

    def tell(self, offspring, scores):
        s = self._check_told(offspring, scores)
        k = int(np.argmax(s))
        if s[k] <= self.best:
            return np.zeros_like(self.theta)
        self.best = float(s[k])
        step = np.float32(self.sigma) * self.noise.get(offspring[k].index)
        self.theta += step
        return step

    def state_dict(self):
        return {**super().state_dict(), "best": self.best}

    def load_state_dict(self, state):
        super().load_state_dict(state)
        self.best = float(state["best"])


class NotAStrategy:
    pass


class NoParams(ESOptimizer):
    pass
'''


@pytest.fixture
def plugin_dir(tmp_path, monkeypatch):
    """`my_plugin.py` importable from a folder of its own, and a distribution there that declares
    its strategy under `es_ray.strategies` as `hill`."""
    (tmp_path / "my_plugin.py").write_text(PLUGIN)
    dist = tmp_path / "es_ray_hill-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: es-ray-hill\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[es_ray.strategies]\nhill = my_plugin:HillClimber\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    sys.modules.pop("my_plugin", None)


def test_a_strategy_by_import_path_and_by_entry_point(plugin_dir):
    by_path = load_config(None, ["optimizer.name=my_plugin:HillClimber", "optimizer.lam=6"])
    assert type(by_path.optimizer.params).__name__ == "HillClimberParams" and by_path.optimizer.lam == 6
    assert "hill" in STRATEGIES.names() and "hill" in STRATEGIES
    by_name = load_config(None, ["optimizer.name=hill", "optimizer.sigma=0.2"])
    assert by_name.optimizer.sigma == 0.2 and STRATEGIES.get("hill").__name__ == "HillClimber"
    with pytest.raises(ConfigError, match=r"optimizer\.mu: not a parameter of hill"):
        load_config(None, ["optimizer.name=hill", "optimizer.mu=2"])


@pytest.mark.parametrize(
    "name,problem",
    [
        ("no_such_module:Thing", r"cannot import 'no_such_module': ModuleNotFoundError"),
        ("my_plugin:Missing", r"module 'my_plugin' has no attribute 'Missing'"),
        ("my_plugin:NotAStrategy", r"is not a subclass of es_ray.optimizers.ESOptimizer"),
        ("my_plugin:NoParams", r"NoParams has no Params dataclass"),
        ("nonsense", r"unknown strategy 'nonsense' \(allowed: canonical, .*hill, or package.module:Attribute\)"),
    ],
)
def test_a_broken_strategy_plugin_is_a_config_error(plugin_dir, name, problem):
    with pytest.raises(ConfigError, match=r"^optimizer\.name: .*" + problem):
        load_config(None, [f"optimizer.name={name}"])


def test_a_policy_plugin_must_be_a_flat_policy(plugin_dir):
    with pytest.raises(ConfigError, match=r"policy\.name: policy 'my_plugin:HillClimber': .* not a subclass of"):
        load_config(None, ["policy.name=my_plugin:HillClimber"])
    assert "es_ray.policies.networks:MLPPolicy" in POLICIES  # an import path of es_ray's own works too
    assert load_config(None, ["policy.name=es_ray.policies.networks:MLPPolicy"]).policy.name.endswith("MLPPolicy")


def _cli(args, plugin_dir, timeout=60):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(plugin_dir), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run(
        [sys.executable, "-m", "es_ray.run", *args], capture_output=True, text=True, timeout=timeout, env=env, cwd=ROOT
    )


def test_cli_lists_installed_plugins_and_refuses_a_broken_one_before_ray(plugin_dir, tmp_path):
    help_text = _cli(["--help"], plugin_dir).stdout
    assert "hill" in help_text and "package.module:Attribute" in help_text
    proc = _cli(["--set", "optimizer.name=my_plugin:NotAStrategy", "--out", str(tmp_path / "run")], plugin_dir)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: optimizer.name: "), proc.stderr
    assert "my_plugin:NotAStrategy" in lines[0] and not (tmp_path / "run").exists()


def test_a_plugin_strategy_trains_bit_identically_on_1_and_2_workers(plugin_dir, tmp_path):
    """Through `python -m es_ray.run` (its own Ray, which inherits PYTHONPATH), by entry-point name."""
    sets = ["optimizer.name=hill", "optimizer.lam=6", "stop.generations=3", "stop.eval_return=null"]
    sets += ["noise.size=100000", "policy.hidden=[4]", "env.max_episode_steps=100", "eval.num_cpus=0"]
    thetas = []
    for n in (1, 2):
        out = tmp_path / f"w{n}"
        args = [a for s in [*sets, f"workers.num={n}"] for a in ("--set", s)] + ["--out", str(out)]
        proc = _cli(args, plugin_dir, timeout=300)
        assert proc.returncode == 0, proc.stderr[-2000:]
        thetas.append(np.load(out / "theta.npy"))
    assert thetas[0].tobytes() == thetas[1].tobytes()
    rows = (tmp_path / "w2" / "metrics.jsonl").read_text().splitlines()
    assert len(rows) == 3 and '"config"' in (tmp_path / "w2" / "run.json").read_text()
    assert "name: hill" in (tmp_path / "w2" / "config.yaml").read_text()  # resumable by the same name
