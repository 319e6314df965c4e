"""Playing a black-box objective instead of episodes (the config's `objective:` section).

A candidate is scored by one call `fitness(params, seed, **kwargs)` (es_ray.objectives); it
counts as one episode of one step and one frame, so budgets, metrics rows and the benchmark's
accounting read as for an environment. The rest is shared with episodes: the same workers and
noise table, the search state put once per generation, the same seeds for the same candidate
on any worker. A call that raises or returns something that is not a finite number is a
failed candidate: its Score carries the error and a NaN, which every strategy ranks worst
(es_ray.optimizers.base.sanitize); the driver counts and reports them (es_ray.runtime.training).
"""

from __future__ import annotations

import math
import time

import numpy as np

from es_ray.config import Config, ObjectiveConfig
from es_ray.optimizers.lowrank import noise_of_config, noise_of_run
from es_ray.play.protocol import Offspring, Score
from es_ray.play.timings import Timings
from es_ray.registry import OBJECTIVES


def theta0_of(cfg: ObjectiveConfig) -> np.ndarray:
    """Where the search starts: `theta0` for every coordinate, or the vector in its .npy file."""
    if isinstance(cfg.theta0, str):
        try:
            theta = np.load(cfg.theta0, allow_pickle=False).astype(np.float32).ravel()
        except (OSError, ValueError) as exc:  # not a .npy file, or one holding objects
            raise ValueError(f"objective.theta0 {cfg.theta0!r} cannot be read as a .npy array: {exc}") from None
        if cfg.dim is not None and theta.size != cfg.dim:
            raise ValueError(f"objective.theta0 {cfg.theta0!r} holds {theta.size} numbers, objective.dim is {cfg.dim}")
        return theta
    return np.full(cfg.dim, cfg.theta0, dtype=np.float32)


def dim_of(cfg: ObjectiveConfig) -> int:
    """θ's length, without making θ₀: `dim`, or the size in the .npy file's header (a worker
    needs only the length, and a 30M-parameter θ₀ is 114 MiB that it would hold for nothing)."""
    if isinstance(cfg.theta0, str):
        return int(np.load(cfg.theta0, mmap_mode="r", allow_pickle=False).size)
    return int(cfg.dim)


class ObjectiveParams:
    """What the driver asks of a policy, for an objective: the parameter count and shape and
    θ₀; it declares no policy state."""

    statistic = None
    state_names: tuple[str, ...] = ()

    def __init__(self, cfg: ObjectiveConfig):
        self.theta0 = theta0_of(cfg)
        self.num_params = int(self.theta0.size)

    def param_shapes(self) -> list[tuple[int, ...]]:
        return [(self.num_params,)]

    def init_theta(self, rng: np.random.Generator) -> np.ndarray:
        return self.theta0.copy()

    def initial_state(self, env, rng: np.random.Generator) -> dict:
        return {}


class ObjectiveEvaluator:
    """A worker's player of candidates of an objective: `Evaluator`'s interface (es_ray.play.rollout)."""

    def __init__(self, config: Config, table: np.ndarray | None):
        self.config, self.cfg = config, config.objective
        self.function = OBJECTIVES.get(self.cfg.function)
        self.shapes = [(dim_of(self.cfg),)]
        # the one candidate buffer (np.empty: its pages are touched as the first candidate is written)
        self.buffer = np.empty(self.shapes[0][0], dtype=np.float32)
        self.view = self.buffer.view()
        self.view.flags.writeable = False  # the function sees the candidate, and cannot change the buffer
        self.noise = noise_of_config(config, self.shapes, table)  # counters need no table
        self.timings = Timings()
        self.lockstep = None

    def use_noise_table(self, table: np.ndarray) -> None:
        self.noise = noise_of_run(table, self.shapes, self.config.optimizer)

    def set_state(self, policy_state: dict) -> None:
        pass

    def numerics(self):
        """This process's numeric fingerprint: numpy's kernels (es_ray.play.numerics)."""
        from es_ray.play.numerics import fingerprint

        return fingerprint()

    def close(self) -> None:
        pass

    def play(self, search, offspring: Offspring, training: bool = True, behaviour: str | None = None) -> Score:
        if self.noise is None and offspring.perturbation.sign != 0:
            raise ValueError("this evaluator has no noise table: it plays θ itself only")
        t0 = time.perf_counter()
        search.write(self.noise, offspring.perturbation, out=self.buffer)
        t1 = time.perf_counter()
        value, error = self.call(offspring.env_seed)
        self.timings.perturb += t1 - t0
        self.timings.add_episode(0.0, time.perf_counter() - t1, 1)
        behaviour_vector = self.buffer.copy() if behaviour else None  # novelty search on an objective: the point
        return Score(offspring.id, value, 1, 1, None, behaviour_vector, error)

    def call(self, seed: int) -> tuple[float, str | None]:
        """The function's value for the candidate in the buffer, or (NaN, what went wrong)."""
        name = self.cfg.function
        try:
            value = self.function(self.view, int(seed), **self.cfg.kwargs)
        except Exception as exc:  # the user's function may raise anything: that candidate failed
            return math.nan, f"objective {name} raised {type(exc).__name__}: {exc}"
        try:
            value = float(value)
        except (TypeError, ValueError):
            return math.nan, f"objective {name} returned {type(value).__name__} ({value!r:.60}), not a number"
        if not math.isfinite(value):
            return math.nan, f"objective {name} returned {value}"
        return value, None

    def play_chunk(self, search, offspring, training: bool = True, behaviour: str | None = None) -> list[Score]:
        return [self.play(search, o, training, behaviour) for o in offspring]
