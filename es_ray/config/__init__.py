"""Run configuration: YAML files loaded into frozen, typed dataclasses, one job a module.

    keys.py         how a key is declared: key(default, doc, check), Range, OneOf, Each
    schema.py       every section and key (Config, EnvConfig, …), the allowed values
    parsing.py      a raw mapping into the dataclasses: types coerced, unknown keys refused
    overrides.py    --set KEY=VALUE into the raw mapping, checked against the schema
    upgrades.py     configs saved by an older es_ray: numbered steps from their schema_version
    loading.py      a file or mapping to a validated Config (load_config, build_config)
    validation.py   every key's constraint and what relates keys (before Ray starts)
    saving.py       a Config as plain values (to_dict) and as the YAML a run saves (dump_yaml)
    reference.py    the key reference of the documentation, from the dataclasses

Every key has a default; `configs/default.yaml` lists them all. Bad input raises
`ConfigError(key, problem, allowed)`, which the commands print as one line, `error: <key>:
<problem> (allowed: <allowed>)`, exiting with status 2 before any Ray work starts.
"""

from es_ray.config.keys import Each, OneOf, Range, key, key_dict, key_list, section
from es_ray.config.loading import build_config, config_from_dict, load_config, resolved
from es_ray.config.overrides import apply_overrides, parse_override
from es_ray.config.reference import KeyDoc, describe, describe_strategy, section_docs
from es_ray.config.saving import dump_yaml, saved_dict, to_dict
from es_ray.config.schema import (
    ACTIVATIONS,
    BACKENDS,
    BOX_ACTIONS,
    DISPATCH,
    DISPATCHERS_PER_RELAY,
    NOISE_SOURCES,
    RESETS,
    THETA_HOMES,
    CheckpointConfig,
    Config,
    EnvConfig,
    EvalConfig,
    LLMConfig,
    NoiseConfig,
    ObjectiveConfig,
    OptimizerConfig,
    PolicyConfig,
    RayConfig,
    RunConfig,
    StopConfig,
    WorkersConfig,
)
from es_ray.config.upgrades import SCHEMA_VERSION, upgrade_saved
from es_ray.config.validation import check_keys, noise_seed, run_kind_name, validate
from es_ray.errors import ConfigError

__all__ = [
    "Config",
    "ConfigError",
    "load_config",
    "build_config",
    "config_from_dict",
    "to_dict",
    "saved_dict",
    "dump_yaml",
    "describe",
    "describe_strategy",
    "SCHEMA_VERSION",
    "ACTIVATIONS",
    "BACKENDS",
    "BOX_ACTIONS",
    "DISPATCH",
    "DISPATCHERS_PER_RELAY",
    "NOISE_SOURCES",
    "RESETS",
    "THETA_HOMES",
    "CheckpointConfig",
    "EnvConfig",
    "EvalConfig",
    "LLMConfig",
    "NoiseConfig",
    "ObjectiveConfig",
    "OptimizerConfig",
    "PolicyConfig",
    "RayConfig",
    "RunConfig",
    "StopConfig",
    "WorkersConfig",
    "Each",
    "OneOf",
    "Range",
    "key",
    "key_dict",
    "key_list",
    "section",
    "KeyDoc",
    "section_docs",
    "apply_overrides",
    "parse_override",
    "resolved",
    "upgrade_saved",
    "check_keys",
    "noise_seed",
    "run_kind_name",
    "validate",
]
