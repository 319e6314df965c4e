"""Playing episodes: one environment, one policy network, the noise table. No Ray here."""
from __future__ import annotations

import numpy as np
import torch

from .config import Config
from .envs import make_env
from .noise import NoiseTable, Perturbation
from .policies import FlatPolicy, make_policy
from .protocol import Offspring, Score


def run_episode(env, policy: FlatPolicy, seed: int) -> tuple[float, int]:
    """Greedy episode from `env.reset(seed=seed)` until termination or the env's step cap."""
    obs, _ = env.reset(seed=int(seed))
    total, steps = 0.0, 0
    while True:
        obs, reward, terminated, truncated, _ = env.step(policy.act(obs))
        total += float(reward)
        steps += 1
        if terminated or truncated:
            return total, steps


def build_policy(config: Config, env) -> FlatPolicy:
    return make_policy(config.policy, env.observation_space, env.action_space)


class Evaluator:
    """What a worker holds for its whole life: env, policy, noise table."""

    def __init__(self, config: Config, table: np.ndarray):
        torch.set_num_threads(1)  # one core per worker; Ray gives each worker one CPU
        self.env = make_env(config.env)
        self.policy = build_policy(config, self.env)
        self.noise = NoiseTable(table, self.policy.num_params)

    def score(self, theta: np.ndarray, sigma: float, offspring: Offspring) -> Score:
        self.noise.perturb(theta, offspring.perturbation, sigma, out=self.policy.flat_numpy)
        ret, steps = run_episode(self.env, self.policy, offspring.env_seed)
        return Score(offspring.id, ret, steps)

    def score_theta(self, theta: np.ndarray, seed: int) -> Score:
        return self.score(theta, 0.0, Offspring(0, Perturbation(0, 0), seed))
