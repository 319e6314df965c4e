"""The MLP computed in numpy (`policy.backend: numpy`, the default) and through torch.nn layers
(`torch`, as es_ray 0.2): the same parameters and θ₀, outputs equal to an independent torch
computation, workers of a numpy MLP without torch, and runs saved by 0.2 resuming as they ran."""

from __future__ import annotations

import json
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from torch import nn

from es_ray.api import prepare
from es_ray.config import ConfigError, PolicyConfig, load_config
from es_ray.policies.make import make_policy
from es_ray.policies.mlp import LinearPolicy, MLPPolicy
from es_ray.policies.torch_policy import TorchMLPPolicy
from es_ray.runtime.launch import run_training
from tests.helpers import edit_saved_configs, quiet, small_cartpole

TORCH_ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}
SHAPES = [  # observation size, hidden layers, action space
    (4, [16], gym.spaces.Discrete(2)),
    (17, [64, 64], gym.spaces.Box(-1, 1, (6,), np.float32)),
    (376, [256, 256], gym.spaces.Box(-0.4, 0.4, (17,), np.float32)),
]


def torch_layers(obs_dim: int, hidden: list[int], outputs: int, activation: str, theta: np.ndarray) -> nn.Sequential:
    """The network written out in torch.nn, its parameters filled from θ in their own order."""
    layers, width = [], obs_dim
    for h in hidden:
        layers += [nn.Linear(width, h), TORCH_ACTIVATIONS[activation]()]
        width = h
    net = nn.Sequential(*layers, nn.Linear(width, outputs))
    offset = 0
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(torch.from_numpy(theta[offset : offset + p.numel()]).view_as(p))
            offset += p.numel()
    assert offset == theta.size
    return net


def outputs_of(space) -> int:
    return int(space.n) if isinstance(space, gym.spaces.Discrete) else int(np.prod(space.shape))


@pytest.mark.unit
@pytest.mark.parametrize("activation", ["tanh", "relu", "elu"])
@pytest.mark.parametrize("obs_dim,hidden,space", SHAPES)
def test_the_numpy_mlp_computes_what_torch_nn_layers_compute(obs_dim, hidden, space, activation):
    rng = np.random.default_rng(obs_dim)
    policy = MLPPolicy(obs_dim, space, hidden, activation)
    theta = (rng.standard_normal(policy.num_params) * 0.3).astype(np.float32)
    policy.set_flat(theta)
    net = torch_layers(obs_dim, hidden, outputs_of(space), activation, theta)
    assert policy.param_shapes() == [tuple(p.shape) for p in net.parameters()]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # ELU on large inputs: no overflow in expm1
        for scale in (0.1, 3.0, 100.0):
            for _ in range(10):
                obs = rng.standard_normal(obs_dim) * scale
                with torch.inference_mode():
                    want = net(torch.tensor(obs, dtype=torch.float32)[None])[0].numpy()
                got = policy.outputs(obs)
                assert got.dtype == np.float32 and got.shape == want.shape
                np.testing.assert_allclose(got, want, rtol=2e-5, atol=2e-5 * max(1.0, float(np.abs(want).max())))


@pytest.mark.unit
@pytest.mark.parametrize("obs_dim,hidden,space", SHAPES)
def test_the_torch_backend_is_the_mlp_of_es_ray_0_2_bit_for_bit(obs_dim, hidden, space):
    """`policy.backend: torch` builds torch.nn.Linear layers (0.2's network): its outputs are
    those layers' bit for bit; both backends lay θ out alike and draw the same θ₀."""
    cfg = PolicyConfig(name="mlp", hidden=hidden, backend="torch", obs_norm=False)
    observation_space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float64)
    old = make_policy(cfg, observation_space, space)
    new = make_policy(PolicyConfig(name="mlp", hidden=hidden, obs_norm=False), observation_space, space)
    assert type(old) is TorchMLPPolicy and type(new) is MLPPolicy
    theta0 = old.init_theta(np.random.default_rng(3))
    assert theta0.tobytes() == new.init_theta(np.random.default_rng(3)).tobytes()
    assert old.param_shapes() == new.param_shapes()
    old.set_flat(theta0 + 0.1)
    net = torch_layers(obs_dim, hidden, outputs_of(space), "tanh", theta0 + 0.1)
    rng = np.random.default_rng(4)
    for _ in range(20):
        obs = rng.standard_normal(obs_dim)
        with torch.inference_mode():
            want = net(torch.tensor(obs, dtype=torch.float32)[None])[0].numpy()
        assert old.outputs(obs).tobytes() == want.tobytes()
    for backend in ("numpy", "torch"):  # linear is numpy either way, as it was in 0.2
        linear = make_policy(PolicyConfig(name="linear", backend=backend), observation_space, space)
        assert type(linear) is LinearPolicy


