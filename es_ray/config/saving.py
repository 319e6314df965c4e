"""A config as plain values: a mapping (`to_dict`), and the YAML a run saves (`dump_yaml`),
which carries the schema's version (es_ray.config.upgrades.SCHEMA_VERSION)."""

from __future__ import annotations

import dataclasses

import yaml

from es_ray.config.schema import Config
from es_ray.config.upgrades import SCHEMA_VERSION


def to_dict(config: Config) -> dict:
    """Plain dicts of plain values, the optimizer section flat: {name, <its parameters>}."""
    data = dataclasses.asdict(config)
    data["optimizer"] = {"name": config.optimizer.name, **dataclasses.asdict(config.optimizer.params)}
    return data


def saved_dict(config: Config) -> dict:
    """`to_dict`, led by `schema_version`: what a run saves (config.yaml, a sweep's base), so
    that a later es_ray reads it through the upgrades from that version."""
    return {"schema_version": SCHEMA_VERSION, **to_dict(config)}


def dump_yaml(config: Config) -> str:
    """A run's config.yaml: `saved_dict` as YAML, in the schema's order."""
    return yaml.safe_dump(saved_dict(config), sort_keys=False)
