"""OpenAI ES — Salimans et al. 2017, as Chrabaszcz et al. 2018, Algorithm 1.

    for t = 0, 1, ...
        for i = 1 ... λ/2: ε_i ~ N(0, I)                                          ask (mirrored)
            s⁺_i ← F(θ_t + σ ε_i);  s⁻_i ← F(θ_t − σ ε_i)                          the runtime
        r ← centered ranks of s, r_i ∈ [−0.5, 0.5]                                centered_ranks
        g ← 1/(σ λ) Σ_i r_i ε_i           (in batches of noise slices)            plan, apply
        θ_{t+1} ← θ_t + optimizer(−g + c·θ_t)   (Adam or SGD+momentum; c = weight_decay)    tell

The step minimises −g + c·θ, as in the OpenAI ES starter code (es.py: `optimizer.update(-g +
config.l2coeff * theta)`). The starter's g carries 1/λ, not the paper's 1/(σλ): with
`divide_by_sigma=False` es_ray computes the starter's g, so its l2coeff means the same here.
Adam is nearly blind to the scale of what it is given, so only the ratio of c to g counts:
with the paper's 1/σ at σ = 0.02, c = 0.005 decays 50× less than in the starter.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from es_ray.optimizers.base import ESOptimizer, check_noise, noise_param, param, rank_param, require
from es_ray.optimizers.estimators import centered_ranks, mirrored_coefficients, mirrored_sum  # noqa: F401 (0.2's path)
from es_ray.optimizers.noise import NoiseTable, Perturbation
from es_ray.optimizers.plan import StepPlan, make_plan
from es_ray.registry import STEP_RULES


@dataclass(frozen=True)
class OpenAIParams:
    lam: int = param(50, "λ, offspring per generation (even: λ/2 mirrored pairs)")
    sigma: float = param(0.1, "σ, mutation step size (> 0)")
    lr: float = param(0.01, "step size of the step rule (the starter: 0.01)")
    step: str = param("adam", "step rule: " + " | ".join(STEP_RULES.names()))
    momentum: float = param(0.9, "sgd: momentum in [0, 1)")
    weight_decay: float = param(0.005, "c in the minimised −g + c·θ (the starter's l2coeff)")
    divide_by_sigma: bool = param(True, "g = Σ r ε / (λσ) (the paper's Algorithm 1); false: / λ (the starter)")
    batch_size: int = param(32, "noise slices stacked per matrix product when summing g")
    noise: str = noise_param()
    rank: int = rank_param()

    def check(self) -> None:
        odd = self.lam % 2 == 1
        require(
            self.lam >= 2 and not odd,
            "lam",
            f"λ = {self.lam} is odd but openai samples mirrored pairs" if odd else f"λ = {self.lam} is below 2",
            "an even integer >= 2",
        )
        require(self.sigma > 0, "sigma", f"σ = {self.sigma} is not positive", "a number > 0")
        require(self.lr > 0, "lr", f"{self.lr} is not positive", "a number > 0")
        STEP_RULES.check(self.step)
        require(0 <= self.momentum < 1, "momentum", f"{self.momentum} is not in [0, 1)", "a number in [0, 1)")
        require(self.weight_decay >= 0, "weight_decay", f"{self.weight_decay} is negative", "a number >= 0")
        require(self.batch_size >= 1, "batch_size", f"{self.batch_size} is below 1", "an integer >= 1")
        check_noise(self)


SLICE = 1 << 20  # entries of θ stepped at a time (4 MiB of float32)


class OpenAIES(ESOptimizer):
    Params = OpenAIParams
    lowrank_noise = True
    theta_on_node = True

    def __init__(
        self,
        theta0: np.ndarray,
        noise: NoiseTable,
        lam: int,
        sigma: float,
        lr: float = 0.01,
        step: str = "adam",
        momentum: float = 0.9,
        weight_decay: float = 0.005,
        batch_size: int = 32,
        divide_by_sigma: bool = True,
    ):
        super().__init__(theta0, noise, lam, sigma)
        self.divide_by_sigma = divide_by_sigma
        if lam % 2:
            raise ValueError(f"λ = {lam} must be even for mirrored sampling")
        self.weight_decay, self.batch_size = weight_decay, batch_size
        self.stepper = STEP_RULES.get(step).build(theta0.size, lr, momentum=momentum)

    def ask(self, rng: np.random.Generator) -> list[Perturbation]:
        indices = self.noise.sample_indices(rng, self.lam // 2)
        return [Perturbation(int(i), sign) for i in indices for sign in (+1, -1)]

    def tell(self, offspring: Sequence[Perturbation], scores: Sequence[float]) -> np.ndarray:
        return self.apply(self.plan(offspring, scores))

    def plan(self, offspring: Sequence[Perturbation], scores: Sequence[float], generation: int = 0) -> StepPlan:
        """Each distinct noise index with r⁺ − r⁻ of its pair (centered ranks); scale: what Σ is
        divided by, σλ (λ with divide_by_sigma false)."""
        r = centered_ranks(self._check_told(offspring, scores))
        unique, coeffs = mirrored_coefficients(offspring, r)
        return make_plan(generation, unique, coeffs, self.sigma * self.lam if self.divide_by_sigma else self.lam)

    def apply(self, plan: StepPlan) -> np.ndarray | float:
        """The step of `plan`: the step itself, or (an elementwise rule summing one term at a
        time, batch_size 1) its norm, θ stepped a block at a time as the noise makes the sum
        (`accumulate`: the same bits), with no d-vector besides θ and the rule's state."""
        decay, rule = np.float32(self.weight_decay), self.stepper
        if rule.elementwise and self.batch_size == 1:
            scale, squares = np.float32(plan.scale), {}

            def step_block(lo: int, hi: int, z: np.ndarray) -> None:
                z /= scale
                step = rule.step_slice(-z + decay * self.theta[lo:hi], slice(lo, hi))
                self.theta[lo:hi] += step
                squares[lo] = float(np.dot(step, step))

            rule.begin()
            self.noise.accumulate(plan.indices, plan.coeffs, step_block)
            return math.sqrt(sum(squares[lo] for lo in sorted(squares)))
        g = self.noise.weighted_sum(plan.indices, plan.coeffs, self.batch_size)
        g /= np.float32(plan.scale)
        if not rule.elementwise:  # a rule that needs the whole gradient (ClipUp's norms)
            step = rule.step(-g + decay * self.theta)
            self.theta += step
            return step
        # An elementwise rule, one slice of θ at a time: the same arithmetic per entry as on whole
        # arrays, with a slice's temporaries instead of four arrays of size d; g's buffer ends as the step.
        rule.begin()
        for start in range(0, g.size, SLICE):
            part = slice(start, start + SLICE)
            step = rule.step_slice(-g[part] + decay * self.theta[part], part)
            self.theta[part] += step
            g[part] = step
        return g

    def state_dict(self) -> dict:
        return {**super().state_dict(), **{f"step_{k}": v for k, v in self.stepper.state_dict().items()}}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.stepper.load_state_dict({k[5:]: v for k, v in state.items() if k.startswith("step_")})
