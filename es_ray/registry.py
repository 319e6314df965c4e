"""Every kind of plug-in, found by name: the one place where a strategy, a step rule, a policy,
a behaviour, a text task or an Atari pipeline is listed (as evosax's `algorithms/__init__.py` or the paper
code's `optimizer_dict` / `network_dict`). Adding one to es_ray is its module plus one line here.

A plug-in from outside es_ray needs no line here. Wherever a config takes a registered name it
also takes
- an import path, `"package.module:Attribute"`;
- a name that an installed distribution declares under the kind's entry-point group
  (`es_ray.strategies`, `es_ray.step_rules`, `es_ray.policies`, `es_ray.behaviours`,
  `es_ray.objectives`, `es_ray.tasks`, `es_ray.atari_pipelines`), so that `pip install` of a
  plug-in makes its name valid.

An entry is a "module:attribute" string, imported on first use: validating a config lists the
allowed names without importing torch or an emulator. A plug-in that cannot be imported, lacks
its attribute or is not of its kind is a `ConfigError` naming it, before Ray starts.
"""

from __future__ import annotations

import contextlib
import importlib
import sys
from importlib import metadata
from pathlib import Path

from es_ray.errors import ConfigError


def is_import_path(name: object) -> bool:
    """`package.module:Attribute` (a registered name never holds a colon)."""
    if not isinstance(name, str) or name.count(":") != 1:
        return False
    module, attribute = name.split(":")
    return bool(module) and attribute.isidentifier() and all(part.isidentifier() for part in module.split("."))


class Registry:
    def __init__(self, key: str, kind: str, entries: dict[str, str], group: str, validator: str | None = None):
        self.key, self.kind, self.entries, self.group = key, kind, dict(entries), group
        self.validator = validator  # "module:function" raising TypeError for an object of the wrong kind
        self._loaded: dict[str, object] = {}  # plug-ins resolved in this process: entry points are scanned once

    def installed(self) -> dict[str, str]:
        """Names that installed distributions declare under this kind's entry-point group."""
        return {ep.name: ep.value for ep in metadata.entry_points(group=self.group) if ep.name not in self.entries}

    def names(self) -> tuple[str, ...]:
        return tuple(self.entries) + tuple(self.installed())

    def __contains__(self, name: object) -> bool:
        return isinstance(name, str) and (name in self.entries or is_import_path(name) or name in self.installed())

    def check(self, name: str) -> None:
        """An unknown name is a ConfigError listing the known ones; a plug-in is imported and
        checked to be of its kind."""
        if name not in self.entries:
            self.get(name)

    def get(self, name: str):
        if name in self.entries:
            module, attribute = self.entries[name].split(":")
            return getattr(importlib.import_module(module), attribute)
        if name in self._loaded:  # a worker asks once per episode (behaviours): no second scan
            return self._loaded[name]
        target = name if is_import_path(name) else self.installed().get(name)
        if target is None:
            raise ConfigError(
                self.key, f"unknown {self.kind} {name!r}", ", ".join(self.names()) + ", or package.module:Attribute"
            )
        self._loaded[name] = loaded = self._load(name, target)
        return loaded

    def _load(self, name: str, target: str):
        module, _, attribute = target.partition(":")
        what = f"{self.kind} {name!r}" + ("" if target == name else f" ({target}, entry point of {self.group})")
        try:
            loaded = importlib.import_module(module)
        except Exception as exc:  # an ImportError, or whatever the plug-in's own import raised
            raise ConfigError(
                self.key, f"{what}: cannot import {module!r}: {type(exc).__name__}: {exc}", _IMPORTABLE
            ) from None
        if not attribute or not hasattr(loaded, attribute):
            raise ConfigError(
                self.key, f"{what}: module {module!r} has no attribute {attribute!r}", _IMPORTABLE
            ) from None
        obj = getattr(loaded, attribute)
        if self.validator is not None:
            check_module, check_name = self.validator.split(":")
            try:
                getattr(importlib.import_module(check_module), check_name)(obj)
            except TypeError as exc:
                raise ConfigError(self.key, f"{what}: {exc}", f"a {self.kind} as docs/pages/plugins.md says") from None
        return obj


_IMPORTABLE = "package.module:Attribute, importable where the run's processes run"


def runtime_env_paths(runtime_env: object) -> list[str]:
    """The folders that Ray's runtime_env puts on the workers' import path and that exist on
    this machine: a local `working_dir`, and the parent folder of each local `py_modules`
    package (or the folder of a single-file module). Remote URIs and pip packages are not here."""
    if not isinstance(runtime_env, dict):
        return []
    paths = []
    working_dir = runtime_env.get("working_dir")
    if isinstance(working_dir, str) and Path(working_dir).is_dir():
        paths.append(str(Path(working_dir).resolve()))
    modules = runtime_env.get("py_modules") or []
    for entry in modules if isinstance(modules, list) else []:
        if isinstance(entry, str) and Path(entry).exists() and not entry.endswith(".whl"):
            paths.append(str(Path(entry).resolve().parent))
    return paths


@contextlib.contextmanager
def plugin_search_path(paths: list[str]):
    """Plug-ins that reach the cluster only through the runtime_env are checked here, before
    Ray starts, from the same local folders (`runtime_env_paths`): they are on sys.path while
    the config is checked, then taken off again (what was imported stays imported)."""
    added = [p for p in paths if p not in sys.path]
    sys.path[:0] = added
    try:
        yield
    finally:
        for p in added:
            with contextlib.suppress(ValueError):
                sys.path.remove(p)


