"""Canonical (μ/μ_w, λ)-ES — Chrabaszcz et al. 2018, Algorithm 2.

    Initialize: w_i = (log(μ + 0.5) − log i) / Σ_j (log(μ + 0.5) − log j)      log_weights
    for t = 0, 1, ...
        for i = 1 ... λ: ε_i ~ N(0, I); s_i ← F(θ_t + σ ε_i)                     ask, then the runtime
        sort (ε_1 ... ε_λ) by s, best first                                       tell
        θ_{t+1} ← θ_t + σ Σ_{j=1..μ} w_j ε_j          (times lr, 1 in the paper)   tell
        optionally update σ                                                       _adapt_sigma (CSA)

The ε_i are slices of the shared noise table. CSA is the cumulative step-size adaptation
of Hansen & Ostermeier (1996) for isotropic mutations; the paper found it changes σ
negligibly at d = 1.7M, so it is off by default.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from es_ray.optimizers.base import ESOptimizer, check_noise, noise_param, param, rank_param, require
from es_ray.optimizers.estimators import log_weights
from es_ray.optimizers.noise import NoiseTable, Perturbation
from es_ray.optimizers.plan import StepPlan, make_plan


@dataclass(frozen=True)
class CanonicalParams:
    lam: int = param(50, "λ, offspring per generation (>= 2)")
    mu: int = param(10, "μ, parents recombined with log weights (1 <= μ <= λ)")
    sigma: float = param(0.1, "σ, mutation step size (> 0)")
    lr: float = param(1.0, "factor on σ·Σ w ε (the paper: 1)")
    csa: bool = param(False, "cumulative step-size adaptation of σ (the paper: off)")
    noise: str = noise_param()
    rank: int = rank_param()

    def check(self) -> None:
        require(self.lam >= 2, "lam", f"λ = {self.lam} is below 2", "an integer >= 2")
        require(
            1 <= self.mu <= self.lam,
            "mu",
            f"μ = {self.mu} is not in [1, λ = {self.lam}]",
            f"an integer in [1, {self.lam}]",
        )
        require(self.sigma > 0, "sigma", f"σ = {self.sigma} is not positive", "a number > 0")
        require(self.lr > 0, "lr", f"{self.lr} is not positive", "a number > 0")
        check_noise(self)


class CanonicalES(ESOptimizer):
    Params = CanonicalParams
    lowrank_noise = True
    theta_on_node = True

    def __init__(
        self, theta0: np.ndarray, noise: NoiseTable, lam: int, mu: int, sigma: float, lr: float = 1.0, csa: bool = False
    ):
        super().__init__(theta0, noise, lam, sigma)
        if not 1 <= mu <= lam:
            raise ValueError(f"μ = {mu} must be in [1, λ = {lam}]")
        self.mu, self.lr, self.csa = mu, lr, csa
        self.weights = log_weights(mu)
        d, mu_eff = theta0.size, 1.0 / np.sum(self.weights**2)
        self.c_sigma = (mu_eff + 2) / (d + mu_eff + 5)
        self.d_sigma = 1 + 2 * max(0.0, np.sqrt((mu_eff - 1) / (d + 1)) - 1) + self.c_sigma
        self.path_scale = np.sqrt(self.c_sigma * (2 - self.c_sigma) * mu_eff)
        self.chi_d = np.sqrt(d) * (1 - 1 / (4 * d) + 1 / (21 * d * d))  # E‖N(0, I)‖
        self.path = np.zeros(d, dtype=np.float32)

    def ask(self, rng: np.random.Generator) -> list[Perturbation]:
        return [Perturbation(int(i), +1) for i in self.noise.sample_indices(rng, self.lam)]

    def tell(self, offspring: Sequence[Perturbation], scores: Sequence[float]) -> float:
        """The update; returns the step's norm (see `apply`)."""
        return self.apply(self.plan(offspring, scores))

    def plan(self, offspring: Sequence[Perturbation], scores: Sequence[float], generation: int = 0) -> StepPlan:
        """The top μ by score, best first, each with w_j · sign; scale lr · σ."""
        s = self._check_told(offspring, scores)
        best_first = np.argsort(-s, kind="stable")[: self.mu]
        indices = [offspring[k].index for k in best_first]
        coeffs = [w * offspring[k].sign for w, k in zip(self.weights, best_first, strict=True)]
        return make_plan(generation, indices, coeffs, self.lr * self.sigma)

    def apply(self, plan: StepPlan) -> float:
        """θ += lr·σ·Σ_j w_j ε_j over the top μ only (μ slices read, never λ; low-rank: from the
        factors), a block at a time as the noise makes the sum (`accumulate`): no d-vector
        besides θ (and the CSA path). Returns the step's norm ‖θ_{t+1} − θ_t‖."""
        scale, squares = np.float32(plan.scale), {}

        def step(lo: int, hi: int, z: np.ndarray) -> None:
            if self.csa:  # the path reads z before it becomes the step
                path = self.path[lo:hi]
                path *= np.float32(1 - self.c_sigma)
                path += np.float32(self.path_scale) * z
            z *= scale
            self.theta[lo:hi] += z
            squares[lo] = float(np.dot(z, z))

        self.noise.accumulate(plan.indices, plan.coeffs, step)
        if self.csa:
            norm = path_norm(self.path)
            self.sigma *= float(np.exp(self.c_sigma / self.d_sigma * (norm / self.chi_d - 1)))
        return math.sqrt(sum(squares[lo] for lo in sorted(squares)))  # in block order, whatever the threads did

    def state_dict(self) -> dict:
        return {**super().state_dict(), "path": self.path}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        if self.csa or np.any(state["path"]):  # without CSA the path stays zero: its pages are never touched
            self.path[:] = state["path"]


def path_norm(path: np.ndarray, block: int = 1 << 18) -> float:
    """‖path‖ in float64, a block at a time (a float64 copy of the whole path would be 2 θ's)."""
    return math.sqrt(
        sum(
            float(np.dot(b, b)) for b in (path[lo : lo + block].astype(np.float64) for lo in range(0, path.size, block))
        )
    )
