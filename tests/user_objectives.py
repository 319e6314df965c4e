"""A user's own black-box objectives, outside es_ray, as the objective tests use them: importable
by the tests' Ray workers as `tests.user_objectives` (they run in the repository root)."""

from __future__ import annotations

import math

import numpy as np


def shifted_sphere(params, seed, shift=1.0):
    """−Σ (x − shift)²: the optimum at shift."""
    return -float(np.sum((params.astype(np.float64) - shift) ** 2))


def flaky(params, seed):
    """A simulator that crashes on one seed in five and returns NaN on another."""
    if seed % 5 == 0:
        raise ValueError(f"simulator crashed on seed {seed}")
    if seed % 5 == 1:
        return math.nan
    return -float(np.sum(params.astype(np.float64) ** 2))


def always_fails(params, seed):
    raise RuntimeError("no licence for the simulator")


def writes_its_input(params, seed):
    params[0] = 1.0  # the buffer is read-only: this raises
    return 0.0


def two_arguments_too_many(params, seed, a, b):
    return 0.0


def fails_above(params, seed, limit=0.0):
    """−Σ x², but the simulator refuses any candidate whose first coordinate is above `limit`."""
    if params[0] > limit:
        raise ValueError(f"x0 = {params[0]:.3f} is out of the simulator's range")
    return -float(np.sum(params.astype(np.float64) ** 2)) + 10.0 * float(params[0])
