"""Building the policy a config names, and what a policy plug-in must be. Torch is imported
only for a policy that needs it (the Nature network, a torch.nn.Module, `policy.backend: torch`)."""

from __future__ import annotations

import gymnasium as gym

from es_ray.config import PolicyConfig
from es_ray.policies.base import Policy
from es_ray.policies.mlp import MLPPolicy, VectorPolicy
from es_ray.registry import POLICIES


def check_policy_class(obj) -> None:
    """What a policy plug-in must be (es_ray.registry's validator): a Policy subclass (such as
    es_ray.policies.torch_policy.FlatPolicy), or a torch.nn.Module subclass or a function returning
    a module (played through `ModulePolicy`)."""
    if isinstance(obj, type) and issubclass(obj, Policy):
        return
    factory = callable(obj) and not isinstance(obj, type)
    if factory:
        return
    from torch import nn

    if not (isinstance(obj, type) and issubclass(obj, nn.Module)):
        raise TypeError(
            f"{obj!r} is not a torch.nn.Module subclass or a function returning one "
            "(nor an es_ray.policies.base.Policy, such as es_ray.policies.torch_policy.FlatPolicy)"
        )


def make_policy(cfg: PolicyConfig, observation_space: gym.Space, action_space: gym.Space) -> Policy:
    """The policy `cfg.name` names in es_ray.registry.POLICIES (auto: nature for stacked frames,
    mlp otherwise), built by its `from_config`; `mlp` with `policy.backend: torch` through
    torch.nn layers; a plain torch.nn.Module through `ModulePolicy`."""
    name = cfg.name
    if name == "auto":
        name = "nature" if len(observation_space.shape) == 3 else "mlp"
    cls = POLICIES.get(name)
    if cls is MLPPolicy and cfg.backend == "torch":
        from es_ray.policies.torch_policy import TorchMLPPolicy

        cls = TorchMLPPolicy
    if isinstance(cls, type) and issubclass(cls, Policy):
        return cls.from_config(cfg, observation_space, action_space)
    from es_ray.policies.torch_policy import ModulePolicy

    io = VectorPolicy._options(cfg, observation_space, action_space)
    return ModulePolicy(cls, observation_space, action_space, cfg.kwargs, **io)
