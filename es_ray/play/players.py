"""What plays a run's candidates, as its run kind (es_ray.play.kinds) makes them: the player a
worker holds, the parameters and policy state a run starts from, the checks before Ray starts."""

from __future__ import annotations

import numpy as np

from es_ray.config import Config
from es_ray.play.kinds import kind_of
from es_ray.play.protocol import PolicyFacts
from es_ray.seeding import INIT, REFERENCE, stream


def make_evaluator(config: Config, table: np.ndarray | None, policy_state: dict | None = None):
    """A worker's player, made by the run's kind (es_ray.play.kinds): an `Evaluator` (env and
    policy), an `ObjectiveEvaluator` or a `LanguageModelEvaluator`."""
    return kind_of(config).player(config, table, policy_state)


def run_policy(config: Config, reference_rng: np.random.Generator | None):
    """The driver's policy (θ₀, parameter shapes, the statistic it declares) and, given
    `reference_rng`, the policy state a new run starts from (the VBN reference batch, say),
    made by playing a probe environment; an objective has neither environment nor state."""
    return kind_of(config).parameters(config, reference_rng)


def policy_facts(config: Config, fresh: bool) -> PolicyFacts:
    """θ₀ (from the run's INIT stream), the parameter shapes and statistic of the run's policy
    and, if `fresh` (a new run, not a resume), the policy state it starts from (REFERENCE
    stream): the same numbers in any process on any machine."""
    policy, state = run_policy(config, stream(config.seed, REFERENCE) if fresh else None)
    shapes = tuple(tuple(int(n) for n in shape) for shape in policy.param_shapes())
    return PolicyFacts(policy.init_theta(stream(config.seed, INIT)), shapes, policy.statistic, state)


def check_playable(config: Config) -> None:
    """Before Ray starts: the run's kind can play what the config names (the environment can be
    made, the objective's θ₀ read, the language model found). A ConfigError otherwise."""
    kind_of(config).check(config)
