"""Configs saved by an older es_ray, read as the schema of today: a chain of small numbered
steps, each from one schema version to the next. A saved config (a run's or a checkpoint's
config.yaml, a sweep's base) carries `schema_version`; one saved before es_ray wrote it is of the
version its keys show, since every saved config lists every key of its version.

    version 1: es_ray 0.1   one flat optimizer section (every strategy's keys); Atari played
                            what is now env.preprocessing: gymnasium
    version 2: es_ray 0.2   each strategy its own keys; env.preprocessing
    version 3: es_ray 0.3   env.reset (Atari from a power-on snapshot), policy.backend (numpy MLP)

A step changes only what its version lacked, so that a run resumes as it ran. A new version is
a new step here, SCHEMA_VERSION raised, and a config saved by the version before as test data
(tests/data/saved_configs).
"""

from __future__ import annotations

import dataclasses

from es_ray.errors import ConfigError
from es_ray.registry import STRATEGIES

SCHEMA_VERSION = 3
"""The version of the schema this es_ray writes (a saved config's `schema_version`)."""

DEFAULT_STRATEGY = "canonical"  # optimizer.name where a saved config leaves it out


def _is_atari(data: dict) -> bool:
    env = data.get("env")
    return isinstance(env, dict) and str(env.get("id", "")).startswith("ALE/")


def to_2(data: dict) -> None:
    """0.1 → 0.2: the optimizer section listed every key of the one flat schema, of which the
    strategy used its own only: the others go. An Atari run played what is now `gymnasium`."""
    optimizer = data.get("optimizer")
    if isinstance(optimizer, dict) and optimizer.get("name", DEFAULT_STRATEGY) in STRATEGIES:
        takes = {f.name for f in dataclasses.fields(STRATEGIES.get(optimizer.get("name", DEFAULT_STRATEGY)).Params)}
        for key in [k for k in optimizer if k != "name" and k not in takes]:
            del optimizer[key]
    if _is_atari(data) and "preprocessing" not in data["env"]:
        data["env"]["preprocessing"] = "gymnasium"


def to_3(data: dict) -> None:
    """0.2 → 0.3: every Atari episode reloaded the ROM (`env.reset: reload`); the MLP was
    computed by torch.nn layers (`policy.backend: torch`)."""
    if _is_atari(data) and "reset" not in data["env"]:
        data["env"]["reset"] = "reload"
    policy = data.setdefault("policy", {})
    if isinstance(policy, dict) and "backend" not in policy:
        policy["backend"] = "torch"


STEPS = {1: to_2, 2: to_3}
"""version → the step that reads a config of that version as the next version."""


def version_of(data: dict) -> int:
    """A saved config's schema version: its `schema_version`, or for one saved before es_ray
    wrote it, what its keys show (0.3 wrote policy.backend and env.reset, 0.2 env.preprocessing)."""
    if "schema_version" in data:
        version = data["schema_version"]
        if not isinstance(version, int) or isinstance(version, bool) or not 1 <= version <= SCHEMA_VERSION:
            raise ConfigError(
                "schema_version",
                f"{version!r}: this es_ray reads versions 1 to {SCHEMA_VERSION} (a newer es_ray saved this)",
                f"an integer from 1 to {SCHEMA_VERSION}, or an es_ray new enough for the file",
            )
        return version
    policy = data.get("policy") if isinstance(data.get("policy"), dict) else {}
    env = data.get("env") if isinstance(data.get("env"), dict) else {}
    if "backend" in policy and "reset" in env:  # both came in 0.3
        return 3
    if "preprocessing" in env:
        return 2
    return 1


def upgrade_saved(data: dict) -> dict:
    """A saved config's mapping (changed in place) as the schema of today reads it: each step
    from its version on, and `schema_version` taken out (it is not a key of the schema)."""
    version = version_of(data)
    data.pop("schema_version", None)
    for step in range(version, SCHEMA_VERSION):
        STEPS[step](data)
    return data