@pytest.mark.unit
def test_backend_keys_saved_configs_and_sweeps():
    assert load_config(None).policy.backend == "numpy"
    with pytest.raises(ConfigError, match="policy.backend") as err:
        load_config(None, ["policy.backend=jax"])
    assert "numpy | torch" in str(err.value)
    from es_ray.commands import tune
    from es_ray.config import build_config, to_dict

    data = to_dict(load_config(None))
    del data["policy"]["backend"]  # what a config.yaml of es_ray 0.2 holds
    assert build_config(json.loads(json.dumps(data)), saved=True).policy.backend == "torch"
    assert build_config(json.loads(json.dumps(data))).policy.backend == "numpy"  # a new config's default
    # a sweep's base written before the key, and 0.2.0's KEY=VALUE sweeps: their trials resume with torch
    assert tune.trial_config_of({"base": data, "overrides": {"seed": 2}}).policy.backend == "torch"
    assert tune.trial_config_of({"sets": ["seed=1"], "overrides": {}}).policy.backend == "torch"
    atari = tune.trial_config_of({"sets": ["env.id=ALE/Pong-v5"], "overrides": {}})  # read as 0.2.0 played it
    assert atari.policy.backend == "torch" and atari.env.reset == "reload" and atari.env.preprocessing == "gymnasium"
    base = tune.resolved_base(None, ["stop.generations=2"])  # a sweep started now keeps numpy
    assert tune.trial_config_of({"base": base, "overrides": {}}).policy.backend == "numpy"


@pytest.mark.slow
def test_numpy_mlp_workers_import_no_torch(kept_actors, tmp_path):
    """New workers of a numpy MLP run never load torch (seconds of CPU each); the same kept
    workers load it for a `policy.backend: torch` run."""
    import ray

    kept_actors.end()  # new worker processes: none kept from a test that loaded torch
    run_training(small_cartpole(["optimizer.name=canonical"], 2, 1), tmp_path / "np", echo=quiet, actors=kept_actors)
    modules = ray.get(kept_actors.driver.worker_modules.remote())
    assert len(modules) == 2 and not any("torch" in m for m in modules)
    config = small_cartpole(["optimizer.name=canonical"], 2, 1, "policy.backend=torch")
    run_training(config, tmp_path / "torch", echo=quiet, actors=kept_actors)
    assert all("torch" in m for m in ray.get(kept_actors.driver.worker_modules.remote()))


def pendulum(workers: int, generations: int, *extra: str):
    """Box observations and actions (observation moments on): the backend changes the episodes."""
    return small_cartpole(
        ["optimizer.name=canonical", "optimizer.lam=8", "optimizer.mu=4"],
        workers,
        generations,
        "env.id=Pendulum-v1",
        "env.max_episode_steps=60",
        *extra,
    )


@pytest.mark.slow
def test_a_run_saved_by_0_2_resumes_with_torch_layers_and_the_torch_backend_is_worker_count_independent(
    kept_actors, tmp_path
):
    """A torch-backend run on 1 and on 2 workers ends on the same θ and moments; one whose saved
    configs lack policy.backend (as es_ray 0.2 wrote them) resumes with torch and ends there
    too, which is not where the numpy run of the same seed ends."""
    whole, one, old, new = (tmp_path / n for n in ("whole", "one", "old", "new"))
    run_training(pendulum(2, 3, "policy.backend=torch"), whole, echo=quiet, actors=kept_actors)
    run_training(pendulum(1, 3, "policy.backend=torch"), one, echo=quiet, actors=kept_actors)
    run_training(pendulum(2, 2, "policy.backend=torch"), old, echo=quiet, actors=kept_actors)
    edit_saved_configs(old, lambda data: data["policy"].pop("backend"))
    config, _ = prepare(resume=old, overrides=["stop.generations=3"], echo=quiet)
    assert config.policy.backend == "torch"
    run_training(config, old, echo=quiet, resume=True, actors=kept_actors)
    run_training(pendulum(2, 3), new, echo=quiet, actors=kept_actors)

    def ended(run):
        return (run / "theta.npy").read_bytes(), dict(np.load(run / "policy_state.npz"))

    (theta, state), numpy_end = ended(whole), ended(new)
    for run in (one, old):
        other_theta, other_state = ended(run)
        assert other_theta == theta and state.keys() == other_state.keys()
        assert all(state[k].tobytes() == other_state[k].tobytes() for k in state)
    assert any(state[k].tobytes() != numpy_end[1][k].tobytes() for k in state)


OUTPUTS_WITH_THREADS = """
import sys
import gymnasium as gym
import numpy as np
from es_ray.policies.mlp import MLPPolicy
policy = MLPPolicy(376, gym.spaces.Box(-1, 1, (17,), np.float32), [256, 256])
rng = np.random.default_rng(0)
policy.set_flat(policy.init_theta(rng))
sys.stdout.write(np.stack([policy.outputs(rng.standard_normal(376)) for _ in range(50)]).tobytes().hex())
"""


def test_the_numpy_mlp_gives_the_same_bits_with_any_number_of_blas_threads():
    """Ray gives a worker one thread (OMP_NUM_THREADS=1); a process of the user's may run BLAS on
    every core: its products above OpenBLAS's threading threshold (m·n ≥ 9,216) must not
    depend on that, or `evaluate` in a notebook would play other actions than a worker."""
    import os
    import subprocess
    import sys

    def outputs(threads: int) -> str:
        env = {**os.environ, "OPENBLAS_NUM_THREADS": str(threads), "OMP_NUM_THREADS": str(threads)}
        run = subprocess.run([sys.executable, "-c", OUTPUTS_WITH_THREADS], env=env, capture_output=True, text=True)
        assert run.returncode == 0, run.stderr
        return run.stdout

    one = outputs(1)
    assert len(one) == 50 * 17 * 4 * 2 and outputs(2) == one == outputs(4)
