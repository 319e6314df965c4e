"""Strategies of a user's, outside the package, each declaring what it supports (or not): the
config's checks accept and refuse them by those declarations alone (tests/test_plugins.py)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from es_ray.optimizers.base import ESOptimizer, check_noise, noise_param, param, rank_param, require
from es_ray.optimizers.estimators import mirrored_coefficients
from es_ray.optimizers.noise import Perturbation
from es_ray.optimizers.plan import make_plan


@dataclass(frozen=True)
class HillParams:
    lam: int = param(8, "candidates per generation")
    sigma: float = param(0.1, "mutation step size")

    def check(self):
        require(self.lam >= 2 and self.lam % 2 == 0, "lam", f"{self.lam}", "an even integer >= 2")


class Hill(ESOptimizer):
    """Declares nothing: full-rank noise, θ on the driver, the policy's own observations."""

    Params = HillParams

    def ask(self, rng):
        half = self.noise.sample_indices(rng, self.lam // 2)
        return [Perturbation(int(i), s) for i in half for s in (+1, -1)]

    def plan(self, offspring, scores, generation=0):
        unique, coeffs = mirrored_coefficients(offspring, np.asarray(self._check_told(offspring, scores)))
        return make_plan(generation, unique, coeffs, self.lam)

    def apply(self, plan):
        step = np.float32(self.sigma) * self.noise.weighted_sum(plan.indices, plan.coeffs, 32) / np.float32(plan.scale)
        self.theta += step
        return step

    def tell(self, offspring, scores):
        return self.apply(self.plan(offspring, scores))


class NodeHill(Hill):
    """The same steps, declared: the nodes may hold θ."""

    theta_on_node = True


@dataclass(frozen=True)
class LowRankHillParams(HillParams):
    noise: str = noise_param()
    rank: int = rank_param()

    def check(self):
        super().check()
        check_noise(self)


class LowRankHill(Hill):
    """Reads low-rank noise, declared."""

    Params = LowRankHillParams
    lowrank_noise = True


@dataclass(frozen=True)
class VersionedParams(HillParams):
    version: str = param("raw", "raw | normalised: how the policy sees observations")

    @property
    def obs_norm(self) -> bool:
        return self.version == "normalised"


class VersionedHill(Hill):
    """Its version says how the policy plays observations, declared."""

    Params = VersionedParams
    sets_obs_norm = True


class ClaimsNodeWithoutPlan(ESOptimizer):
    """Declares theta_on_node but has no plan() and apply(): refused when named."""

    Params = HillParams
    theta_on_node = True


class ClaimsLowRankWithoutKeys(Hill):
    """Declares lowrank_noise, but its Params have no noise and rank: refused when named."""

    lowrank_noise = True
