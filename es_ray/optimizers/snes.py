"""SNES — Schaul, Glasmachers & Schmidhuber 2011, "High Dimensions and Heavy Tails for Natural
Evolution Strategies": separable NES with one step size per coordinate.

    s_k ~ N(0, I)  (noise-table slices);  z_k = μ + σ ⊙ s_k                        ask / DiagonalSearch
    sort by score, best first; u_k = max(0, ln(λ/2 + 1) − ln k) / Σ_j max(0, …) − 1/λ   utilities
    ∇_μ J = Σ_k u_k s_k;   ∇_σ J = Σ_k u_k (s_k² − 1)                                  tell
    μ ← μ + η_μ σ ⊙ ∇_μ J;   σ ← σ ⊙ exp(η_σ / 2 · ∇_σ J)

with η_μ = 1 and η_σ = (3 + ln d) / (5 √d) by default (the paper's Table 1). The utilities sum
to 0, so ∇_σ J = Σ u_k s_k². Both sums read the λ slices in batches: nothing λ × d.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from es_ray.optimizers.base import ESOptimizer, param, require
from es_ray.optimizers.estimators import weighted_sums
from es_ray.optimizers.noise import NoiseTable, Perturbation
from es_ray.optimizers.search import DiagonalSearch


@dataclass(frozen=True)
class SNESParams:
    lam: int = param(50, "λ, offspring per generation (>= 2; the paper's default is 4 + ⌊3 ln d⌋)")
    sigma: float = param(0.1, "σ_0, the initial step size of every coordinate (> 0)")
    lr_mean: float = param(1.0, "η_μ, learning rate of the mean (the paper: 1)")
    lr_sigma: float | None = param(None, "η_σ, learning rate of σ (null: (3 + ln d) / (5 √d))")
    batch_size: int = param(32, "noise slices stacked per matrix product when summing")

    def check(self) -> None:
        require(self.lam >= 2, "lam", f"λ = {self.lam} is below 2", "an integer >= 2")
        require(self.sigma > 0, "sigma", f"σ = {self.sigma} is not positive", "a number > 0")
        require(self.lr_mean > 0, "lr_mean", f"{self.lr_mean} is not positive", "a number > 0")
        require(
            self.lr_sigma is None or self.lr_sigma > 0,
            "lr_sigma",
            f"{self.lr_sigma} is not positive",
            "a number > 0, or null",
        )
        require(self.batch_size >= 1, "batch_size", f"{self.batch_size} is below 1", "an integer >= 1")


def utilities(lam: int) -> np.ndarray:
    """Fitness shaping: u_k for the k-th best of λ (k = 1 … λ); they sum to 0."""
    raw = np.maximum(0.0, np.log(lam / 2 + 1) - np.log(np.arange(1, lam + 1)))
    return raw / raw.sum() - 1 / lam


class SNES(ESOptimizer):
    Params = SNESParams

    def __init__(
        self,
        theta0: np.ndarray,
        noise: NoiseTable,
        lam: int,
        sigma: float,
        lr_mean: float = 1.0,
        lr_sigma: float | None = None,
        batch_size: int = 32,
    ):
        super().__init__(theta0, noise, lam, sigma)
        d = theta0.size
        self.lr_mean, self.batch_size = lr_mean, batch_size
        self.lr_sigma = lr_sigma if lr_sigma is not None else (3 + np.log(d)) / (5 * np.sqrt(d))
        self.utilities = utilities(lam)
        self.scale = np.full(d, sigma, dtype=np.float64)  # σ, one per coordinate

    def ask(self, rng: np.random.Generator) -> list[Perturbation]:
        return [Perturbation(int(i), +1) for i in self.noise.sample_indices(rng, self.lam)]

    def search_state(self) -> DiagonalSearch:
        return DiagonalSearch(self.theta, self.scale.astype(np.float32))

    def tell(self, offspring: Sequence[Perturbation], scores: Sequence[float]) -> np.ndarray:
        s = self._check_told(offspring, scores)
        best_first = np.argsort(-s, kind="stable")
        grad_mean, grad_sq = weighted_sums(
            self.noise, [offspring[k].index for k in best_first], self.utilities, self.batch_size
        )
        step = (self.lr_mean * self.scale * grad_mean).astype(np.float32)
        self.theta += step
        self.scale *= np.exp(self.lr_sigma / 2 * grad_sq)  # Σ u = 0, so Σ u (s² − 1) = Σ u s²
        self.sigma = float(np.mean(self.scale))  # a summary for logs; the search uses the vector
        return step

    def state_dict(self) -> dict:
        return {**super().state_dict(), "scale": self.scale}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.scale[:] = state["scale"]
