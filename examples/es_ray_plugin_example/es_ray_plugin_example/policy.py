"""A small torch network: es_ray builds it as TinyMLP(observation_space, action_space,
**policy.kwargs), calls it on a batch of one observation and maps its outputs to an action."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn


class TinyMLP(nn.Module):
    def __init__(self, observation_space, action_space, hidden: int = 16):
        super().__init__()
        outputs = int(action_space.n) if hasattr(action_space, "n") else int(np.prod(action_space.shape))
        self.layers = nn.Sequential(
            nn.Flatten(),
            nn.Linear(int(np.prod(observation_space.shape)), hidden),
            nn.Tanh(),
            nn.Linear(hidden, outputs),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.layers(x)
