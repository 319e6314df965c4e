"""What plays a run's candidates, chosen by its config: episodes of a policy in an environment
(es_ray.play.rollout), or calls of a black-box objective (es_ray.play.objective)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from es_ray.config import Config, ConfigError
from es_ray.envs.make import check_env, make_env
from es_ray.extras import require
from es_ray.play.objective import ObjectiveEvaluator, ObjectiveParams, theta0_of
from es_ray.play.protocol import PolicyFacts
from es_ray.registry import POLICIES, TASKS
from es_ray.seeding import INIT, REFERENCE, stream

# es_ray.play.rollout (episodes, networks) imports gymnasium, cv2 and the environments, and a
# torch network imports torch (1.2 s): it is imported where an episode or a network is made, so
# that the commands check a config, and start Ray, without them.


def make_evaluator(config: Config, table: np.ndarray | None, policy_state: dict | None = None):
    """A worker's player: an `Evaluator` (env and policy), an `ObjectiveEvaluator` or a
    `LanguageModelEvaluator` (es_ray.play.language)."""
    if config.objective.function is not None:
        return ObjectiveEvaluator(config, table)
    if config.llm.model is not None:
        from es_ray.play.language import LanguageModelEvaluator

        return LanguageModelEvaluator(config, table)
    from es_ray.play.rollout import Evaluator

    return Evaluator(config, table, policy_state)


def run_policy(config: Config, reference_rng: np.random.Generator | None):
    """The driver's policy (θ₀, parameter shapes, the statistic it declares) and, given
    `reference_rng`, the policy state a new run starts from (the VBN reference batch, say),
    made by playing a probe environment; an objective has neither environment nor state."""
    if config.objective.function is not None:
        return ObjectiveParams(config.objective), {}
    if config.llm.model is not None:
        from es_ray.policies.causal_lm import LanguageModelParams

        return LanguageModelParams(config.llm), {}
    from es_ray.play.rollout import build_policy

    probe = make_env(config.env)
    try:
        policy = build_policy(config, probe)
        state = policy.initial_state(probe, reference_rng) if reference_rng is not None else None
    finally:
        probe.close()
    return policy, state


def policy_facts(config: Config, fresh: bool) -> PolicyFacts:
    """θ₀ (from the run's INIT stream), the parameter shapes and statistic of the run's policy
    and, if `fresh` (a new run, not a resume), the policy state it starts from (REFERENCE
    stream): the same numbers in any process on any machine."""
    policy, state = run_policy(config, stream(config.seed, REFERENCE) if fresh else None)
    shapes = tuple(tuple(int(n) for n in shape) for shape in policy.param_shapes())
    return PolicyFacts(policy.init_theta(stream(config.seed, INIT)), shapes, policy.statistic, state)


def check_playable(config: Config) -> None:
    """Before Ray starts: the environment can be made (es_ray.envs.make.check_env), or the
    objective's θ₀ can be read and has objective.dim numbers. A ConfigError otherwise."""
    if config.llm.model is not None:
        check_language_model(config)
        return
    if config.objective.function is None:
        check_env(config.env)
        if config.policy.name not in POLICIES.entries and config.policy.name != "auto":
            check_policy_plugin(config)
        return
    try:
        theta0_of(config.objective)
    except ValueError as exc:
        raise ConfigError(
            "objective.theta0", str(exc).removeprefix("objective.theta0 "), "a .npy file of objective.dim numbers"
        ) from None


def check_language_model(config: Config) -> None:
    """`llm.model` can be loaded where the run starts: transformers is installed, and a local
    directory holds a saved model (a hub id is resolved by the workers, from their cache or the
    hub); the task's class takes `llm.task_kwargs`."""
    require("llm", "llm.model", repr(config.llm.model))
    model = config.llm.model
    looks_local = model.startswith((".", "/", "~")) or Path(model).exists()
    if looks_local and not (Path(model).expanduser() / "config.json").is_file():
        raise ConfigError("llm.model", f"{model!r} holds no config.json", "a directory written by save_pretrained")
    try:
        TASKS.get(config.llm.task)(**config.llm.task_kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError("llm.task_kwargs", f"{config.llm.task}: {exc}", "the keywords of the task's class") from None


def check_policy_plugin(config: Config) -> None:
    """A policy of the user's is built once on the environment, so that a network that does not
    fit it (wrong input or output size, a constructor that raises) is named before Ray starts."""
    from es_ray.play.rollout import build_policy

    env = make_env(config.env)
    try:
        build_policy(config, env)
    except Exception as exc:  # the user's constructor or forward may raise anything
        raise ConfigError(
            "policy.name",
            f"policy {config.policy.name!r} on {env.observation_space} → {env.action_space}: "
            f"{type(exc).__name__}: {exc}",
            "a torch.nn.Module built as MyNet(observation_space, action_space, **policy.kwargs), one output per action",
        ) from None
    finally:
        env.close()
