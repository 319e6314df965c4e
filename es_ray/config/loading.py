"""A config from a YAML file or a mapping: read, upgraded if it was saved by an older es_ray
(es_ray.config.upgrades), overridden, built into the schema's dataclasses, the keys that follow
from others filled in, validated."""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path
from typing import Any

import yaml

from es_ray.config.overrides import apply_overrides, drop_keys_of_switched_strategy, runtime_env_paths_of
from es_ray.config.parsing import build_section
from es_ray.config.schema import Config
from es_ray.config.upgrades import upgrade_saved
from es_ray.config.validation import validate
from es_ray.errors import ConfigError
from es_ray.registry import plugin_search_path
from es_ray.seeding import POWER_ON, episode_seed


def load_config(
    path: str | Path | None, overrides: list[str] = (), saved: bool = False, notes: list[str] | None = None
) -> Config:
    """Read a YAML file (None: all defaults), apply `KEY=VALUE` overrides, validate. `saved`: the
    file is a run's own config.yaml, maybe written by an older es_ray (es_ray.config.upgrades). A file that carries
    `schema_version` is read as a saved config whatever `saved` says.
    An override that switches `optimizer.name` drops the file's optimizer keys that the new
    strategy does not take, and says so in one line appended to `notes` (a warning when None)."""
    data: Any = {}
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise ConfigError("--config", f"no such file {str(p)!r}", "a path to a YAML file")
        try:
            data = yaml.safe_load(p.read_text()) or {}
        except yaml.YAMLError as exc:
            line = getattr(getattr(exc, "problem_mark", None), "line", None)
            where = f" at line {line + 1}" if line is not None else ""
            raise ConfigError("--config", f"cannot parse {str(p)!r}{where}", "valid YAML") from None
    if not isinstance(data, dict):
        raise ConfigError("--config", f"{path} does not hold a mapping", "a YAML mapping of keys")
    return build_config(data, overrides, saved, notes)


def build_config(data: dict, overrides: list[str] = (), saved: bool = False, notes: list[str] | None = None) -> Config:
    """`load_config` for a mapping already read (changed in place: copy it first to keep it).
    Plug-ins that reach the cluster only through ray.runtime_env are imported from its local
    folders (es_ray.registry.plugin_search_path)."""
    with plugin_search_path(runtime_env_paths_of(data, overrides)):
        if saved or "schema_version" in data:  # a run's saved config (maybe passed as --config)
            upgrade_saved(data)
        in_file = data.get("optimizer") if isinstance(data.get("optimizer"), dict) else {}
        in_file = dict(in_file)
        apply_overrides(data, overrides)
        note = drop_keys_of_switched_strategy(data, in_file, overrides)
        if note and notes is not None:
            notes.append(note)
        elif note:
            warnings.warn(note, stacklevel=2)
        config = resolved(build_section(Config, data, ""))
        validate(config)
    return config


def resolved(config: Config) -> Config:
    """The keys a config leaves null whose value follows from others, filled in (and then saved
    with the run, so that a resume or a fork reads them as they were): an Atari run that resets
    from a snapshot gets `env.power_on_seed` from `seed`; a strategy whose Params say what the
    observation normalisation must be (ARS's version) sets `policy.obs_norm`."""
    env, policy = config.env, config.policy
    if env.id.startswith("ALE/") and env.reset == "snapshot" and env.power_on_seed is None:
        env = dataclasses.replace(env, power_on_seed=episode_seed(config.seed, POWER_ON, 0, 0))
    wanted = config.optimizer.obs_norm
    if wanted is not None and policy.obs_norm is None:
        policy = dataclasses.replace(policy, obs_norm=wanted)
    if env is config.env and policy is config.policy:
        return config
    return dataclasses.replace(config, env=env, policy=policy)


def config_from_dict(data: dict, saved: bool = False) -> Config:
    """`build_config(data, saved=saved)`: a mapping with no overrides (the same path, plug-in search
    path included)."""
    return build_config(data, saved=saved)
