"""Every kind of plug-in, found by name: the one place where a strategy, a step rule, a policy
or an Atari pipeline is listed (as evosax's `algorithms/__init__.py` or the paper code's
`optimizer_dict` / `network_dict`). Adding one is its module plus one line here.

An entry is a "module:attribute" string, imported on first use: validating a config lists
the allowed names without importing torch or an emulator.
"""

from __future__ import annotations

import importlib

from es_ray.errors import ConfigError


class Registry:
    def __init__(self, key: str, kind: str, entries: dict[str, str]):
        self.key, self.kind, self.entries = key, kind, dict(entries)

    def names(self) -> tuple[str, ...]:
        return tuple(self.entries)

    def __contains__(self, name: object) -> bool:
        return name in self.entries

    def check(self, name: str) -> None:
        if name not in self.entries:
            raise ConfigError(self.key, f"unknown {self.kind} {name!r}", ", ".join(self.entries))

    def get(self, name: str):
        self.check(name)
        module, attribute = self.entries[name].split(":")
        return getattr(importlib.import_module(module), attribute)


STRATEGIES = Registry(
    "optimizer.name",
    "strategy",
    {
        "canonical": "es_ray.optimizers.canonical:CanonicalES",  # Chrabaszcz et al. 2018, Algorithm 2
        "openai": "es_ray.optimizers.openai:OpenAIES",  # Salimans et al. 2017 (the paper's Algorithm 1)
        "sep_cma_es": "es_ray.optimizers.sep_cma:SepCMAES",  # Ros & Hansen 2008, diagonal CMA-ES
        "snes": "es_ray.optimizers.snes:SNES",  # Schaul, Glasmachers & Schmidhuber 2011
        "pgpe": "es_ray.optimizers.pgpe:PGPE",  # Sehnke et al. 2010, with ClipUp (Toklu et al. 2020)
        "ga": "es_ray.optimizers.ga:DeepGA",  # Such et al. 2017, Deep Neuroevolution
        "ns_es": "es_ray.optimizers.novelty:NSES",  # Conti et al. 2018, novelty only
        "nsr_es": "es_ray.optimizers.novelty:NSRES",  # Conti et al. 2018, reward and novelty ranks
    },
)
STEP_RULES = Registry(
    "optimizer.step",
    "step rule",
    {
        "adam": "es_ray.optimizers.steps:Adam",
        "sgd": "es_ray.optimizers.steps:SGDMomentum",
        "clipup": "es_ray.optimizers.steps:ClipUp",
    },
)
BEHAVIOURS = Registry(
    "optimizer.behaviour",
    "behaviour characterisation",
    {
        "ram": "es_ray.envs.behaviour:final_ram",  # Conti et al. 2018 on Atari: the RAM at the episode's end
        "final_obs": "es_ray.envs.behaviour:final_observation",
    },
)
POLICIES = Registry(
    "policy.name",
    "policy",
    {
        "mlp": "es_ray.policies.networks:MLPPolicy",
        "linear": "es_ray.policies.networks:LinearPolicy",
        "nature": "es_ray.policies.networks:NaturePolicy",
    },
)
ATARI_PIPELINES = Registry(
    "env.preprocessing",
    "Atari pipeline",
    {
        "paper": "es_ray.envs.paper_atari:PaperPipeline",  # the published code's wrappers
        "gymnasium": "es_ray.envs.gymnasium_atari:GymnasiumPipeline",  # gymnasium's AtariPreprocessing
    },
)


def names_help() -> str:
    """The registered names, for a command's --help."""
    return (
        f"optimizer.name: {', '.join(STRATEGIES.names())}; "
        f"optimizer.step (openai, pgpe): {', '.join(STEP_RULES.names())}; "
        f"policy.name: auto, {', '.join(POLICIES.names())}; env.preprocessing (ALE ids): "
        f"{', '.join(ATARI_PIPELINES.names())}"
    )
