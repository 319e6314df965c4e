"""Playing a language model on a text task (the config's `llm:` section) instead of episodes
of an environment: a candidate's episode is `llm.problems` problems of `llm.task` drawn from its
episode seed (es_ray.envs.text_tasks), completed greedily in one batched `generate`; the return
is their mean reward, the steps the problems, the frames the tokens generated. The rest is shared
with episodes: the same workers, noise (table or counters), seeds and search state.

Two ways to play a candidate:

- **full rank** (any noise): θ + σε is written into the model's weights
  (es_ray.policies.causal_lm), then its problems are completed;
- **low-rank candidates in lockstep** (`optimizer.noise: lowrank`, `workers.lockstep: K`,
  training): the model's weights are θ_t itself, as the node's object store holds it (no copy
  of the worker's own), and K candidates' problems (K · P sequences) are completed in one
  `generate`, each layer adding each sequence's candidate term in its forward
  (es_ray.policies.lowrank_lm); nothing θ + σε is written.

A sequence's tokens depend on what it was batched with (padding, the kernels' shapes), so the
batches are fixed by offspring, never by dealing: a candidate's batch is its own problems (full
rank), or the K candidates of ids K·g … K·g + K − 1 (lockstep), which the dealer never splits
(es_ray.runtime.dealing: chunks and node batches are whole groups of K). So θ is the same on any
number of workers.
"""

from __future__ import annotations

import time
import warnings

import numpy as np

from es_ray.config import Config
from es_ray.envs.text_tasks import SafeReward
from es_ray.optimizers.lowrank import LowRankNoise, noise_of_config, noise_of_run
from es_ray.optimizers.search import IsotropicSearch
from es_ray.play.protocol import Offspring, Score, lockstep_group
from es_ray.play.timings import Timings
from es_ray.registry import TASKS


class LanguageModelEvaluator:
    """A worker's player of a language model's candidates: `Evaluator`'s interface
    (es_ray.play.rollout)."""

    def __init__(self, config: Config, table: np.ndarray | None):
        from es_ray.policies.causal_lm import CausalLM

        self.config, self.cfg = config, config.llm
        self.lm = CausalLM(self.cfg, weights=False)  # every candidate is written into its buffer, or holds θ_t
        self.task = TASKS.get(self.cfg.task)(**self.cfg.task_kwargs)
        self.reward = SafeReward(self.task, lambda line: warnings.warn(line, RuntimeWarning, stacklevel=2))
        self.noise = noise_of_config(config, self.lm.param_shapes, table)  # counters need no table
        self.timings = Timings()
        self.lockstep = None  # an environment's lockstep player (es_ray.play.lockstep): none here
        self.candidates = None  # es_ray.policies.lowrank_lm.LowRankCandidates, made on the first lockstep chunk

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

    def problems(self, seed: int) -> list:
        """The episode of `seed`: its `llm.problems` problems."""
        rng = np.random.default_rng(int(seed))
        return [self.task.problem(rng) for _ in range(self.cfg.problems)]

    def completions(self, seed: int) -> list[tuple[object, str, int]]:
        """(problem, completion, tokens) for the episode of `seed`, with the candidate now in
        the model."""
        problems = self.problems(seed)
        done = self.lm.complete([p.prompt for p in problems], self.cfg.max_new_tokens)
        return [(p, text, n) for p, (text, n) in zip(problems, done, strict=True)]

    def _score(self, offspring: Offspring, done) -> Score:
        ret = float(np.mean([self.reward(p, text) for p, text, _ in done]))
        return Score(offspring.id, ret, len(done), sum(n for _, _, n in done))

    def play(self, search, offspring: Offspring, training: bool = True, behaviour: str | None = None) -> Score:
        if self.noise is None and offspring.perturbation.sign != 0:
            raise ValueError("this evaluator has no noise table: it plays θ itself only")
        t0 = time.perf_counter()
        search.write(self.noise, offspring.perturbation, out=self.lm.buffer)
        t1 = time.perf_counter()
        done = self.completions(offspring.env_seed)
        self.timings.perturb += t1 - t0
        self.timings.add_episode(0.0, time.perf_counter() - t1, len(done))
        return self._score(offspring, done)

    def play_chunk(self, search, offspring, training: bool = True, behaviour: str | None = None) -> list[Score]:
        """Scores of a chunk in its order: K candidates a batch where the run asks for it
        (`workers.lockstep`, training, an isotropic low-rank search), else one at a time."""
        k = self.config.workers.lockstep
        lowrank = isinstance(self.noise, LowRankNoise) and isinstance(search, IsotropicSearch)
        if not (k > 1 and training and lowrank):
            return [self.play(search, o, training, behaviour) for o in offspring]
        # the weights are θ_t itself, as the node's object store holds it: no copy of its own,
        # and mapped for this chunk only (kept, it would pin θ_t beside θ_{t+1} in the store)
        self.lm.hold(search.mean)
        scores = {}
        try:
            for group in lockstep_groups(offspring, k):
                scores.update((s.id, s) for s in self._play_group(search, group))
        finally:
            self.lm.let_go()
        return [scores[o.id] for o in offspring]

    def _play_group(self, search: IsotropicSearch, group: list[Offspring]) -> list[Score]:
        """One batched `generate` of `group`'s problems, each sequence under its candidate (the
        model's weights: θ_t)."""
        t0 = time.perf_counter()
        if self.candidates is None:
            from es_ray.policies.lowrank_lm import LowRankCandidates

            self.candidates = LowRankCandidates(self.lm.model, self.noise.layout)
        slices = [self.noise.slice(o.perturbation.index) if o.perturbation.sign != 0 else None for o in group]
        self.candidates.load(slices, [o.perturbation.sign * search.sigma for o in group], self.cfg.problems)
        t1 = time.perf_counter()
        problems = [self.problems(o.env_seed) for o in group]
        with self.candidates.playing():
            done = self.lm.complete([p.prompt for ps in problems for p in ps], self.cfg.max_new_tokens)
        scores = []
        for i, (o, ps) in enumerate(zip(group, problems, strict=True)):
            mine = done[i * len(ps) : (i + 1) * len(ps)]
            scores.append(self._score(o, [(p, text, n) for p, (text, n) in zip(ps, mine, strict=True)]))
        self.timings.perturb += t1 - t0
        self.timings.play += time.perf_counter() - t1
        self.timings.episodes += len(group)
        self.timings.steps += sum(len(ps) for ps in problems)
        return scores


def lockstep_groups(offspring, k: int) -> list[list[Offspring]]:
    """`offspring` in groups of the same id // k, in order: the batches of lockstep play."""
    groups: dict[int, list[Offspring]] = {}
    for o in offspring:
        groups.setdefault(lockstep_group(o.id, k), []).append(o)
    return list(groups.values())
