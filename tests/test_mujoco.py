"""Continuous control: MuJoCo through gymnasium, the linear policy, Box actions, PGPE and ClipUp."""

import copy
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from es_ray.config import PolicyConfig, load_config
from es_ray.optimizers import make_optimizer
from es_ray.optimizers.noise import NoiseTable, make_table
from es_ray.optimizers.pgpe import PGPE
from es_ray.optimizers.steps import ClipUp
from es_ray.play.rollout import Evaluator, run_episode
from es_ray.policies import state as policy_state
from es_ray.policies.networks import LinearPolicy, make_policy
from es_ray.runtime.launch import run_training as train
from tests.helpers import assert_same_theta, quiet

ROOT = Path(__file__).resolve().parents[1]
QUIET = {"echo": quiet}
MUJOCO = ["Hopper-v5", "HalfCheetah-v5", "Walker2d-v5", "Ant-v5", "Humanoid-v5"]


# ---------------------------------------------------------------- ClipUp and PGPE, by hand and against EvoTorch


@pytest.mark.unit
def test_clipup_steps_as_its_algorithm_1_by_hand():
    rule = ClipUp(3, lr=0.5, max_speed=0.6, momentum=0.9)
    grads = [np.array([3.0, 4.0, 0.0]), np.array([0.0, 0.0, -2.0]), np.zeros(3), np.array([-1.0, 0.0, 0.0])]
    v = np.zeros(3)
    for g in grads:
        ascent = -g
        v = 0.9 * v + (0.5 * ascent / np.linalg.norm(ascent) if np.linalg.norm(ascent) > 0 else 0.0)
        if np.linalg.norm(v) > 0.6:
            v = 0.6 * v / np.linalg.norm(v)
        np.testing.assert_allclose(rule.step(g.astype(np.float32)), v, rtol=1e-6)
    assert np.linalg.norm(rule.v) <= 0.6 + 1e-6
    assert ClipUp.build(3, 0.1, 0.9).max_speed == pytest.approx(0.2)  # the paper's α = v_max / 2


