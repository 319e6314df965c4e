"""ARS — Augmented Random Search, Mania, Guy & Recht 2018, "Simple random search provides a
competitive approach to reinforcement learning" (arXiv 1803.07055), Algorithm 2.

    N = λ/2 directions δ_k ~ N(0, I) (noise-table slices)                         ask
    r⁺_k ← F(θ_j + ν δ_k);  r⁻_k ← F(θ_j − ν δ_k)                                   the runtime
    the b directions with the largest max(r⁺_k, r⁻_k)  (b = N: all; b < N: "-t")    top_directions
    σ_R ← standard deviation of the 2b returns used                                  tell
    θ_{j+1} ← θ_j + α / (b σ_R) · Σ_{k ≤ b} (r⁺_(k) − r⁻_(k)) δ_(k)
    V2 only: the policy sees (x − μ_j) / √diag(Σ_j), μ_j, Σ_j the moments of the states seen
    in training so far                                        es_ray.policies.obs_norm

| paper | es_ray |
|---|---|
| N, directions per iteration | `lam` / 2 (es_ray counts offspring, as for PGPE's pairs) |
| b, top directions | `top` (null: b = N, ARS V1 / V2; b < N: V1-t / V2-t) |
| α, step size | `lr` |
| ν, exploration noise | `sigma` |
| V1 / V2 | `version`: v1 plays raw observations, v2 normalised ones |

Where es_ray follows the paper and where it departs:
- The returns are the raw returns, and σ_R is numpy's population standard deviation (ddof 0),
  as the authors' code computes it. When the 2b returns are all equal (σ_R = 0) there is no
  information and θ does not move (the paper's formula would divide by zero).
- V2's statistic is es_ray's observation-normalisation policy state, declared by the policy
  and folded by the runtime once per generation (the paper's μ_j, Σ_j also change once per
  iteration). The paper counts every state of every training rollout; es_ray's moments count
  each training step with probability `policy.obs_norm_prob` (the configs/mujoco/*_ars.yaml
  files set 1.0: every state, as the paper), merged with Chan et al.'s parallel formula in
  offspring order, so that they do not depend on the number of workers. Evaluation episodes
  never enter them, as in the paper.
- The policy is es_ray's `linear` (an affine map: the paper's M x has no bias, es_ray's adds
  one, starting at 0 like M).
- A direction with a failed side (a NaN return: an episode that raised) is left out of the
  top b and of σ_R; b shrinks to the directions left (none: no step).
- The top b are the b largest max(r⁺, r⁻), ties by position, as the paper says; the authors'
  code keeps those at or above a percentile, which can keep more than b on ties.
- The authors' code subtracts the survival bonus from Hopper's, Walker2d's, Ant's and
  Humanoid's training rewards (its `shift`: 1, 1, 1 and 5 per step); es_ray's `env.reward_shift`
  does the same, and configs/mujoco/*_ars.yaml set it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from es_ray.optimizers.base import ESOptimizer, param, require
from es_ray.optimizers.estimators import weighted_sums
from es_ray.optimizers.noise import NoiseTable, Perturbation
from es_ray.optimizers.plan import StepPlan, make_plan

VERSIONS = ("v1", "v2")


@dataclass(frozen=True)
class ARSParams:
    lam: int = param(16, "λ = 2N offspring: N directions δ_k, each played as θ + νδ_k and θ − νδ_k")
    top: int | None = param(None, "b, the top directions the step uses (by max(r⁺, r⁻)); null: all N")
    lr: float = param(0.02, "α, the step size")
    sigma: float = param(0.03, "ν, the exploration noise")
    version: str = param("v2", "v1: raw observations (policy.obs_norm false) | v2: normalised (obs_norm true)")
    batch_size: int = param(32, "noise slices stacked per matrix product when summing the step")

    def check(self) -> None:
        require(self.lam >= 2 and self.lam % 2 == 0, "lam", f"λ = {self.lam} is not an even number >= 2", "2, 4, …")
        top = self.lam // 2 if self.top is None else self.top
        require(1 <= top <= self.lam // 2, "top", f"b = {self.top} with N = λ/2 = {self.lam // 2}", "1 … N, or null")
        require(self.lr > 0, "lr", f"α = {self.lr} is not positive", "a number > 0")
        require(self.sigma > 0, "sigma", f"ν = {self.sigma} is not positive", "a number > 0")
        require(self.version in VERSIONS, "version", f"unknown version {self.version!r}", " | ".join(VERSIONS))
        require(self.batch_size >= 1, "batch_size", f"{self.batch_size} is below 1", "an integer >= 1")

    @property
    def obs_norm(self) -> bool:
        """What the policy's observation normalisation must be (es_ray.config checks it)."""
        return self.version == "v2"


def top_directions(plus: np.ndarray, minus: np.ndarray, b: int) -> np.ndarray:
    """Indices of the b directions with the largest max(r⁺, r⁻), best first (ties by position),
    among those whose two returns are finite."""
    best = np.maximum(plus, minus)
    finite = np.flatnonzero(np.isfinite(plus) & np.isfinite(minus))
    order = finite[np.argsort(-best[finite], kind="stable")]
    return order[:b]


class ARS(ESOptimizer):
    Params = ARSParams
    theta_on_node = True
    sets_obs_norm = True

    def __init__(
        self,
        theta0: np.ndarray,
        noise: NoiseTable,
        lam: int = 16,
        top: int | None = None,
        lr: float = 0.02,
        sigma: float = 0.03,
        version: str = "v2",
        batch_size: int = 32,
    ):
        super().__init__(theta0, noise, lam, sigma)
        self.top = lam // 2 if top is None else top
        self.lr, self.version, self.batch_size = lr, version, batch_size

    def ask(self, rng: np.random.Generator) -> list[Perturbation]:
        indices = self.noise.sample_indices(rng, self.lam // 2)
        return [Perturbation(int(i), s) for i in indices for s in (+1, -1)]  # θ + νδ_k, θ − νδ_k side by side

    def tell(self, offspring: Sequence[Perturbation], scores: Sequence[float]) -> np.ndarray:
        return self.apply(self.plan(offspring, scores))

    def plan(self, offspring: Sequence[Perturbation], scores: Sequence[float], generation: int = 0) -> StepPlan:
        """The b best directions, best first, each with r⁺ − r⁻; scale α / (b σ_R). No
        direction (no finite pair, or all 2b returns equal): an empty plan, no step."""
        r = self._check_told(offspring, scores)  # NaN / ±inf → −inf
        plus, minus = r[0::2], r[1::2]
        used = top_directions(plus, minus, self.top)
        sigma_r = float(np.std(np.concatenate([plus[used], minus[used]]))) if used.size else 0.0
        if sigma_r == 0.0:  # all 2b returns equal: no direction is better than another
            return make_plan(generation, [], [], 0.0)
        indices = [offspring[2 * k].index for k in used]
        return make_plan(generation, indices, plus[used] - minus[used], self.lr / (used.size * sigma_r))

    def apply(self, plan: StepPlan) -> np.ndarray:
        if plan.indices.size == 0:
            return np.zeros_like(self.theta)
        total, _ = weighted_sums(self.noise, plan.indices, plan.coeffs, self.batch_size, squares=False)
        step = (plan.scale * total).astype(np.float32)
        self.theta += step
        return step
