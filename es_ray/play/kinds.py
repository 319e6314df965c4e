"""Run kinds: what a run plays. A policy in an environment (the default), a black-box objective
(`objective.function`) or a language model on a text task (`llm.model`), each a class of the
same small protocol, registered in es_ray.registry.RUN_KINDS; the runtime, the commands and the
API ask `kind_of(config)` and never test which sections are set.

A kind other than the default *claims* a run by the key that turns it on (`claimed_by`); a run
claimed by none plays an environment, and a run claimed by two is refused. A fourth kind is one
module with such a class and one registry line.
"""

from __future__ import annotations

import inspect
from pathlib import Path

import numpy as np

from es_ray.config import Config, ConfigError, run_kind_name
from es_ray.envs.make import check_env, make_env
from es_ray.envs.text_tasks import check_reward
from es_ray.extras import require
from es_ray.registry import POLICIES, RUN_KINDS, TASKS

# es_ray.play.rollout (episodes, networks) imports gymnasium, cv2 and the environments, and a
# torch network imports torch (1.2 s): it is imported where an episode or a network is made, so
# that the commands check a config, and start Ray, without them.


class RunKind:
    """The protocol of a run kind (each method takes the run's config)."""

    claimed_by: str | None = None
    """The dotted key whose value (not null) makes a run this kind; None: the default kind."""

    facts_on_driver: bool = False
    """The driver makes θ₀ and the parameter shapes itself (no environment, no network to build);
    otherwise training worker 0 makes them (es_ray.runtime.training)."""

    has_policy: bool = True
    """θ is a policy that acts on observations (es_ray.load_policy gives its act())."""

    whole_lockstep_groups: bool = False
    """With `workers.lockstep: K`, offspring ids K·g … K·g + K − 1 are dealt together, never split
    (es_ray.runtime.dealing.group_of): the player batches them, and a sequence's outputs depend on
    its batch (a language model's padding); an environment's lockstep slots do not."""

    @classmethod
    def claims(cls, config: Config) -> bool:
        section, _, key = cls.claimed_by.partition(".")
        return getattr(getattr(config, section), key) is not None

    @classmethod
    def plays(cls, config: Config) -> str:
        """What a run of this kind plays, in a few words (an evaluation file's `env`)."""
        raise NotImplementedError

    @classmethod
    def check(cls, config: Config) -> None:
        """Before Ray starts: what the config names can be played here (a ConfigError otherwise)."""
        raise NotImplementedError

    @classmethod
    def player(cls, config: Config, table: np.ndarray | None, policy_state: dict | None):
        """A worker's player of candidates (es_ray.play.protocol's evaluator interface)."""
        raise NotImplementedError

    @classmethod
    def parameters(cls, config: Config, reference_rng: np.random.Generator | None):
        """The run's parameters (an object with `init_theta(rng)`, `param_shapes()` and
        `statistic`) and, given `reference_rng`, the policy state a new run starts from."""
        raise NotImplementedError


class EnvironmentRun(RunKind):
    """Episodes of a policy in a gymnasium environment (es_ray.play.rollout)."""

    @classmethod
    def plays(cls, config: Config) -> str:
        return config.env.id

    @classmethod
    def check(cls, config: Config) -> None:
        check_env(config.env)
        if config.policy.name not in POLICIES.entries and config.policy.name != "auto":
            check_policy_plugin(config)

    @classmethod
    def player(cls, config: Config, table: np.ndarray | None, policy_state: dict | None):
        from es_ray.play.rollout import Evaluator

        return Evaluator(config, table, policy_state)

    @classmethod
    def parameters(cls, config: Config, reference_rng: np.random.Generator | None):
        from es_ray.play.rollout import build_policy

        probe = make_env(config.env)
        try:
            policy = build_policy(config, probe)
            state = policy.initial_state(probe, reference_rng) if reference_rng is not None else None
        finally:
            probe.close()
        return policy, state


