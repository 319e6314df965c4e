"""The Cross-Entropy Method with a diagonal Gaussian (Rubinstein 1999; as an ES in Szita &
Lőrincz 2006, "Learning Tetris Using the Noisy Cross-Entropy Method", with their added noise):

    z_k = μ + σ ⊙ ε_k,  ε_k ~ N(0, I) a noise-table slice, k = 1 … λ        ask / DiagonalSearch
    E = the ⌈ρλ⌉ best z_k (the elite)
    μ ← mean_E z = μ + σ ⊙ mean_E ε                                          tell, eq. (1)
    σ² ← var_E z + Z = σ² ⊙ (mean_E ε² − (mean_E ε)²) + Z                     tell, eq. (2)

Z = `extra_noise` keeps σ from collapsing early (Szita & Lőrincz's constant noise). Written
against es_ray's public strategy interface only: ESOptimizer, param/require, Perturbation and
DiagonalSearch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from es_ray.optimizers.base import ESOptimizer, param, require
from es_ray.optimizers.noise import Perturbation
from es_ray.optimizers.search import DiagonalSearch


@dataclass(frozen=True)
class CEMParams:
    lam: int = param(50, "λ, candidates per generation (>= 2)")
    sigma: float = param(0.5, "σ_0, the initial standard deviation of every coordinate (> 0)")
    elite_frac: float = param(0.2, "ρ, the fraction of candidates in the elite, in (0, 1]")
    extra_noise: float = param(0.0, "Z, variance added to σ² each generation (>= 0)")

    def check(self) -> None:
        require(self.lam >= 2, "lam", f"λ = {self.lam} is below 2", "an integer >= 2")
        require(self.sigma > 0, "sigma", f"σ = {self.sigma} is not positive", "a number > 0")
        require(0 < self.elite_frac <= 1, "elite_frac", f"{self.elite_frac}", "a number in (0, 1]")
        require(self.extra_noise >= 0, "extra_noise", f"{self.extra_noise} is negative", "a number >= 0")


class CEM(ESOptimizer):
    Params = CEMParams

    def __init__(self, theta0, noise, lam: int = 50, sigma: float = 0.5, elite_frac: float = 0.2, extra_noise=0.0):
        super().__init__(theta0, noise, lam, sigma)
        self.num_elite = max(1, math.ceil(elite_frac * lam))
        self.extra_noise = extra_noise
        self.scale = np.full(theta0.size, sigma, dtype=np.float64)  # σ, one per coordinate

    def ask(self, rng):
        return [Perturbation(int(i), +1) for i in self.noise.sample_indices(rng, self.lam)]

    def search_state(self) -> DiagonalSearch:
        return DiagonalSearch(self.theta, self.scale.astype(np.float32))

    def tell(self, offspring, scores):
        s = self._check_told(offspring, scores)  # NaN (a failed candidate) becomes −inf: never elite
        elite = np.argsort(-s, kind="stable")[: self.num_elite]
        mean_eps = np.zeros(self.theta.size)
        mean_sq = np.zeros(self.theta.size)
        for k in elite:  # the elite's slices, one at a time: nothing λ × d
            eps = self.noise.get(offspring[k].index).astype(np.float64)
            mean_eps += eps / self.num_elite
            mean_sq += eps * eps / self.num_elite
        step = (self.scale * mean_eps).astype(np.float32)  # eq. (1)
        self.theta += step
        variance = np.maximum(mean_sq - mean_eps**2, 0.0)
        self.scale = np.sqrt(self.scale**2 * variance + self.extra_noise)  # eq. (2)
        self.sigma = float(np.mean(self.scale))  # a summary for logs; the search uses the vector
        return step

    def state_dict(self):
        return {**super().state_dict(), "scale": self.scale.copy()}

    def load_state_dict(self, state):
        super().load_state_dict(state)
        self.scale = np.array(state["scale"], dtype=np.float64)
