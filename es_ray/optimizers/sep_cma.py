"""sep-CMA-ES — Ros & Hansen 2008, "A Simple Modification in CMA-ES Achieving Linear Time and
Space Complexity": CMA-ES with a diagonal covariance matrix, O(d) time and memory per sample.

    ε_k ~ N(0, I)  (noise-table slices);  x_k = m + σ √c ⊙ ε_k,  c = diag C      ask / DiagonalSearch
    sort by score, best first; w_i = (ln(μ + ½) − ln i) / Σ_j (…), μ_eff = 1 / Σ w_i²    log_weights
    z_w = Σ_{i≤μ} w_i ε_{i:λ};  y_w = √c ⊙ z_w                                         tell
    m      ← m + σ y_w                                                                 (eq. 2)
    p_σ    ← (1 − c_σ) p_σ + √(c_σ (2 − c_σ) μ_eff) z_w                                 (eq. 3, C^-½ y = z)
    h_σ    = ‖p_σ‖ / √(1 − (1 − c_σ)^(2(t+1))) < (1.4 + 2 / (d + 1)) E‖N(0, I)‖
    p_c    ← (1 − c_c) p_c + h_σ √(c_c (2 − c_c) μ_eff) y_w                             (eq. 4)
    c      ← (1 − c_1 − c_μ + (1 − h_σ) c_1 c_c (2 − c_c)) c + c_1 p_c² + c_μ c ⊙ Σ w_i ε_i²   (eq. 5, diagonal)
    σ      ← σ exp(c_σ / d_σ (‖p_σ‖ / E‖N(0, I)‖ − 1))                                  (eq. 6)

with the defaults of Hansen's tutorial (c_σ, d_σ, c_c, c_1, c_μ) and the paper's faster
diagonal learning rates c_1 · (d + 2) / 3 and c_μ · (d + 2) / 3. Σ w ε and Σ w ε² read the μ
selected slices in batches: nothing λ × d.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from es_ray.optimizers.base import ESOptimizer, param, require
from es_ray.optimizers.estimators import log_weights, weighted_sums
from es_ray.optimizers.noise import NoiseTable, Perturbation
from es_ray.optimizers.search import DiagonalSearch


@dataclass(frozen=True)
class SepCMAParams:
    lam: int = param(50, "λ, offspring per generation (>= 2; Hansen's default is 4 + ⌊3 ln d⌋)")
    mu: int | None = param(None, "μ, parents recombined (null: ⌊λ / 2⌋)")
    sigma: float = param(0.1, "σ_0, the initial global step size (> 0)")
    batch_size: int = param(32, "noise slices stacked per matrix product when summing")

    def check(self) -> None:
        require(self.lam >= 2, "lam", f"λ = {self.lam} is below 2", "an integer >= 2")
        require(
            self.mu is None or 1 <= self.mu <= self.lam,
            "mu",
            f"μ = {self.mu} is not in [1, λ = {self.lam}]",
            f"an integer in [1, {self.lam}], or null",
        )
        require(self.sigma > 0, "sigma", f"σ = {self.sigma} is not positive", "a number > 0")
        require(self.batch_size >= 1, "batch_size", f"{self.batch_size} is below 1", "an integer >= 1")


class SepCMAES(ESOptimizer):
    Params = SepCMAParams

    def __init__(
        self, theta0: np.ndarray, noise: NoiseTable, lam: int, sigma: float, mu: int | None = None, batch_size: int = 32
    ):
        super().__init__(theta0, noise, lam, sigma)
        d = theta0.size
        self.mu, self.batch_size = mu or lam // 2, batch_size
        self.weights = log_weights(self.mu)
        mu_eff = self.mu_eff = 1.0 / np.sum(self.weights**2)
        self.c_sigma = (mu_eff + 2) / (d + mu_eff + 5)
        self.d_sigma = 1 + 2 * max(0.0, np.sqrt((mu_eff - 1) / (d + 1)) - 1) + self.c_sigma
        self.c_c = (4 + mu_eff / d) / (d + 4 + 2 * mu_eff / d)
        c_1 = 2 / ((d + 1.3) ** 2 + mu_eff)
        c_mu = min(1 - c_1, 2 * (mu_eff - 2 + 1 / mu_eff) / ((d + 2) ** 2 + mu_eff))
        self.c_1 = min(1.0, c_1 * (d + 2) / 3)  # Ros & Hansen: the diagonal learns (d + 2) / 3 times faster
        self.c_mu = min(1 - self.c_1, c_mu * (d + 2) / 3)
        self.chi_d = np.sqrt(d) * (1 - 1 / (4 * d) + 1 / (21 * d * d))  # E‖N(0, I)‖
        self.cov = np.ones(d)  # c = diag C
        self.path_sigma, self.path_c = np.zeros(d), np.zeros(d)
        self.generations = 0

    def ask(self, rng: np.random.Generator) -> list[Perturbation]:
        return [Perturbation(int(i), +1) for i in self.noise.sample_indices(rng, self.lam)]

    def search_state(self) -> DiagonalSearch:
        return DiagonalSearch(self.theta, (self.sigma * np.sqrt(self.cov)).astype(np.float32))

    def tell(self, offspring: Sequence[Perturbation], scores: Sequence[float]) -> np.ndarray:
        s = self._check_told(offspring, scores)
        best = np.argsort(-s, kind="stable")[: self.mu]
        z_w, z2_w = weighted_sums(self.noise, [offspring[k].index for k in best], self.weights, self.batch_size)
        root = np.sqrt(self.cov)
        y_w = root * z_w
        step = (self.sigma * y_w).astype(np.float32)
        self.theta += step  # eq. 2
        cs, cc = self.c_sigma, self.c_c
        self.path_sigma = (1 - cs) * self.path_sigma + np.sqrt(cs * (2 - cs) * self.mu_eff) * z_w  # eq. 3
        norm = float(np.linalg.norm(self.path_sigma))
        self.generations += 1
        h_sigma = norm / np.sqrt(1 - (1 - cs) ** (2 * self.generations)) < (1.4 + 2 / (self.cov.size + 1)) * self.chi_d
        self.path_c = (1 - cc) * self.path_c + h_sigma * np.sqrt(cc * (2 - cc) * self.mu_eff) * y_w  # eq. 4
        keep = 1 - self.c_1 - self.c_mu + (1 - h_sigma) * self.c_1 * cc * (2 - cc)
        self.cov = keep * self.cov + self.c_1 * self.path_c**2 + self.c_mu * self.cov * z2_w  # eq. 5
        self.sigma *= float(np.exp(cs / self.d_sigma * (norm / self.chi_d - 1)))  # eq. 6
        return step

    def state_dict(self) -> dict:
        return {
            **super().state_dict(),
            "cov": self.cov,
            "path_sigma": self.path_sigma,
            "path_c": self.path_c,
            "generations": self.generations,
        }

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.cov[:], self.path_sigma[:], self.path_c[:] = state["cov"], state["path_sigma"], state["path_c"]
        self.generations = int(state["generations"])
