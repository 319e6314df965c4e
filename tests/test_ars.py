"""ARS (Mania, Guy & Recht 2018, Algorithm 2): one update against the equations written out, its
variants (V1 / V2, -t), its config, and whole runs bit-identical on 1, 2 and 3 workers and after
a resume, observation moments included."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from es_ray.config import ConfigError, load_config
from es_ray.optimizers import make_optimizer
from es_ray.optimizers.ars import ARS
from es_ray.optimizers.noise import NoiseTable, make_table
from es_ray.policies import state as policy_state
from es_ray.runtime.launch import run_training
from tests.helpers import assert_same_theta, quiet

ROOT = Path(__file__).resolve().parents[1]


def by_hand(theta, deltas, r_plus, r_minus, alpha, b):
    """Algorithm 2's step, line by line: sort the directions by max(r⁺, r⁻), keep the b best,
    σ_R the standard deviation of those 2b returns, θ + α/(b σ_R) Σ (r⁺ − r⁻) δ."""
    best = [max(p, m) for p, m in zip(r_plus, r_minus, strict=True)]
    order = sorted(range(len(best)), key=lambda k: -best[k])[:b]
    used = [r_plus[k] for k in order] + [r_minus[k] for k in order]
    mean = sum(used) / len(used)
    sigma_r = (sum((x - mean) ** 2 for x in used) / len(used)) ** 0.5
    total = np.zeros(theta.size)
    for k in order:
        total += (r_plus[k] - r_minus[k]) * deltas[k].astype(np.float64)
    return theta.astype(np.float64) + alpha / (b * sigma_r) * total


@pytest.mark.unit
@pytest.mark.parametrize("top", [None, 3])
def test_one_update_follows_algorithm_2(top):
    dim, n = 7, 6
    table = make_table(20_000, 3)
    noise = NoiseTable(table, dim)
    theta0 = np.random.default_rng(0).standard_normal(dim).astype(np.float32)
    opt = ARS(theta0, noise, lam=2 * n, top=top, lr=0.05, sigma=0.1, batch_size=4)  # batches of 4 slices
    offspring = opt.ask(np.random.default_rng(1))
    assert [p.sign for p in offspring] == [1, -1] * n and offspring[0].index == offspring[1].index
    target = np.linspace(-1, 1, dim)
    scores = [-float(np.sum((opt.candidate(p) - target) ** 2)) for p in offspring]
    for p in offspring:  # the candidates are θ ± ν δ, δ the noise-table slice
        np.testing.assert_allclose(opt.candidate(p), theta0 + p.sign * 0.1 * noise.get(p.index), rtol=1e-6)
    deltas = [noise.get(p.index) for p in offspring[0::2]]
    expected = by_hand(theta0, deltas, scores[0::2], scores[1::2], 0.05, top or n)
    step = opt.tell(offspring, scores)
    np.testing.assert_allclose(opt.theta, expected, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(step, expected - theta0, rtol=1e-4, atol=1e-6)


@pytest.mark.unit
@pytest.mark.parametrize(("dim", "slices", "batch_size"), [(7, 5, 4), (40_000, 70, 32), (1, 1, 32)])
def test_the_step_sum_without_squares_is_the_full_sums_first_bit_for_bit(dim, slices, batch_size):
    """ARS asks es_ray.optimizers.sep_cma.weighted_sums for Σ c ε only (no Σ c ε², half the
    work): the same bits as the first sum of the full call, so ARS's θ is what it was."""
    from es_ray.optimizers.estimators import weighted_sums

    noise = NoiseTable(make_table(200_000, 1), dim)
    rng = np.random.default_rng(dim)
    indices, coeffs = list(noise.sample_indices(rng, slices)), rng.standard_normal(slices)
    first, second = weighted_sums(noise, indices, coeffs, batch_size)
    alone, none = weighted_sums(noise, indices, coeffs, batch_size, squares=False)
    assert none is None and second is not None and alone.tobytes() == first.tobytes()


