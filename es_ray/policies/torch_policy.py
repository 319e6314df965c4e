"""Policies computed by torch.nn modules: `FlatPolicy` (a torch.nn.Module whose parameters
live in one flat float32 buffer), the MLP through torch.nn layers (`policy.backend: torch`) and
a user's own torch.nn.Module (`ModulePolicy`). The Nature network is in es_ray.policies.networks.

ES moves a flat vector θ; `FlatPolicy` makes every torch parameter a view into one
buffer, so loading θ + σε into the network is a single in-place write (`flat_numpy`)
with no per-offspring rebuild or copy.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from es_ray.policies.base import Policy
from es_ray.policies.mlp import MLPPolicy, VectorPolicy

TORCH_ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}


class FlatPolicy(Policy, nn.Module):
    """A policy whose torch parameters are views into one flat buffer: call `_flatten()` at
    the end of `__init__` of a subclass."""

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

    def param_shapes(self) -> list[tuple[int, ...]]:
        """The shape of each parameter tensor, in the order of the flat buffer."""
        return [tuple(p.shape) for p in self.parameters()]


class TorchMLPPolicy(MLPPolicy, FlatPolicy):
    """The MLP through torch.nn.Linear layers and torch's activations (`policy.backend:
    torch`): the same parameters, θ₀ and actions mapping as MLPPolicy, outputs that differ from
    numpy's in the last bits. es_ray 0.2 computed the MLP this way; its runs resume with it."""

    def __init__(self, obs_dim: int, action_space: gym.Space, hidden: list[int], activation: str = "tanh", **io):
        nn.Module.__init__(self)
        out = self._init_io(obs_dim, action_space, **io)
        self.activation = activation
        layers, width = [], obs_dim
        for h in hidden:
            layers += [nn.Linear(width, h), TORCH_ACTIVATIONS[activation]()]
            width = h
        layers.append(nn.Linear(width, out))
        self.net = nn.Sequential(*layers)
        self._flatten()
        self.shapes = FlatPolicy.param_shapes(self)
        self._obs = torch.zeros(1, obs_dim)

    @torch.inference_mode()
    def outputs(self, obs: np.ndarray) -> np.ndarray:
        self._obs[0].copy_(torch.from_numpy(self.normalise(obs)))
        return self.net(self._obs)[0].numpy()


class ModulePolicy(VectorPolicy, FlatPolicy):
    """Any `torch.nn.Module` of the user's as a policy (`policy.name: package.module:MyNet`, a
    module class or a function returning a module): built as `MyNet(observation_space,
    action_space, **policy.kwargs)` and called on a batch of
    one observation (float32, shaped as the space), its outputs mapped to an action as the MLP's
    are (Discrete: argmax; Box: clip or tanh, with `obs_norm` and `action_noise` as for mlp).
    Its parameters become views into the one flat buffer; θ₀ is the module's own initialisation,
    drawn under a torch seed taken from the run's seed (the same on every machine)."""

    def __init__(self, module_class, observation_space: gym.Space, action_space: gym.Space, kwargs: dict, **io):
        nn.Module.__init__(self)
        self.module_class, self.kwargs = module_class, dict(kwargs)
        self.spaces = (observation_space, action_space)
        self.obs_shape = tuple(observation_space.shape)
        out = self._init_io(int(np.prod(self.obs_shape)), action_space, **io)
        self.module = self._build()
        self._flatten()
        if self.num_params == 0:
            raise ValueError(f"{module_class.__name__} has no parameters for ES to search")
        with torch.inference_mode():  # one call now: a wrong output size is named before any episode
            y = self.module(torch.zeros((1, *self.obs_shape)))
        y = y[0] if isinstance(y, (tuple, list)) else y
        if not isinstance(y, torch.Tensor) or y.numel() != out:
            got = tuple(y.shape) if isinstance(y, torch.Tensor) else type(y).__name__
            raise ValueError(
                f"{module_class.__name__} returned {got} for one observation; {action_space} needs {out} outputs"
            )

    def _build(self) -> nn.Module:
        module = self.module_class(*self.spaces, **self.kwargs)
        if not isinstance(module, nn.Module):
            raise TypeError(f"{self.module_class!r} made a {type(module).__name__}, not a torch.nn.Module")
        return module

    def init_theta(self, rng: np.random.Generator) -> np.ndarray:
        """The parameters of a module built afresh under torch seed ← `rng` (the run's INIT stream),
        in the order of the flat buffer, without touching the process's own torch random state."""
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(rng.integers(2**63)))
            fresh = self._build()
        return torch.cat([p.detach().reshape(-1).float() for p in fresh.parameters()]).numpy().copy()

    @torch.inference_mode()
    def outputs(self, obs: np.ndarray) -> np.ndarray:
        x = torch.from_numpy(self.normalise(obs)).reshape((1, *self.obs_shape))
        y = self.module(x)
        y = y[0] if isinstance(y, (tuple, list)) else y
        return y.reshape(-1).numpy()

    def lockstep(self, slots: int, layout):
        raise NotImplementedError(f"{self.module_class.__name__} (a torch.nn.Module policy) has no lockstep network")
