"""The config reference, generated from the schema's dataclasses and each strategy's Params
(docs/hooks.py writes it into the documentation), so that it cannot drift from the code."""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass
from typing import Any

import yaml

from es_ray.config.parsing import describe_type
from es_ray.config.schema import Config, OptimizerConfig
from es_ray.registry import STRATEGIES


@dataclass(frozen=True)
class KeyDoc:
    """One config key as the reference documents it."""

    key: str  # dotted, e.g. env.max_episode_steps
    type: str  # as an error message says it, e.g. "an integer or null"
    default: str  # as YAML writes it
    doc: str


def _yaml_value(value: Any) -> str:
    return yaml.safe_dump(value, default_flow_style=True).strip().removesuffix("...").strip()


def describe(cls: type = Config, prefix: str = "") -> list[KeyDoc]:
    """Every key of the schema, section by section, from the dataclasses themselves (so the
    reference cannot drift from the code); `optimizer` lists its `name` only, as each strategy
    documents its own keys (`describe_strategy`)."""
    rows = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp, key_name = hints[f.name], f"{prefix}{f.name}"
        if tp is OptimizerConfig:
            doc = "the strategy: " + ", ".join(STRATEGIES.names()) + "; its own keys beside it (below)"
            rows.append(KeyDoc(f"{key_name}.name", "a string", OptimizerConfig.name, doc))
        elif dataclasses.is_dataclass(tp):
            rows.extend(describe(tp, f"{key_name}."))
        else:
            default = f.default_factory() if f.default is dataclasses.MISSING else f.default
            rows.append(KeyDoc(key_name, describe_type(tp), _yaml_value(default), f.metadata.get("doc", "")))
    return rows


def describe_strategy(name: str) -> list[KeyDoc]:
    """The keys of strategy `name` (its `Params`), as `optimizer.<key>`."""
    params = STRATEGIES.get(name).Params
    hints = typing.get_type_hints(params)
    return [
        KeyDoc(f"optimizer.{f.name}", describe_type(hints[f.name]), _yaml_value(f.default), f.metadata.get("doc", ""))
        for f in dataclasses.fields(params)
    ]


def section_docs() -> dict[str, str]:
    """The one-line description of each section of the config."""
    return {
        f.name: f.metadata["doc"]
        for f in dataclasses.fields(Config)
        if "doc" in f.metadata and f.name not in ("name", "seed")
    }
