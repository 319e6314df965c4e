"""A black-box objective: es_ray calls fitness(params, seed, **objective.kwargs) once per
candidate and maximises the result."""

from __future__ import annotations

import numpy as np


def shifted_rastrigin(params: np.ndarray, seed: int, shift: float = 1.0, noise: float = 0.0) -> float:
    """−Rastrigin(x − shift), optimum 0 at x = shift, with optional evaluation noise drawn from
    `seed` (the same candidate gets the same draw on any worker)."""
    x = params.astype(np.float64) - shift
    value = -float(10.0 * x.size + np.sum(x * x - 10.0 * np.cos(2 * np.pi * x)))
    if noise:
        value += noise * float(np.random.default_rng(seed).standard_normal())
    return value
