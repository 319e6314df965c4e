"""A user's own code, outside es_ray, as the plug-in tests use it: importable by the tests' Ray
workers as `tests.user_plugins` (they run in the repository root)."""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn


class TinyNet(nn.Module):
    """Observations → tanh layer → one output per action (any Box observation, Discrete or Box actions)."""

    def __init__(self, observation_space, action_space, hidden: int = 6):
        super().__init__()
        outputs = int(action_space.n) if hasattr(action_space, "n") else int(np.prod(action_space.shape))
        self.hidden = nn.Linear(int(np.prod(observation_space.shape)), hidden)
        self.out = nn.Linear(hidden, outputs)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(torch.tanh(self.hidden(x.flatten(1))))


class TooFewOutputs(TinyNet):
    def forward(self, x):
        return super().forward(x)[:, :1]


class NotAModule:
    pass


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