STRATEGIES = Registry(
    "optimizer.name",
    "strategy",
    {
        "canonical": "es_ray.optimizers.canonical:CanonicalES",  # Chrabaszcz et al. 2018, Algorithm 2
        "openai": "es_ray.optimizers.openai:OpenAIES",  # Salimans et al. 2017 (the paper's Algorithm 1)
        "sep_cma_es": "es_ray.optimizers.sep_cma:SepCMAES",  # Ros & Hansen 2008, diagonal CMA-ES
        "snes": "es_ray.optimizers.snes:SNES",  # Schaul, Glasmachers & Schmidhuber 2011
        "pgpe": "es_ray.optimizers.pgpe:PGPE",  # Sehnke et al. 2010, with ClipUp (Toklu et al. 2020)
        "ars": "es_ray.optimizers.ars:ARS",  # Mania, Guy & Recht 2018, Algorithm 2 (V1, V2, -t)
        "ga": "es_ray.optimizers.ga:DeepGA",  # Such et al. 2017, Deep Neuroevolution
        "ns_es": "es_ray.optimizers.novelty:NSES",  # Conti et al. 2018, novelty only
        "nsr_es": "es_ray.optimizers.novelty:NSRES",  # Conti et al. 2018, reward and novelty ranks
    },
    group="es_ray.strategies",
    validator="es_ray.optimizers.base:check_strategy_class",
)
STEP_RULES = Registry(
    "optimizer.step",
    "step rule",
    {
        "adam": "es_ray.optimizers.steps:Adam",
        "sgd": "es_ray.optimizers.steps:SGDMomentum",
        "clipup": "es_ray.optimizers.steps:ClipUp",
    },
    group="es_ray.step_rules",
    validator="es_ray.optimizers.steps:check_step_rule",
)
BEHAVIOURS = Registry(
    "optimizer.behaviour",
    "behaviour characterisation",
    {
        "ram": "es_ray.envs.behaviour:final_ram",  # Conti et al. 2018 on Atari: the RAM at the episode's end
        "final_obs": "es_ray.envs.behaviour:final_observation",
    },
    group="es_ray.behaviours",
    validator="es_ray.envs.behaviour:check_behaviour",
)
POLICIES = Registry(
    "policy.name",
    "policy",
    {
        "mlp": "es_ray.policies.mlp:MLPPolicy",
        "linear": "es_ray.policies.mlp:LinearPolicy",
        "nature": "es_ray.policies.networks:NaturePolicy",
    },
    group="es_ray.policies",
    validator="es_ray.policies.make:check_policy_class",
)
OBJECTIVES = Registry(
    "objective.function",
    "objective",
    {
        "sphere": "es_ray.objectives:sphere",  # −Σ x², the smoke test of every strategy
        "rastrigin": "es_ray.objectives:rastrigin",  # Rastrigin 1974: many local optima
    },
    group="es_ray.objectives",
    validator="es_ray.objectives:check_objective",
)
TASKS = Registry(
    "llm.task",
    "text task",
    {
        "countdown": "es_ray.envs.text_tasks:Countdown",  # Qiu et al. 2025 (after TinyZero): numbers to a target
    },
    group="es_ray.tasks",
    validator="es_ray.envs.text_tasks:check_task",
)
ATARI_PIPELINES = Registry(
    "env.preprocessing",
    "Atari pipeline",
    {
        "paper": "es_ray.envs.paper_atari:PaperPipeline",  # the published code's wrappers
        "gymnasium": "es_ray.envs.gymnasium_atari:GymnasiumPipeline",  # gymnasium's AtariPreprocessing
    },
    group="es_ray.atari_pipelines",
)

RUN_KINDS = Registry(
    "objective.function | llm.model",  # the keys that claim a run for a kind (es_ray.play.kinds)
    "run kind",
    {
        "environment": "es_ray.play.kinds:EnvironmentRun",  # the default: a policy's episodes in an env
        "objective": "es_ray.play.kinds:ObjectiveRun",  # objective.function: a black box, no env
        "llm": "es_ray.play.kinds:LanguageModelRun",  # llm.model: a language model on a text task
    },
    group="es_ray.run_kinds",
    validator="es_ray.play.kinds:check_run_kind_class",
)

KINDS = (
    STRATEGIES,
    STEP_RULES,
    POLICIES,
    OBJECTIVES,
    TASKS,
    BEHAVIOURS,
    ATARI_PIPELINES,
    RUN_KINDS,
)  # every kind, once


def names_help() -> str:
    """The registered names, for a command's --help."""
    return (
        f"optimizer.name: {', '.join(STRATEGIES.names())}; "
        f"optimizer.step (openai, pgpe): {', '.join(STEP_RULES.names())}; "
        f"policy.name: auto, {', '.join(POLICIES.names())}; objective.function: {', '.join(OBJECTIVES.names())}; "
        f"llm.task: {', '.join(TASKS.names())}; "
        f"env.preprocessing (ALE ids): "
        f"{', '.join(ATARI_PIPELINES.names())}; each also takes a plug-in, package.module:Attribute"
    )