@pytest.mark.unit
def test_the_top_directions_are_those_with_the_best_side_and_failed_ones_are_left_out():
    from es_ray.optimizers.ars import top_directions

    plus = np.array([1.0, 5.0, -1.0, 2.0, np.nan])
    minus = np.array([4.0, 0.0, 3.0, 2.5, 9.0])
    assert top_directions(plus, minus, 2).tolist() == [1, 0]  # max 5, then 4
    assert top_directions(plus, minus, 5).tolist() == [1, 0, 2, 3]  # the NaN direction never
    dim = 3
    opt = ARS(np.zeros(dim, np.float32), NoiseTable(make_table(1000, 0), dim), lam=4, top=None, lr=0.1, sigma=0.1)
    offspring = opt.ask(np.random.default_rng(0))
    assert not opt.tell(offspring, [1.0, 1.0, 1.0, 1.0]).any()  # σ_R = 0: no information, no step
    assert not opt.tell(offspring, [np.nan, 1.0, 2.0, np.nan]).any()  # no direction with two returns
    step = opt.tell(offspring, [np.nan, 1.0, 3.0, 2.0])  # the second direction alone: b = 1
    np.testing.assert_allclose(step, 0.1 / (1 * 0.5) * (3.0 - 2.0) * opt.noise.get(offspring[2].index), rtol=1e-6)


@pytest.mark.unit
def test_ars_config_and_its_errors():
    hopper = load_config(None, ["env.id=Hopper-v5", "policy.name=linear", "optimizer.name=ars", "optimizer.top=4"])
    assert hopper.optimizer.params.version == "v2" and hopper.policy.obs_norm is True  # V2: normalised
    v1 = load_config(None, ["env.id=Hopper-v5", "policy.name=linear", "optimizer.name=ars", "optimizer.version=v1"])
    assert v1.policy.obs_norm is False
    with pytest.raises(ConfigError, match="optimizer.top: b = 9 with N = λ/2 = 8"):
        load_config(None, ["optimizer.name=ars", "optimizer.top=9"])
    with pytest.raises(ConfigError, match="optimizer.lam: λ = 7 is not an even number"):
        load_config(None, ["optimizer.name=ars", "optimizer.lam=7"])
    with pytest.raises(ConfigError, match="optimizer.version: unknown version 'v3'"):
        load_config(None, ["optimizer.name=ars", "optimizer.version=v3"])
    with pytest.raises(ConfigError, match="policy.obs_norm: True, but optimizer ars version v1 plays raw"):
        load_config(None, ["optimizer.name=ars", "optimizer.version=v1", "policy.obs_norm=true"])
    opt = make_optimizer(hopper.optimizer, np.zeros(5, np.float32), NoiseTable(make_table(1000, 0), 5))
    assert isinstance(opt, ARS) and opt.top == 4 and opt.sigma == hopper.optimizer.params.sigma


def hopper(*sets: str):
    base = [
        "env.id=Hopper-v5",
        "env.max_episode_steps=40",
        "policy.name=linear",
        "policy.obs_norm_prob=1.0",
        "policy.action_noise=0.05",
        "env.reward_shift=1",  # as configs/mujoco/hopper_ars.yaml
        "optimizer.name=ars",
        "optimizer.lam=8",
        "optimizer.top=3",
        "noise.size=2000000",
        "workers.chunk_size=1",
        "stop.time_s=null",
        "stop.eval_return=null",
        "eval.episodes=1",
        "eval.num_cpus=0",
        "checkpoint.every=1",
    ]
    return load_config(None, base + list(sets))


@pytest.mark.slow
def test_ars_v2_theta_and_moments_identical_on_1_2_3_workers_and_after_resume(kept_actors, tmp_path):
    silent = {"echo": quiet, "actors": kept_actors}
    runs = []
    for n in (1, 3):
        run_training(hopper(f"workers.num={n}", "stop.generations=3"), tmp_path / f"w{n}", **silent)
        runs.append(tmp_path / f"w{n}")
    part = tmp_path / "part"
    run_training(hopper("workers.num=2", "stop.generations=1"), part, **silent)
    run_training(hopper("workers.num=3", "stop.generations=3"), part, resume=True, **silent)
    runs.append(part)
    theta = np.load(runs[0] / "theta.npy")
    state = policy_state.load(runs[0] / policy_state.STATE_FILE)
    assert np.any(theta != 0) and state["obs_count"] > 3 * 8 * 10  # every step of 3 × 8 episodes
    assert_same_theta(*runs)
    for r in runs[1:]:
        assert policy_state.same_state(policy_state.load(r / policy_state.STATE_FILE), state), r


