"""A step plan: all that one generation's update needs besides the state a strategy holds.

For strategies whose step is one weighted sum of perturbations (Canonical ES, OpenAI ES, ARS),
`tell` is `apply(plan(offspring, scores))`: `plan` ranks the scores and says which noise
indices enter the sum with which coefficients, a few numbers per offspring and nothing of size
d; `apply` forms Σ_k coeffs_k · ε(indices_k) from the noise and moves θ and the strategy's own
state (Adam's moments, CSA's path) with it. Anyone holding the same strategy at the same θ
and state, and the same noise, can `apply` the driver's plan and reach the driver's θ to the
bit (`workers.theta: node`, es_ray.runtime.node_dispatch). No Ray here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class StepPlan:
    """One generation's update, for `ESOptimizer.apply`: Σ_k coeffs[k] · ε(indices[k]) and the
    strategy's one scalar `scale` for it (each strategy's `plan` says what it is). No indices:
    no step (ARS when every return ties)."""

    generation: int  # the generation whose scores it comes from; θ_{generation+1} once applied
    indices: np.ndarray  # int64 noise indices, in the order they are summed
    coeffs: np.ndarray  # float64, one per index
    scale: float

    def __post_init__(self):
        if self.indices.shape != self.coeffs.shape or self.indices.ndim != 1:
            raise ValueError(f"a step plan needs as many coefficients as indices, got {self.coeffs.shape}")

    @property
    def nbytes(self) -> int:
        """What the plan's numbers take (a message's payload)."""
        return int(self.indices.nbytes + self.coeffs.nbytes + 16)


def make_plan(generation: int, indices, coeffs, scale: float) -> StepPlan:
    return StepPlan(
        int(generation), np.asarray(indices, dtype=np.int64), np.asarray(coeffs, dtype=np.float64), float(scale)
    )
