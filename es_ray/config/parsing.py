"""A raw mapping (YAML's) into the schema's dataclasses: each value coerced to its key's type,
an unknown key or a value of the wrong type one ConfigError naming the dotted key."""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any

from es_ray.config.schema import OptimizerConfig
from es_ray.errors import ConfigError
from es_ray.registry import STRATEGIES


def describe_type(tp: Any) -> str:
    args = typing.get_args(tp)
    if isinstance(tp, types.UnionType) and not is_optional(tp):
        return " or ".join(describe_type(a) for a in args)
    if is_optional(tp):
        inner = [a for a in args if a is not type(None)][0]
        return f"{describe_type(inner)} or null"
    if typing.get_origin(tp) is list:
        return "a list of " + {int: "integers", float: "numbers", str: "strings", bool: "true or false"}[args[0]]
    if typing.get_origin(tp) is dict:
        return "a mapping"
    return {int: "an integer", float: "a number", bool: "true or false", str: "a string"}[tp]


def is_optional(tp: Any) -> bool:
    return isinstance(tp, types.UnionType) and type(None) in typing.get_args(tp)


def _coerce(key: str, value: Any, tp: Any) -> Any:
    if is_optional(tp):
        if value is None:
            return None
        tp = [a for a in typing.get_args(tp) if a is not type(None)][0]
    if isinstance(tp, types.UnionType):  # e.g. float | str: the first type the value is
        for option in typing.get_args(tp):
            try:
                return _coerce(key, value, option)
            except ConfigError:
                continue
        raise ConfigError(key, f"wrong type {type(value).__name__} ({value!r})", describe_type(tp))
    if typing.get_origin(tp) is list:
        if not isinstance(value, list):
            raise ConfigError(key, f"expected a list, got {value!r}", describe_type(tp))
        return [_coerce(f"{key}[{i}]", v, typing.get_args(tp)[0]) for i, v in enumerate(value)]
    if typing.get_origin(tp) is dict:
        if not isinstance(value, dict) or not all(isinstance(k, str) for k in value):
            raise ConfigError(key, f"expected a mapping of names, got {value!r}", describe_type(tp))
        return dict(value)
    ok = {
        bool: isinstance(value, bool),
        int: isinstance(value, int) and not isinstance(value, bool),
        float: isinstance(value, (int, float)) and not isinstance(value, bool),
        str: isinstance(value, str),
    }[tp]
    if not ok:
        raise ConfigError(key, f"wrong type {type(value).__name__} ({value!r})", describe_type(tp))
    return float(value) if tp is float else value


def _build_optimizer(data: Any, prefix: str) -> OptimizerConfig:
    """The strategy named by `name`, then its Params from the other keys: a key it does not
    take is an error that lists the keys it does take."""
    if not isinstance(data, dict):
        raise ConfigError(prefix.rstrip("."), "expected a mapping", "a YAML mapping of keys")
    name = _coerce(f"{prefix}name", data.get("name", OptimizerConfig.name), str)
    strategy = STRATEGIES.get(name)
    keys = [f.name for f in dataclasses.fields(strategy.Params)]
    for key in data:
        if key != "name" and key not in keys:
            raise ConfigError(f"{prefix}{key}", f"not a parameter of {name}", "name, " + ", ".join(keys))
    params = build_section(strategy.Params, {k: v for k, v in data.items() if k != "name"}, prefix)
    params.check()
    return OptimizerConfig(name, params)


def build_section(cls: type, data: Any, prefix: str) -> Any:
    if cls is OptimizerConfig:
        return _build_optimizer(data, prefix)
    if not isinstance(data, dict):
        raise ConfigError(prefix.rstrip(".") or "<file>", "expected a mapping", "a YAML mapping of keys")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    for key in data:
        if key not in names:
            raise ConfigError(f"{prefix}{key}", "unknown key", ", ".join(names))
    kwargs = {}
    for name in names:
        if name not in data:
            continue
        tp = hints[name]
        if dataclasses.is_dataclass(tp):
            kwargs[name] = build_section(tp, data[name], f"{prefix}{name}.")
        else:
            kwargs[name] = _coerce(f"{prefix}{name}", data[name], tp)
    return cls(**kwargs)
