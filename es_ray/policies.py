"""Policy networks whose parameters live in one flat float32 buffer.

ES moves a flat vector θ; `FlatPolicy` makes every torch parameter a view into one
buffer, so loading θ + σε into the network is a single in-place write (`flat_numpy`)
with no per-offspring rebuild or copy.
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from .config import PolicyConfig

ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}


class FlatPolicy(nn.Module):
    """Base class: call `_flatten()` at the end of `__init__` of a subclass."""

    def _flatten(self) -> None:
        params = list(self.parameters())
        self.num_params = sum(p.numel() for p in params)
        self.flat = torch.zeros(self.num_params, dtype=torch.float32)
        offset = 0
        for p in params:
            p.requires_grad_(False)
            p.data = self.flat[offset : offset + p.numel()].view_as(p)
            offset += p.numel()
        self.flat_numpy = self.flat.numpy()  # shares memory with every parameter

    def set_flat(self, theta: np.ndarray) -> None:
        np.copyto(self.flat_numpy, theta)

    def get_flat(self) -> np.ndarray:
        return self.flat_numpy.copy()

    def act(self, obs: np.ndarray):
        raise NotImplementedError


class MLPPolicy(FlatPolicy):
    """Vector observations → hidden layers → one output per action (greedy argmax), or
    tanh outputs scaled to a Box action space."""

    def __init__(self, obs_dim: int, action_space: gym.Space, hidden: list[int], activation: str = "tanh"):
        super().__init__()
        self.discrete = isinstance(action_space, gym.spaces.Discrete)
        out = int(action_space.n) if self.discrete else int(np.prod(action_space.shape))
        layers, width = [], obs_dim
        for h in hidden:
            layers += [nn.Linear(width, h), ACTIVATIONS[activation]()]
            width = h
        layers.append(nn.Linear(width, out))
        self.net = nn.Sequential(*layers)
        if not self.discrete:
            self.low, self.high = action_space.low, action_space.high
            self.action_shape = action_space.shape
        self._obs = torch.zeros(1, obs_dim)
        self._flatten()

    def init_theta(self, rng: np.random.Generator) -> np.ndarray:
        """Weights N(0, 1/fan_in) so every layer starts near unit gain; biases 0."""
        parts = []
        for p in self.net.parameters():
            if p.dim() == 2:
                parts.append(rng.standard_normal(p.shape) / np.sqrt(p.shape[1]))
            else:
                parts.append(np.zeros(p.shape))
        return np.concatenate([x.ravel() for x in parts]).astype(np.float32)

    @torch.inference_mode()
    def act(self, obs: np.ndarray):
        self._obs[0].copy_(torch.from_numpy(np.asarray(obs, dtype=np.float32).ravel()))
        y = self.net(self._obs)[0]
        if self.discrete:
            return int(torch.argmax(y))
        a = torch.tanh(y).numpy().reshape(self.action_shape)
        return self.low + (a + 1) * 0.5 * (self.high - self.low)


def make_policy(cfg: PolicyConfig, observation_space: gym.Space, action_space: gym.Space) -> FlatPolicy:
    name = cfg.name
    pixels = len(observation_space.shape) == 3
    if name == "auto":
        name = "nature" if pixels else "mlp"
    if name == "mlp":
        if len(observation_space.shape) != 1:
            raise ValueError(f"mlp needs vector observations, got shape {observation_space.shape}")
        return MLPPolicy(observation_space.shape[0], action_space, cfg.hidden, cfg.activation)
    raise ValueError(f"policy {name!r} is not available")
