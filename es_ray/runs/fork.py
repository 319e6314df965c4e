"""Forking a run: a new run directory that starts from another run's checkpoint (θ, the strategy's
state, the policy state, the counters and the RNG) with some hyperparameters changed.

    python -m es_ray.run --fork RUN_OR_CHECKPOINT_DIR --set optimizer.sigma=0.02 --out NEW

`fork` writes NEW as a run directory whose only checkpoint is the source's under the changed
config, whose metrics are the source's rows up to that checkpoint, and whose run.json records
where it came from (`forked_from`) and the whole chain of forks before it (`lineage`); the run
then continues as a resume of NEW. This is the exploit step of Population Based Training
(es_ray.tune --scheduler pbt) and a user's "what if σ had been smaller from here".

A changed strategy parameter that the strategy keeps in its state (σ of Canonical and OpenAI
ES, of the GA) is written into that state, so the fork uses the new value from its first
generation. What θ's meaning depends on cannot change: the env, the policy, the noise table.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from es_ray.config import Config, ConfigError, apply_overrides, config_from_dict, parse_override, to_dict
from es_ray.runs import checkpoint as ckpt
from es_ray.runs.rundir import RunDir

FORK_KEYS = ("optimizer.", "stop.", "workers.", "checkpoint.", "eval.", "name")
FIXED = "env.*, policy.*, noise.*, seed and optimizer.name"


def source_checkpoint(source: Path) -> Path:
    """The checkpoint a fork starts from: `source` itself, or a run directory's newest valid one."""
    if (source / ckpt.MANIFEST).is_file():
        return source
    if not (source / "config.yaml").is_file():
        problem = f"{str(source)!r} is neither a checkpoint nor a run directory"
        raise ConfigError("--fork", problem, "an es_ray run or checkpoint directory")
    for path in reversed(ckpt.list_checkpoints(source)):
        try:
            ckpt.load(path)
            return path
        except ckpt.CheckpointError:
            continue
    raise ConfigError("--fork", f"{str(source)!r} holds no valid checkpoint", "a run with at least one checkpoint")


def _flat(data: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in data.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def forked_config(base: Config, sets: list[str]) -> tuple[Config, dict]:
    """`base` with the `--set` overrides; returns it with {key: [old, new]} of what changed."""
    for text in sets:
        key, _ = parse_override(text)
        if not key.startswith(FORK_KEYS) or key == "optimizer.name":
            raise ConfigError(key, "cannot change in a fork (θ would mean something else)", f"anything but {FIXED}")
    data = to_dict(base)
    apply_overrides(data, sets)
    config = config_from_dict(data)
    old, new = _flat(to_dict(base)), _flat(to_dict(config))
    return config, {k: [old.get(k), new[k]] for k in new if old.get(k) != new[k]}


def fork(source: Path, sets: list[str], out: Path) -> Config:
    """Write `out` as a run directory that continues `source`'s checkpoint under the changed
    config (see the module docstring); return that config."""
    path = source_checkpoint(source)
    start = ckpt.load(path)
    config, changed = forked_config(start.config, sets)
    state = dict(start.optimizer)
    for key, (_, value) in changed.items():
        name = key.removeprefix("optimizer.")
        if key.startswith("optimizer.") and name in state:
            state[name] = value  # σ and the like live in the strategy's state: the fork's value wins
    parent_run = path.parent.parent  # <run>/checkpoints/gen_<N>
    parent_info = _read_json(parent_run / "run.json")
    origin = {
        "run": str(parent_run.resolve()),
        "checkpoint": path.name,
        "generation": start.generation,
        "frames": start.frames,
        "changed": changed,
    }
    run = RunDir(out)
    run.create(config, {"forked_from": origin, "lineage": [*parent_info.get("lineage", []), origin]})
    rows = [r for r in RunDir(parent_run).read_metrics() if r["generation"] < start.generation]
    (out / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    if start.policy_state:
        run.save_policy_state(start.policy_state)
    ckpt.save(out, dataclasses.replace(start, config=config, optimizer=state, mark=None))
    return config


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