@pytest.mark.unit
def test_pgpe_update_equals_evotorch_functional_pgpe_on_the_same_samples():
    """EvoTorch's functional PGPE told the very candidates es_ray's PGPE made (center ± σ ⊙ ε from
    the noise table): the new center and σ agree, generation after generation."""
    torch = pytest.importorskip("torch")
    funcpgpe = pytest.importorskip("evotorch.algorithms.functional")
    d, lam = 12, 10
    noise = NoiseTable(make_table(100_000, 3), d)
    theta0 = np.linspace(-1, 1, d).astype(np.float32)
    ours = PGPE(theta0, noise, lam=lam, radius_init=1.5, lr=0.05, max_speed=0.1, lr_sigma=0.1, sigma_max_change=0.2)
    ref = funcpgpe.pgpe(
        center_init=torch.tensor(theta0, dtype=torch.float64),
        center_learning_rate=0.05,
        stdev_learning_rate=0.1,
        objective_sense="max",
        optimizer="clipup",
        optimizer_config={"max_speed": 0.1, "momentum": 0.9},
        radius_init=1.5,
        stdev_max_change=0.2,
    )
    rng = np.random.default_rng(0)
    for _ in range(6):
        offspring = ours.ask(rng)
        candidates = np.stack([ours.candidate(p) for p in offspring]).astype(np.float64)
        scores = -np.sum((candidates - 0.3) ** 2, axis=1)  # a sphere around 0.3, maximised
        ref = funcpgpe.pgpe_tell(ref, torch.tensor(candidates), torch.tensor(scores))
        ours.tell(offspring, scores)
        np.testing.assert_allclose(ours.theta, ref.optimizer_state.center.numpy(), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(ours.scale, ref.stdev.numpy(), rtol=1e-5)


@pytest.mark.unit
def test_pgpe_resumes_from_its_state_dict_exactly():
    d = 20
    noise = NoiseTable(make_table(100_000, 1), d)
    a = PGPE(np.ones(d, np.float32), noise, lam=8)
    rng = np.random.default_rng(4)
    for _ in range(3):
        off = a.ask(rng)
        a.tell(off, [-float(np.sum(a.candidate(p) ** 2)) for p in off])
    b = PGPE(np.zeros(d, np.float32), noise, lam=8)
    b.load_state_dict(a.state_dict())
    for opt, r in ((a, copy.deepcopy(rng)), (b, copy.deepcopy(rng))):
        off = opt.ask(r)
        opt.tell(off, [-float(np.sum(opt.candidate(p) ** 2)) for p in off])
    assert a.theta.tobytes() == b.theta.tobytes() and a.scale.tobytes() == b.scale.tobytes()


# ---------------------------------------------------------------- policies on Box actions


@pytest.mark.unit
def test_linear_policy_acts_as_the_torch_layer_and_clips_to_the_bounds():
    obs_space = gym.spaces.Box(-np.inf, np.inf, (5,), np.float64)
    act_space = gym.spaces.Box(-0.4, np.array([0.4, 1.0, 2.0], np.float32), (3,), np.float32)
    policy = make_policy(PolicyConfig(name="linear", obs_norm=False), obs_space, act_space)
    assert isinstance(policy, LinearPolicy) and policy.num_params == 5 * 3 + 3
    assert not policy.init_theta(np.random.default_rng(0)).any()  # starts at θ = 0
    rng = np.random.default_rng(1)
    policy.set_flat(rng.standard_normal(policy.num_params).astype(np.float32))
    import torch
    from torch.nn import functional as F

    theta = torch.from_numpy(policy.get_flat())
    weight, bias = theta[:15].view(3, 5), theta[15:]  # torch.nn.Linear's order: weight, then bias
    for _ in range(20):
        obs = rng.standard_normal(5) * 3
        torch_out = F.linear(torch.tensor(obs, dtype=torch.float32)[None], weight, bias)[0].numpy()
        np.testing.assert_allclose(policy.outputs(obs), torch_out, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(
            policy.act(obs), np.clip(torch_out, act_space.low, act_space.high), rtol=1e-5, atol=1e-6
        )
    tanh = make_policy(PolicyConfig(name="linear", obs_norm=False, box_action="tanh"), obs_space, act_space)
    tanh.set_flat(policy.get_flat())
    a = tanh.act(obs)
    np.testing.assert_allclose(
        a, act_space.low + (np.tanh(torch_out) + 1) / 2 * (act_space.high - act_space.low), rtol=1e-5
    )


@pytest.mark.unit
def test_action_noise_only_in_training_episodes_and_drawn_from_the_episode_seed():
    config = load_config(
        None,
        [
            "env.id=Pendulum-v1",
            "env.max_episode_steps=30",
            "policy.name=linear",
            "policy.action_noise=0.3",
            "policy.obs_norm=false",
        ],
    )
    ev = Evaluator(config, None, {})
    ev.policy.set_flat(np.full(ev.policy.num_params, 0.1, np.float32))
    greedy = [run_episode(ev.env, ev.policy, 5)[0] for _ in range(2)]
    noisy = [run_episode(ev.env, ev.policy, 5, training=True)[0] for _ in range(2)]
    other = run_episode(ev.env, ev.policy, 6, training=True)[0]
    assert greedy[0] == greedy[1] and noisy[0] == noisy[1]  # the same seed, the same draws
    assert noisy[0] != greedy[0] and other != run_episode(ev.env, ev.policy, 6)[0]
    quiet = load_config(
        None, ["env.id=Pendulum-v1", "env.max_episode_steps=30", "policy.name=linear", "policy.obs_norm=false"]
    )
    ev0 = Evaluator(quiet, None, {})
    ev0.policy.set_flat(ev.policy.get_flat())
    assert run_episode(ev0.env, ev0.policy, 5, training=True)[0] == greedy[0]  # no noise configured: greedy


# ---------------------------------------------------------------- MuJoCo through es_ray.run and es_ray.evaluate


def mujoco_run(env_id, *sets):
    base = [
        f"env.id={env_id}",
        "env.max_episode_steps=40",
        "policy.name=linear",
        "policy.obs_norm_prob=0.5",
        "optimizer.name=pgpe",
        "optimizer.lam=6",
        "noise.size=2000000",
        "workers.chunk_size=1",
        "stop.generations=2",
        "stop.time_s=null",
        "stop.eval_return=null",
        "eval.episodes=1",
        "eval.num_cpus=0",
        "checkpoint.every=1",
        "checkpoint.keep=null",
    ]
    return load_config(None, base + list(sets))


@pytest.mark.parametrize("env_id", MUJOCO)
def test_each_mujoco_env_trains_and_evaluates(kept_actors, tmp_path, env_id):
    from es_ray.commands.evaluate import main as evaluate_main

    out = tmp_path / "run"
    last = train(mujoco_run(env_id, "workers.num=2"), out, **QUIET, actors=kept_actors)
    assert last["stop"] == "generations" and np.isfinite(last["eval_return"])
    state = policy_state.load(out / policy_state.STATE_FILE)
    env = gym.make(env_id)
    assert state["obs_mean"].shape == env.observation_space.shape and state["obs_count"] > 0
    assert evaluate_main([str(out), "--episodes", "2", "--workers", "1", "--out", str(tmp_path / "eval.json")]) == 0
    result = json.loads((tmp_path / "eval.json").read_text())
    assert len(result["returns"]) == 2 and all(np.isfinite(result["returns"]))


def test_hopper_theta_and_moments_identical_with_1_2_3_workers_and_after_resume(kept_actors, tmp_path):
    noisy = "policy.action_noise=0.05"  # the training episodes' action noise comes from their seeds
    quiet = {**QUIET, "actors": kept_actors}
    runs = []
    for n in (1, 2, 3):
        train(mujoco_run("Hopper-v5", f"workers.num={n}", "stop.generations=3", noisy), tmp_path / f"w{n}", **quiet)
        runs.append(tmp_path / f"w{n}")
    part = tmp_path / "part"
    train(mujoco_run("Hopper-v5", "workers.num=2", "stop.generations=1", noisy), part, **quiet)
    train(mujoco_run("Hopper-v5", "workers.num=3", "stop.generations=3", noisy), part, resume=True, **quiet)
    runs.append(part)
    theta = np.load(runs[0] / "theta.npy")
    state = policy_state.load(runs[0] / policy_state.STATE_FILE)
    assert np.any(theta != 0) and state["obs_count"] > 0
    assert_same_theta(*runs)
    for r in runs[1:]:
        assert policy_state.same_state(policy_state.load(r / policy_state.STATE_FILE), state), r


@pytest.mark.unit
def test_mujoco_configs_load_and_name_what_they_say():
    for name in ["hopper", "halfcheetah", "walker2d", "ant", "humanoid"]:
        c = load_config(ROOT / "configs" / "mujoco" / f"{name}.yaml")
        assert c.env.id in MUJOCO and c.policy.obs_norm is not False and c.env.max_episode_steps == 1000
    h = load_config(ROOT / "configs" / "mujoco" / "humanoid_openai.yaml")
    # The OpenAI starter's configurations/humanoid.json.
    assert h.env.id == "Humanoid-v5" and h.optimizer.name == "openai"
    assert h.optimizer.params.sigma == 0.02 and h.optimizer.params.lr == 0.01 and h.optimizer.params.step == "adam"
    assert h.optimizer.params.weight_decay == 0.005 and not h.optimizer.params.divide_by_sigma
    assert h.policy.obs_norm_prob == 0.01 and h.policy.action_noise == 0.01
    assert h.policy.hidden == [256, 256] and h.policy.activation == "tanh" and h.policy.box_action == "clip"
    make_optimizer(h.optimizer, np.zeros(10, np.float32), NoiseTable(make_table(1000, 0), 10))
