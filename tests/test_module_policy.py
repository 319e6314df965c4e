"""Your own network: any torch.nn.Module as `policy.name: package.module:MyNet`, built as
MyNet(observation_space, action_space, **policy.kwargs), its parameters views into the one
flat buffer, θ₀ its own initialisation under the run's seed, θ bit-identical across workers
and resume."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import es_ray
from es_ray.config import ConfigError, load_config
from es_ray.play.players import check_playable
from es_ray.policies.networks import ModulePolicy, make_policy
from es_ray.seeding import INIT, stream
from tests.helpers import assert_same_theta, quiet
from tests.user_plugins import TinyNet

ROOT = Path(__file__).resolve().parents[1]
CARTPOLE = gym.spaces.Box(-np.inf, np.inf, (4,), np.float32), gym.spaces.Discrete(2)
PENDULUM = gym.spaces.Box(-8.0, 8.0, (3,), np.float32), gym.spaces.Box(-2.0, 2.0, (1,), np.float32)


def policy_of(spaces, *sets):
    config = load_config(None, ["policy.name=tests.user_plugins:TinyNet", *sets])
    return make_policy(config.policy, *spaces)


@pytest.mark.unit
def test_theta0_is_the_modules_own_initialisation_under_the_run_seed():
    """Computed independently: torch seeded with the first draw of the run's INIT stream, then
    TinyNet(spaces, hidden=5) as torch would build it; the process's torch RNG is left alone."""
    policy = policy_of(CARTPOLE, "policy.kwargs={hidden: 5}")
    assert isinstance(policy, ModulePolicy) and policy.num_params == 4 * 5 + 5 + 5 * 2 + 2
    torch.manual_seed(1234)
    before = torch.random.get_rng_state()
    theta0 = policy.init_theta(stream(7, INIT))
    assert torch.equal(torch.random.get_rng_state(), before)
    torch.manual_seed(int(stream(7, INIT).integers(2**63)))
    expected = TinyNet(*CARTPOLE, hidden=5)
    flat = np.concatenate([p.detach().numpy().ravel() for p in expected.parameters()])
    assert theta0.dtype == np.float32 and theta0.tobytes() == flat.tobytes()
    assert policy.init_theta(stream(8, INIT)).tobytes() != theta0.tobytes()  # another seed, another θ₀


@pytest.mark.unit
def test_parameters_are_views_of_the_flat_buffer_and_outputs_become_actions():
    policy = policy_of(CARTPOLE)
    start, end = policy.flat.data_ptr(), policy.flat.data_ptr() + 4 * policy.num_params
    assert all(start <= p.data_ptr() < end for p in policy.module.parameters())
    theta = np.random.default_rng(0).standard_normal(policy.num_params).astype(np.float32)
    policy.flat_numpy[:] = theta  # one write, no copy per candidate: the module sees it
    obs = np.array([0.1, -0.2, 0.3, 0.05], np.float32)
    with torch.no_grad():
        twin = TinyNet(*CARTPOLE)
        torch.nn.utils.vector_to_parameters(torch.from_numpy(theta), twin.parameters())
        y = twin(torch.from_numpy(obs)[None])[0].numpy()
    assert policy.act(obs) == int(np.argmax(y))

    for box_action in ("clip", "tanh"):
        policy = policy_of(PENDULUM, f"policy.box_action={box_action}", "policy.obs_norm=false")
        policy.flat_numpy[:] = 0.3  # output y = 0.3 · Σ tanh(1.2) over 6 units + 0.3 ≈ 1.80
        action = policy.act(np.ones(3, np.float32))
        y = 0.3 * 6 * np.tanh(np.float32(1.2)) + 0.3
        assert action.shape == (1,) and action.dtype == np.float32
        expected = min(y, 2.0) if box_action == "clip" else 2.0 * np.tanh(y)  # Box [-2, 2]
        assert action[0] == pytest.approx(expected, rel=1e-5)
    clipped = policy_of(PENDULUM, "policy.obs_norm=false")
    clipped.flat_numpy[:] = 3.0  # y ≈ 20: clipped to the bound
    assert clipped.act(np.ones(3, np.float32))[0] == 2.0


@pytest.mark.unit
@pytest.mark.parametrize(
    "name, problem",
    [
        ("tests.user_plugins:TooFewOutputs", r"returned \(1, 1\) for one observation; Discrete\(2\) needs 2 outputs"),
        ("tests.user_plugins:NotAModule", "is not a torch.nn.Module subclass"),
        ("tests.user_plugins:nowhere", "has no attribute 'nowhere'"),
        ("no_such_package.nets:Net", "cannot import 'no_such_package.nets'"),
    ],
)
def test_a_network_that_does_not_fit_is_named_before_ray(name, problem):
    with pytest.raises(ConfigError, match=r"^policy\.name: .*" + problem):
        check_playable(load_config(None, [f"policy.name={name}"]))


@pytest.mark.slow
def test_a_module_policy_trains_bit_identically_on_1_and_2_workers_and_resumed(kept_actors, tmp_path):
    sets = {
        "policy.name": "tests.user_plugins:TinyNet",
        "policy.kwargs": {"hidden": 4},
        "optimizer.lam": 8,
        "optimizer.mu": 4,
        "noise.size": 100_000,
        "workers.chunk_size": 1,
        "eval.episodes": 1,
        "eval.num_cpus": 0,
        "env.max_episode_steps": 100,
        "stop.eval_return": None,
        "stop.generations": 3,
        "checkpoint.every": 1,
    }
    silent = {"echo": quiet, "actors": kept_actors}
    one = es_ray.train(
        ROOT / "configs/cartpole.yaml", overrides={**sets, "workers.num": 1}, out=tmp_path / "a", **silent
    )
    two = {**sets, "workers.num": 2, "stop.generations": 2}
    es_ray.train(ROOT / "configs/cartpole.yaml", overrides=two, out=tmp_path / "b", **silent)
    resumed = es_ray.train(resume=tmp_path / "b", overrides=["stop.generations=3"], **silent)
    assert_same_theta(one, resumed)
    assert json.loads(json.dumps(one.metrics[-1]["train_max"])) == resumed.metrics[-1]["train_max"]
    assert es_ray.load_policy(one).network.module.__class__.__name__ == "TinyNet"
