"""Plug-ins from outside the package (es_ray.registry): an import path `package.module:Attribute`
or a name an installed distribution declares under an entry-point group, wherever a registered
name is accepted; a broken plug-in is one `error:` line before Ray starts."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from es_ray.config import ConfigError, load_config
from es_ray.registry import POLICIES, STRATEGIES
from tests.helpers import assert_same_theta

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


@pytest.mark.unit
def test_a_strategy_by_import_path_and_by_entry_point(plugin_dir):
    by_path = load_config(None, ["optimizer.name=my_plugin:HillClimber", "optimizer.lam=6"])
    assert type(by_path.optimizer.params).__name__ == "HillClimberParams" and by_path.optimizer.params.lam == 6
    assert "hill" in STRATEGIES.names() and "hill" in STRATEGIES
    by_name = load_config(None, ["optimizer.name=hill", "optimizer.sigma=0.2"])
    assert by_name.optimizer.params.sigma == 0.2 and STRATEGIES.get("hill").__name__ == "HillClimber"
    with pytest.raises(ConfigError, match=r"optimizer\.mu: not a parameter of hill"):
        load_config(None, ["optimizer.name=hill", "optimizer.mu=2"])


@pytest.mark.unit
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


@pytest.mark.unit
def test_a_policy_plugin_must_be_a_torch_module(plugin_dir):
    with pytest.raises(ConfigError, match=r"policy\.name: policy 'my_plugin:HillClimber': .* not a torch.nn.Module"):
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


ENVS = '''
"""A user's own environments, outside es_ray."""
import gymnasium as gym
import numpy as np


