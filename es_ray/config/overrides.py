"""`--set KEY=VALUE` overrides into a config's raw mapping, each key checked against the
schema; an override that switches the strategy drops the file's keys the new one does not take."""

from __future__ import annotations

import dataclasses
import typing
from typing import Any

import yaml

from es_ray.config.schema import Config, OptimizerConfig
from es_ray.errors import ConfigError
from es_ray.registry import STRATEGIES, runtime_env_paths


def set_dotted(data: dict, key: str, value: Any) -> None:
    parts = key.split(".")
    node, cls = data, Config
    for i, part in enumerate(parts):
        if cls is OptimizerConfig:  # the strategy's keys: checked once the strategy is known
            if i != len(parts) - 1:
                raise ConfigError(".".join(parts[: i + 1]), "is a value, not a section", "a key without sub-keys")
            node[part] = value
            return
        names = {f.name: f for f in dataclasses.fields(cls)}
        if part not in names:
            raise ConfigError(".".join(parts[: i + 1]), "unknown key", ", ".join(names))
        tp = typing.get_type_hints(cls)[part]
        if i == len(parts) - 1:
            if dataclasses.is_dataclass(tp):
                raise ConfigError(
                    key,
                    "is a section, not a value",
                    "one of its keys, e.g. " + f"{key}.{dataclasses.fields(tp)[0].name}",
                )
            node[part] = value
        else:
            if not dataclasses.is_dataclass(tp):
                raise ConfigError(".".join(parts[: i + 1]), "is a value, not a section", "a key without sub-keys")
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(".".join(parts[: i + 1]), "expected a mapping", "a YAML mapping of keys")
            cls = tp


def parse_override(text: str) -> tuple[str, Any]:
    """`KEY=VALUE` with VALUE read as YAML (so 0.01, true, null, [64, 64] work)."""
    if "=" not in text:
        raise ConfigError(text, "override is not KEY=VALUE", "--set section.key=value")
    key, raw = text.split("=", 1)
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError:
        value = raw
    return key.strip(), value


def runtime_env_paths_of(data: dict, overrides: list[str]) -> list[str]:
    """The local folders of the runtime_env in the file and of one given as an override."""
    section = data.get("ray") if isinstance(data.get("ray"), dict) else {}
    envs = [section.get("runtime_env")]
    envs += [value for key, value in map(parse_override, overrides) if key == "ray.runtime_env"]
    return [path for env in envs for path in runtime_env_paths(env)]


def drop_keys_of_switched_strategy(data: dict, in_file: dict, overrides: list[str]) -> str | None:
    """When the overrides name another strategy than the file, the file's optimizer keys that
    it does not take go (a key it does not take given on the command line stays an error);
    returns the line that lists them, or None."""
    optimizer = data.get("optimizer")
    if not isinstance(optimizer, dict):
        return None
    old = in_file.get("name", OptimizerConfig.name)
    new = optimizer.get("name", OptimizerConfig.name)
    if new == old or not isinstance(new, str) or new not in STRATEGIES:
        return None
    takes = {f.name for f in dataclasses.fields(STRATEGIES.get(new).Params)}
    on_command_line = {parse_override(text)[0].removeprefix("optimizer.") for text in overrides}
    dropped = [k for k in in_file if k != "name" and k not in takes and k not in on_command_line]
    for key in dropped:
        del optimizer[key]
    if not dropped:
        return None
    keys = ", ".join(f"optimizer.{k}" for k in dropped)
    return f"optimizer.name is {new} (the file says {old}): dropped the file's {keys}, which {new} does not take"


def apply_overrides(data: dict, overrides: list[str]) -> None:
    """`KEY=VALUE` overrides into a config's raw mapping, each key checked against the schema."""
    for text in overrides:
        key, value = parse_override(text)
        set_dotted(data, key, value)