# Mania, Guy & Recht 2018, Table 9 (ARS V2-t): N, b, α, ν per environment.
PAPER_V2_T = {
    "hopper": (8, 4, 0.01, 0.025),
    "halfcheetah": (32, 4, 0.02, 0.03),
    "walker2d": (40, 30, 0.025, 0.01),
    "ant": (60, 20, 0.015, 0.025),
    "humanoid": (230, 230, 0.02, 0.0075),
}
SHIFT = {"hopper": 1, "halfcheetah": 0, "walker2d": 1, "ant": 1, "humanoid": 5}  # the authors' code, --shift


@pytest.mark.unit
@pytest.mark.parametrize("name", sorted(PAPER_V2_T))
def test_the_ars_configs_carry_the_papers_hyperparameters(name):
    config = load_config(ROOT / "configs" / "mujoco" / f"{name}_ars.yaml")
    n, b, alpha, nu = PAPER_V2_T[name]
    o = config.optimizer.params
    assert config.optimizer.name == "ars" and (o.lam, o.top, o.lr, o.sigma, o.version) == (2 * n, b, alpha, nu, "v2")
    assert config.policy.name == "linear" and config.policy.obs_norm and config.policy.obs_norm_prob == 1.0
    assert config.env.max_episode_steps == 1000 and config.env.id.endswith("-v5") and config.stop.time_s == 600
    assert config.env.reward_shift == SHIFT[name]


def test_the_reward_shift_is_taken_out_of_training_episodes_only():
    """env.reward_shift: a training episode's return is the env's minus shift × steps; θ played
    for evaluation gets the env's own."""
    from es_ray.config import load_config as load
    from es_ray.optimizers.noise import Perturbation
    from es_ray.optimizers.search import IsotropicSearch
    from es_ray.play.protocol import Offspring
    from es_ray.play.rollout import Evaluator

    scores = {}
    for shift in (0.0, 1.0):
        sets = ["env.id=Hopper-v5", "env.max_episode_steps=30", "policy.name=linear", "policy.obs_norm=false"]
        evaluator = Evaluator(load(None, [*sets, f"env.reward_shift={shift}"]), make_table(10_000, 0))
        search = IsotropicSearch(np.zeros(evaluator.policy.num_params, np.float32), 0.1)
        train = evaluator.play(search, Offspring(0, Perturbation(5, 1), 123), training=True)
        test = evaluator.play(search, Offspring(0, Perturbation(5, 1), 123), training=False)
        scores[shift] = (train, test)
    (train0, test0), (train1, test1) = scores[0.0], scores[1.0]
    assert train1.steps == train0.steps > 0 and train1.ret == pytest.approx(train0.ret - train0.steps)
    assert test1.ret == test0.ret == train0.ret


@pytest.mark.unit
def test_plot_leaves_out_the_evaluation_panels_of_runs_without_evaluations_and_names_the_steps(tmp_path):
    """Runs without an evaluation worker have no eval_return rows: one row of panels, not an
    empty one; outside Atari the step axis is environment steps."""
    import json

    from es_ray.analysis.curves import panels, plot

    rows = [{"frames": 1000 * g, "time_s": g, "train_mean": float(g), "eval_return": None} for g in range(4)]
    assert panels([rows], ["HalfCheetah-v5"]) == ([("train_mean", "train mean return")], "environment steps")
    evaluated = [{**r, "eval_return": 2.0} for r in rows]
    keys, steps = panels([rows, evaluated], ["ALE/Pong-v5", "ALE/Pong-v5"])
    assert [k for k, _ in keys] == ["eval_return", "train_mean"] and steps == "training frames"
    assert panels([rows], ["Hopper-v5", "ALE/Pong-v5"])[1] == "frames (Atari) or steps"
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (run / "run.json").write_text(json.dumps({"config": {"env": {"id": "HalfCheetah-v5"}}}))
    out = plot([run], tmp_path / "curves.png")
    import matplotlib.image

    height, width = matplotlib.image.imread(out).shape[:2]
    assert width == 1210 and height == 440  # 11 × 4 inches at 110 dpi: one row of panels
