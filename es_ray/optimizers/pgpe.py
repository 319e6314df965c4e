"""PGPE — Sehnke et al. 2010, "Parameter-exploring policy gradients", with symmetric sampling,
centered-rank fitness shaping and the ClipUp step of Toklu et al. 2020 (as EvoTorch's PGPE).

    ε_i ~ N(0, I)  (noise-table slices);  x±_i = μ ± σ ⊙ ε_i,  i = 1 … n = λ/2        ask / DiagonalSearch
    u ← centered ranks of the λ scores, u ∈ [−0.5, 0.5]                                 centered_ranks
    g_μ = 1/n Σ_i (u⁺_i − u⁻_i)/2 · σ ⊙ ε_i                                             tell
    g_σ = 1/n Σ_i (u⁺_i + u⁻_i)/2 · ((σ ⊙ ε_i)² − σ²)/σ = 1/n Σ_i ū_i · σ ⊙ (ε_i² − 1)
    μ ← μ + step(g_μ)           (ClipUp by default: a normalised gradient step of size lr with
                                  momentum, the velocity clipped to max_speed; or Adam, SGD)
    σ ← clip(σ + η_σ g_σ, (1 − c)σ, (1 + c)σ)         (c = sigma_max_change, the paper's 0.2)

σ starts at radius_init / √d on every coordinate, so that the norm of σ is radius_init (EvoTorch's
`radius_init`). One pass reads the n slices in batches for both sums: nothing λ × d.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from es_ray.optimizers.base import ESOptimizer, param, require
from es_ray.optimizers.estimators import centered_ranks, weighted_sums
from es_ray.optimizers.noise import NoiseTable, Perturbation
from es_ray.optimizers.search import DiagonalSearch
from es_ray.registry import STEP_RULES


@dataclass(frozen=True)
class PGPEParams:
    lam: int = param(40, "λ, offspring per generation (even: λ/2 symmetric pairs)")
    radius_init: float = param(2.25, "‖σ_0‖: σ starts at radius_init / √d on every coordinate (> 0)")
    lr: float = param(0.1125, "step size of the mean's step rule (ClipUp's α; the ClipUp paper: max_speed / 2)")
    max_speed: float = param(0.15, "clipup: the longest step of the mean (its velocity's norm)")
    step: str = param("clipup", "the mean's step rule: " + " | ".join(STEP_RULES.names()))
    momentum: float = param(0.9, "clipup, sgd: momentum in [0, 1)")
    lr_sigma: float = param(0.1, "η_σ, learning rate of σ")
    sigma_max_change: float = param(0.2, "c: σ changes by at most this fraction per generation")
    batch_size: int = param(32, "noise slices stacked per matrix product when summing")

    def check(self) -> None:
        require(self.lam >= 2 and self.lam % 2 == 0, "lam", f"λ = {self.lam} is not an even number >= 2", "2, 4, …")
        require(self.radius_init > 0, "radius_init", f"{self.radius_init} is not positive", "a number > 0")
        require(self.lr > 0, "lr", f"{self.lr} is not positive", "a number > 0")
        require(self.max_speed > 0, "max_speed", f"{self.max_speed} is not positive", "a number > 0")
        STEP_RULES.get(self.step)  # an unknown name is an error that lists the registered ones
        require(0 <= self.momentum < 1, "momentum", f"{self.momentum} is outside [0, 1)", "a number in [0, 1)")
        require(self.lr_sigma >= 0, "lr_sigma", f"{self.lr_sigma} is negative", "a number >= 0")
        require(0 < self.sigma_max_change < 1, "sigma_max_change", f"{self.sigma_max_change}", "a number in (0, 1)")
        require(self.batch_size >= 1, "batch_size", f"{self.batch_size} is below 1", "an integer >= 1")


class PGPE(ESOptimizer):
    Params = PGPEParams

    def __init__(
        self,
        theta0: np.ndarray,
        noise: NoiseTable,
        lam: int = 40,
        radius_init: float = 2.25,
        lr: float = 0.1125,
        max_speed: float = 0.15,
        step: str = "clipup",
        momentum: float = 0.9,
        lr_sigma: float = 0.1,
        sigma_max_change: float = 0.2,
        batch_size: int = 32,
    ):
        d = theta0.size
        super().__init__(theta0, noise, lam, radius_init / np.sqrt(d))
        self.lr_sigma, self.sigma_max_change, self.batch_size = lr_sigma, sigma_max_change, batch_size
        self.scale = np.full(d, radius_init / np.sqrt(d), dtype=np.float64)  # σ, one per coordinate
        self.step_rule = STEP_RULES.get(step).build(d, lr, momentum, max_speed=max_speed)

    def ask(self, rng: np.random.Generator) -> list[Perturbation]:
        indices = self.noise.sample_indices(rng, self.lam // 2)
        return [Perturbation(int(i), s) for i in indices for s in (+1, -1)]  # x⁺_i, x⁻_i side by side

    def search_state(self) -> DiagonalSearch:
        return DiagonalSearch(self.theta, self.scale.astype(np.float32))

    def tell(self, offspring: Sequence[Perturbation], scores: Sequence[float]) -> np.ndarray:
        u = centered_ranks(self._check_told(offspring, scores))
        plus, minus = u[0::2], u[1::2]
        n, indices = self.lam // 2, [p.index for p in offspring[0::2]]
        first, second = weighted_sums(self.noise, indices, (plus - minus) / 2, self.batch_size, (plus + minus) / 2)
        grad_mean = self.scale * first / n
        # Σ ū (ε² − 1) = Σ ū ε² − Σ ū; with centered ranks Σ ū is 0, kept for clarity.
        grad_scale = self.scale * (second - np.sum((plus + minus) / 2)) / n
        step = self.step_rule.step(-grad_mean.astype(np.float32))  # step rules minimise: ascend on g_μ
        self.theta += step
        bounded = np.clip(
            self.scale + self.lr_sigma * grad_scale,
            (1 - self.sigma_max_change) * self.scale,
            (1 + self.sigma_max_change) * self.scale,
        )
        self.scale[:] = bounded
        self.sigma = float(np.mean(self.scale))  # a summary for logs; the search uses the vector
        return step

    def state_dict(self) -> dict:
        rule = {f"step_{k}": v for k, v in self.step_rule.state_dict().items()}
        return {**super().state_dict(), "scale": self.scale, **rule}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.scale[:] = state["scale"]
        self.step_rule.load_state_dict({k[5:]: v for k, v in state.items() if k.startswith("step_")})
