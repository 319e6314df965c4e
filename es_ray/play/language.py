"""Playing a language model on a text task (the config's `llm:` section) instead of episodes
of an environment: a candidate is θ + σε written into the model's weights
(es_ray.policies.causal_lm), its episode `llm.problems` problems of `llm.task` drawn from its
episode seed (es_ray.envs.text_tasks), each completed greedily; the return is their mean
reward, the steps the problems, the frames the tokens generated. The rest is shared with
episodes: the same workers, noise (table or counters), seeds and search state.
"""

from __future__ import annotations

import time

import numpy as np

from es_ray.config import Config
from es_ray.optimizers.lowrank import noise_of_config, noise_of_run
from es_ray.play.protocol import Offspring, Score
from es_ray.play.timings import Timings
from es_ray.registry import TASKS


class LanguageModelEvaluator:
    """A worker's player of a language model's candidates: `Evaluator`'s interface
    (es_ray.play.rollout)."""

    def __init__(self, config: Config, table: np.ndarray | None):
        from es_ray.policies.causal_lm import CausalLM

        self.config, self.cfg = config, config.llm
        self.lm = CausalLM(self.cfg)
        self.task = TASKS.get(self.cfg.task)(**self.cfg.task_kwargs)
        self.noise = noise_of_config(config, self.lm.param_shapes, table)  # counters need no table
        self.timings = Timings()
        self.lockstep = None

    def use_noise_table(self, table: np.ndarray) -> None:
        self.noise = noise_of_run(table, self.lm.param_shapes, self.config.optimizer)

    def set_state(self, policy_state: dict) -> None:
        pass

    def numerics(self):
        """This process's numeric fingerprint: numpy's kernels (es_ray.play.numerics)."""
        from es_ray.play.numerics import fingerprint

        return fingerprint()

    def close(self) -> None:
        pass

    def completions(self, seed: int) -> list[tuple[object, str, int]]:
        """(problem, completion, tokens) for the episode of `seed`, with the candidate now in
        the model."""
        rng = np.random.default_rng(int(seed))
        problems = [self.task.problem(rng) for _ in range(self.cfg.problems)]
        return [(p, *self.lm.complete(p.prompt, self.cfg.max_new_tokens)) for p in problems]

    def play(self, search, offspring: Offspring, training: bool = True, behaviour: str | None = None) -> Score:
        if self.noise is None and offspring.perturbation.sign != 0:
            raise ValueError("this evaluator has no noise table: it plays θ itself only")
        t0 = time.perf_counter()
        search.write(self.noise, offspring.perturbation, out=self.lm.buffer)
        t1 = time.perf_counter()
        done = self.completions(offspring.env_seed)
        ret = float(np.mean([self.task.reward(p, text) for p, text, _ in done]))
        tokens = sum(n for _, _, n in done)
        self.timings.perturb += t1 - t0
        self.timings.add_episode(0.0, time.perf_counter() - t1, len(done))
        return Score(offspring.id, ret, len(done), tokens)

    def play_chunk(self, search, offspring, training: bool = True, behaviour: str | None = None) -> list[Score]:
        return [self.play(search, o, training, behaviour) for o in offspring]