class ObjectiveRun(RunKind):
    """Calls of a black-box objective, fitness(params, seed) (es_ray.play.objective)."""

    claimed_by = "objective.function"
    facts_on_driver = True
    has_policy = False

    @classmethod
    def plays(cls, config: Config) -> str:
        return config.objective.function

    @classmethod
    def check(cls, config: Config) -> None:
        from es_ray.play.objective import theta0_of

        try:
            theta0_of(config.objective)
        except ValueError as exc:
            raise ConfigError(
                "objective.theta0", str(exc).removeprefix("objective.theta0 "), "a .npy file of objective.dim numbers"
            ) from None

    @classmethod
    def player(cls, config: Config, table: np.ndarray | None, policy_state: dict | None):
        from es_ray.play.objective import ObjectiveEvaluator

        return ObjectiveEvaluator(config, table)

    @classmethod
    def parameters(cls, config: Config, reference_rng: np.random.Generator | None):
        from es_ray.play.objective import ObjectiveParams

        return ObjectiveParams(config.objective), {}


class LanguageModelRun(RunKind):
    """Greedy completions of a Hugging Face causal LM scored by a text task (es_ray.play.language)."""

    claimed_by = "llm.model"
    has_policy = False
    whole_lockstep_groups = True

    @classmethod
    def plays(cls, config: Config) -> str:
        return f"{config.llm.task} ({config.llm.model})"

    @classmethod
    def check(cls, config: Config) -> None:
        """transformers is installed, a local directory holds a saved model (a hub id is
        resolved by the workers, from their cache or the hub), the task's class takes
        `llm.task_kwargs`."""
        require("llm", "llm.model", repr(config.llm.model))
        model = config.llm.model
        looks_local = model.startswith((".", "/", "~")) or Path(model).exists()
        if looks_local and not (Path(model).expanduser() / "config.json").is_file():
            raise ConfigError("llm.model", f"{model!r} holds no config.json", "a directory written by save_pretrained")
        try:
            task = TASKS.get(config.llm.task)(**config.llm.task_kwargs)
        except (TypeError, ValueError) as exc:
            raise ConfigError(
                "llm.task_kwargs", f"{config.llm.task}: {exc}", "the keywords of the task's class"
            ) from None
        try:
            check_reward(task, np.random.default_rng(config.seed))
        except ValueError as exc:
            raise ConfigError(
                "llm.task", f"{config.llm.task}: {exc}", "a task whose reward(problem, completion) returns a number"
            ) from None
        if looks_local:
            from transformers import AutoTokenizer

            from es_ray.policies.causal_lm import require_pad_token

            require_pad_token(AutoTokenizer.from_pretrained(Path(model).expanduser()), model)
        if config.workers.lockstep > 1 and looks_local:
            # the model's layers, without its weights (the meta device): each one must take a term
            import torch
            from transformers import AutoConfig, AutoModelForCausalLM

            from es_ray.policies.lowrank_lm import SUPPORTED, unsupported_layers

            with torch.device("meta"):
                skeleton = AutoModelForCausalLM.from_config(AutoConfig.from_pretrained(Path(model).expanduser()))
            bad = unsupported_layers(skeleton)
            if bad:
                raise ConfigError(
                    "workers.lockstep",
                    f"{config.workers.lockstep} with llm.model {model!r}, whose layer {bad[0]} cannot take a low-rank "
                    "candidate's term",
                    f"1, or a model whose parameters are all in {SUPPORTED} layers",
                )

    @classmethod
    def player(cls, config: Config, table: np.ndarray | None, policy_state: dict | None):
        from es_ray.play.language import LanguageModelEvaluator

        return LanguageModelEvaluator(config, table)

    @classmethod
    def parameters(cls, config: Config, reference_rng: np.random.Generator | None):
        from es_ray.policies.causal_lm import LanguageModelParams

        return LanguageModelParams(config.llm), {}


def kind_of(config: Config) -> type[RunKind]:
    """The run kind that claims `config`, or the default kind (es_ray.config.run_kind_name,
    which a config's validation has already run: a config claimed by two kinds is refused)."""
    return RUN_KINDS.get(run_kind_name(config))


def check_run_kind_class(obj) -> None:
    """What a run-kind plug-in must be (es_ray.registry's validator)."""
    if not (isinstance(obj, type) and issubclass(obj, RunKind)):
        raise TypeError(f"{obj!r} is not a subclass of es_ray.play.kinds.RunKind")
    for name in ("plays", "check", "player", "parameters"):
        if inspect.getattr_static(obj, name) is vars(RunKind)[name]:  # the protocol's, not its own
            raise TypeError(f"{obj.__name__} does not define {name}()")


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