class Corridor(gym.Env):
    """Walk right along a corridor of `length` cells: +1 at the end, -0.01 a step."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, length=5):
        self.length = length

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = int(self.np_random.integers(0, 2))
        return self._obs(), {}

    def step(self, action):
        self.x = max(0, self.x + (1 if action == 1 else -1))
        done = self.x >= self.length
        return self._obs(), (1.0 if done else -0.01), done, False, {}

    def _obs(self):
        return np.array([self.x / self.length, 1.0], np.float32)


def make_corridor(length=5):
    return Corridor(length)


def not_an_env(**kwargs):
    return "corridor"


gym.register("Corridor-v0", entry_point=Corridor)
'''


@pytest.fixture
def env_dir(tmp_path, monkeypatch):
    (tmp_path / "my_envs.py").write_text(ENVS)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    sys.modules.pop("my_envs", None)
    import gymnasium as gym

    gym.envs.registry.pop("Corridor-v0", None)


@pytest.mark.unit
def test_your_own_environment_three_ways(env_dir):
    from es_ray.envs.make import check_env, make_env

    by_import = load_config(None, ["env.imports=[my_envs]", "env.id=Corridor-v0", "env.max_episode_steps=7"])
    by_id = load_config(None, ["env.id=my_envs:Corridor-v0", "env.kwargs={length: 3}"])
    by_make = load_config(None, ["env.make=my_envs:make_corridor", "env.kwargs={length: 9}"])
    for config in (by_import, by_id, by_make):
        check_env(config.env)
    env = make_env(by_import.env)
    env.reset(seed=0)
    steps = sum(1 for _ in iter(lambda: env.step(0)[3], True))  # truncated at the cap, walking left
    assert steps == 6 and env.spec.max_episode_steps == 7
    assert make_env(by_id.env).unwrapped.length == 3
    made = make_env(by_make.env)
    assert made.unwrapped.length == 9 and made._max_episode_steps == by_make.env.max_episode_steps


@pytest.mark.unit
@pytest.mark.parametrize(
    "sets,key,problem",
    [
        (["env.imports=[no_such_envs]"], "env.imports", "cannot import 'no_such_envs': ModuleNotFoundError"),
        (["env.id=no_such_envs:Corridor-v0"], "env.id", "cannot import 'no_such_envs'"),
        (["env.id=Corridor-v0"], "env.id", "unknown environment 'Corridor-v0'"),  # its module not imported
        (["env.make=my_envs:missing"], "env.make", "module 'my_envs' has no callable 'missing'"),
        (["env.make=my_envs"], "env.make", "is not package.module:function"),
        (["env.kwargs=[1, 2]"], "env.kwargs", "expected a mapping"),
    ],
)
def test_an_environment_that_cannot_be_made_is_a_config_error(env_dir, sets, key, problem):
    from es_ray.envs.make import check_env

    with pytest.raises(ConfigError, match=rf"^{key}: .*{problem}"):
        check_env(load_config(None, sets).env)


@pytest.mark.unit
def test_env_make_that_returns_no_env_is_named(env_dir):
    from es_ray.envs.make import make_env

    with pytest.raises(ConfigError, match=r"^env\.make: my_envs:not_an_env returned str"):
        make_env(load_config(None, ["env.make=my_envs:not_an_env"]).env)


@pytest.mark.slow
def test_your_own_strategy_on_your_own_environment_is_bit_identical_on_1_and_2_workers_and_resumed(
    plugin_dir, env_dir, ray_local, tmp_path
):
    """Through `python -m es_ray.run`: the strategy by its entry-point name, the environment by
    env.make; 1 worker on the command's own Ray (which inherits PYTHONPATH), 2 workers and the
    resume on the test run's Ray (--address; the plug-in folders reach its workers through
    --runtime-env); a broken env.make is refused before Ray."""
    sets = ["optimizer.name=hill", "optimizer.lam=6", "env.make=my_envs:make_corridor", "env.kwargs={length: 4}"]
    sets += ["env.max_episode_steps=30", "stop.eval_return=null", "noise.size=100000", "checkpoint.every=1"]
    sets += ["policy.hidden=[4]", "eval.num_cpus=0"]
    runtime_env = tmp_path / "runtime_env.yaml"
    runtime_env.write_text(f"env_vars: {{PYTHONPATH: '{plugin_dir}{os.pathsep}{env_dir}'}}\n")
    joined = ["--address", ray_local.get_runtime_context().gcs_address, "--runtime-env", str(runtime_env)]
    for n, generations, where in ((1, 3, []), (2, 2, joined)):  # 2 workers stop after 2, then resume to 3
        args = [a for s in [*sets, f"workers.num={n}", f"stop.generations={generations}"] for a in ("--set", s)]
        proc = _cli([*args, *where, "--out", str(tmp_path / f"w{n}")], plugin_dir, timeout=300)
        assert proc.returncode == 0, proc.stderr[-2000:]
    proc = _cli(["--resume", str(tmp_path / "w2"), "--set", "stop.generations=3", *joined], plugin_dir, timeout=300)
    assert proc.returncode == 0 and "resumed from checkpoint gen_000002" in proc.stdout, proc.stderr[-2000:]
    assert_same_theta(tmp_path / "w1", tmp_path / "w2")
    assert len((tmp_path / "w2" / "metrics.jsonl").read_text().splitlines()) == 3
    saved = (tmp_path / "w2" / "config.yaml").read_text()
    assert "name: hill" in saved and "make: my_envs:make_corridor" in saved  # resumable by the same names
    proc = _cli(["--set", "env.make=my_envs:missing", "--out", str(tmp_path / "bad")], plugin_dir)
    assert proc.returncode == 2 and proc.stderr.startswith("error: env.make: "), proc.stderr


# ------------------------------------------------------ a strategy's declared capabilities
# Each strategy of tests/user_strategies.py is named by one line (its import path, as an entry
# point would name it), and the checks read only what its class declares.


def _strategy_config(name: str, *sets: str):
    from es_ray.config import load_config

    return load_config(None, [f"optimizer.name=tests.user_strategies:{name}", "optimizer.lam=4", *sets])


@pytest.mark.unit
def test_a_strategy_without_declarations_gets_none_of_the_capabilities():
    from es_ray.config import ConfigError

    assert _strategy_config("Hill").optimizer.lowrank_rank is None  # plays full rank
    with pytest.raises(ConfigError, match="workers.lockstep") as refused:
        _strategy_config("Hill", "workers.lockstep=2")
    assert "canonical, openai" in str(refused.value) and "Hill" not in refused.value.allowed
    with pytest.raises(ConfigError, match="workers.theta: node with strategy tests.user_strategies:Hill"):
        _strategy_config("Hill", "workers.theta=node", "workers.dispatch=per_node")  # has plan() but does not say so


@pytest.mark.unit
def test_declared_capabilities_are_accepted():
    lowrank = _strategy_config("LowRankHill", "optimizer.noise=lowrank", "optimizer.rank=2", "workers.lockstep=2")
    assert lowrank.optimizer.lowrank_rank == 2 and lowrank.workers.lockstep == 2
    node = _strategy_config("NodeHill", "workers.theta=node", "workers.dispatch=per_node")
    assert node.workers.theta == "node"
    versioned = _strategy_config("VersionedHill", "optimizer.version=normalised")
    assert versioned.optimizer.obs_norm is True and versioned.policy.obs_norm is True  # filled in from the version


@pytest.mark.unit
def test_a_declared_play_refuses_a_policy_that_plays_otherwise():
    from es_ray.config import ConfigError

    with pytest.raises(ConfigError, match="policy.obs_norm: True, but optimizer .* version raw plays raw"):
        _strategy_config("VersionedHill", "policy.obs_norm=true")


@pytest.mark.unit
@pytest.mark.parametrize(
    ("name", "said"),
    [
        ("ClaimsNodeWithoutPlan", "declares theta_on_node, so it needs plan() and apply()"),
        ("ClaimsLowRankWithoutKeys", "declares lowrank_noise, so its Params need the fields noise and rank"),
    ],
)
def test_a_declaration_the_class_cannot_keep_is_refused_when_named(name, said):
    from es_ray.config import ConfigError

    with pytest.raises(ConfigError, match="optimizer.name") as refused:
        _strategy_config(name)
    assert said in str(refused.value)
