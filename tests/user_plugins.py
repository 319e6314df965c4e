"""A user's own networks, outside es_ray, as the plug-in tests use them: importable by the tests'
Ray workers as `tests.user_plugins` (they run in the repository root). The objectives are in
tests.user_objectives, which imports no torch, as a user's black-box objective would not."""

from __future__ import annotations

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
