"""A built config checked: the strategy's own checks, every key's declared constraint, then
what relates keys of different sections (one ConfigError naming a key, before Ray starts)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from es_ray.config.schema import DISPATCHERS_PER_RELAY, Config, OptimizerConfig
from es_ray.errors import ConfigError
from es_ray.extras import require
from es_ray.registry import ATARI_PIPELINES, OBJECTIVES, POLICIES, RUN_KINDS, STRATEGIES, TASKS


def _check(ok: bool, key: str, problem: str, allowed: str) -> None:
    if not ok:
        raise ConfigError(key, problem, allowed)


def check_keys(section: Any, prefix: str = "") -> None:
    """Every key's declared constraint (`key(..., check=...)`), section by section; a null value
    is the type's to allow (an `int | None` key), not the constraint's."""
    for f in dataclasses.fields(section):
        value = getattr(section, f.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, OptimizerConfig):
            check_keys(value, f"{prefix}{f.name}.")
            continue
        check = f.metadata.get("check")
        if check is not None and value is not None and not check.holds(value):
            raise ConfigError(f"{prefix}{f.name}", check.problem.format(value), check.allowed)


def noise_seed(config: Config) -> int:
    """The seed of a run's noise: its table's, or its counters' key."""
    return config.seed if config.noise.seed is None else config.noise.seed


def run_kind_name(config: Config) -> str:
    """The name of the run kind (es_ray.registry.RUN_KINDS) that claims `config` by its key
    (`claimed_by`: objective.function, llm.model), or of the default kind (an environment) where
    none does; claimed by two kinds, a ConfigError naming both keys."""
    kinds = {name: RUN_KINDS.get(name) for name in RUN_KINDS.names()}
    claimed = [name for name, kind in kinds.items() if kind.claimed_by is not None and kind.claims(config)]
    if len(claimed) > 1:
        keys = [kinds[name].claimed_by for name in claimed]
        raise ConfigError(
            keys[-1],
            f"set together with {', '.join(keys[:-1])}",
            "one of " + ", ".join(keys) + " (a run plays one thing)",
        )
    return claimed[0] if claimed else next(name for name, kind in kinds.items() if kind.claimed_by is None)


def validate(c: Config) -> None:
    """The strategy's own checks, every key's declared constraint, then what relates keys."""
    c.optimizer.params.check()  # the strategy's own checks (also run when its section is read)
    check_keys(c)
    w, e, p, o = c.workers, c.env, c.policy, c.objective
    lowrank = [n for n in STRATEGIES.names() if STRATEGIES.get(n).lowrank_noise]
    _check(
        w.lockstep == 1 or c.optimizer.lowrank_rank is not None,
        "workers.lockstep",
        f"K = {w.lockstep} slots share θ_t's weights, which needs optimizer.noise: lowrank "
        f"(strategy {c.optimizer.name}, noise {'lowrank' if c.optimizer.lowrank_rank else 'full'})",
        f"1, or K >= 2 with optimizer.noise: lowrank ({', '.join(lowrank)})",
    )
    _check(
        w.dispatchers_per_relay == DISPATCHERS_PER_RELAY or w.dispatch in ("relayed", "auto"),
        "workers.dispatchers_per_relay",
        f"{w.dispatchers_per_relay} with workers.dispatch: {w.dispatch}, which deals through no relays",
        f"{DISPATCHERS_PER_RELAY} (the default), or workers.dispatch: relayed or auto",
    )
    if w.theta == "node":
        _check(
            c.optimizer.strategy.theta_on_node,
            "workers.theta",
            f"node with strategy {c.optimizer.name}, whose step is not one weighted sum of perturbations",
            "driver, or node with a strategy that declares theta_on_node: "
            + ", ".join(n for n in STRATEGIES.names() if STRATEGIES.get(n).theta_on_node),
        )
        _check(
            w.dispatch != "direct",
            "workers.theta",
            "node with workers.dispatch: direct (θ_t is held by the node dispatchers)",
            "node with workers.dispatch: per_node, relayed or auto, or workers.theta: driver",
        )
        _check(
            w.lockstep == 1 or run_kind_name(c) == "llm",
            "workers.theta",
            f"node with workers.lockstep: {w.lockstep} (supported together for llm: runs only)",
            "node with workers.lockstep: 1, or workers.theta: driver",
        )
    ATARI_PIPELINES.check(e.preprocessing)
    _check(
        e.sticky_actions == 0 or e.reset == "reload" or not e.id.startswith("ALE/"),
        "env.sticky_actions",
        f"{e.sticky_actions} with env.reset: snapshot, which restores ALE's random state every episode "
        "(the sticky actions would repeat)",
        "0 with env.reset: snapshot, or env.reset: reload",
    )
    wanted = c.optimizer.obs_norm
    if wanted is not None:
        _check(
            p.obs_norm is None or p.obs_norm == wanted,
            "policy.obs_norm",
            f"{p.obs_norm}, but optimizer {c.optimizer.name} version {c.optimizer.params.version} plays "
            + ("normalised" if wanted else "raw")
            + " observations",
            f"{str(wanted).lower()} or null with that version",
        )
    kind = run_kind_name(c)  # one run kind claims the config, or none (es_ray.play.kinds)
    if kind == "llm":  # the keys of the section that claimed the run
        TASKS.check(c.llm.task)
    if p.name != "auto":
        POLICIES.check(p.name)  # a registered name, an installed one, or a plug-in's import path
    if kind == "objective":
        OBJECTIVES.check(o.function)
        _check(o.dim is None or o.dim >= 1, "objective.dim", f"{o.dim}", "an integer >= 1")
        if isinstance(o.theta0, str):
            _check(
                Path(o.theta0).is_file(), "objective.theta0", f"no such file {o.theta0!r}", "a number or a .npy file"
            )
        else:
            _check(o.dim is not None, "objective.dim", "is not set", "the length of the parameter vector")
    if c.run.tensorboard:
        require("analysis", "run.tensorboard", "true (TensorBoard scalars)", ("tensorboardX",))
    if c.tracking.mlflow.uri is not None:
        require("tracking", "tracking.mlflow.uri", f"MLflow tracking ({c.tracking.mlflow.uri})", ("mlflow",))
    if c.tracking.wandb.project is not None:
        require("tracking", "tracking.wandb.project", f"W&B tracking ({c.tracking.wandb.project})", ("wandb",))
    s = c.stop
    _check(
        any(getattr(s, k) is not None for k in ("generations", "frames", "time_s", "eval_return")),
        "stop",
        "no stop condition is set",
        "at least one of generations, frames, time_s, eval_return",
    )
