"""Playing episodes: one environment, one policy network, the noise table. No Ray here, and no
torch unless the policy or lockstep play needs it (a numpy MLP's worker never imports it)."""

from __future__ import annotations

import dataclasses
import sys
import time

import cv2
import numpy as np

from es_ray.config import Config
from es_ray.envs.make import episode_frames, make_env, make_fast_env
from es_ray.optimizers.lowrank import LowRankNoise, noise_of_config, noise_of_run
from es_ray.optimizers.noise import Perturbation
from es_ray.optimizers.search import IsotropicSearch
from es_ray.play.protocol import EpisodeError, Offspring, Score
from es_ray.play.timings import Timings
from es_ray.policies.base import Policy
from es_ray.policies.make import make_policy
from es_ray.registry import BEHAVIOURS


def run_episode(
    env, policy: Policy, seed: int, timings: Timings | None = None, recorder=None, training: bool = False
) -> tuple[float, int]:
    """Episode from `env.reset(seed=seed)` until termination or the env's step cap, greedy
    unless a training episode of a policy with exploration noise; `recorder` (an
    es_ray.policies.state.Recorder) sees every observation the policy acts on. The last
    observation is kept in `policy.last_obs` (for a behaviour characterisation)."""
    act = policy.episode_act(seed, training)
    t0 = time.perf_counter()
    obs, _ = env.reset(seed=int(seed))
    t1 = time.perf_counter()
    total, steps = 0.0, 0
    while True:
        if recorder is not None:
            recorder.observe(obs)
        obs, reward, terminated, truncated, _ = env.step(act(obs))
        total += float(reward)
        steps += 1
        if terminated or truncated:
            if timings is not None:
                timings.add_episode(t1 - t0, time.perf_counter() - t1, steps)
            policy.last_obs = obs
            return total, steps


def one_torch_thread() -> None:
    """One core per worker (Ray gives each worker one CPU) for torch, where it is loaded."""
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)


def build_policy(config: Config, env) -> Policy:
    return make_policy(config.policy, env.observation_space, env.action_space)


class Evaluator:
    """What a worker holds for its whole life: env, policy, noise table, and the policy state
    (es_ray.policies.state) that the driver last handed it."""

    def __init__(
        self,
        config: Config,
        table: np.ndarray | None,
        policy_state: dict[str, np.ndarray] | None = None,
        render_mode: str | None = None,
    ):
        """`table` may be None for an evaluator that only plays θ itself (sign 0); a policy that
        declares state cannot play before it has some (here or from `set_state`)."""
        cv2.setNumThreads(1)  # opencv's resize pool would oversubscribe the cores too
        self.config, self.render_mode = config, render_mode
        self.env = self._make_env()
        self.policy = build_policy(config, self.env)
        one_torch_thread()
        if policy_state is not None:
            self.set_state(policy_state)
        self.noise = noise_of_config(config, self.policy.param_shapes(), table)  # counters need no table
        self.timings = Timings()
        self.lockstep = None  # an es_ray.play.lockstep.LockstepPlayer, made on the first lockstep chunk

    def use_noise_table(self, table: np.ndarray) -> None:
        """Read offspring from `table` (given later by a worker that starts before it exists)."""
        self.noise = noise_of_run(table, self.policy.param_shapes(), self.config.optimizer)

    def close(self) -> None:
        """Close its environments (a worker kept for another run builds new ones: es_ray.runtime.kept)."""
        self.env.close()
        for env in self.lockstep.envs if self.lockstep is not None else ():
            env.close()

    def _make_env(self):
        if self.render_mode is not None:  # videos render through the plain wrapper stack
            return make_env(self.config.env, render_mode=self.render_mode)
        return make_fast_env(self.config.env, self.config.policy.fast)

    def set_state(self, policy_state: dict[str, np.ndarray]) -> None:
        self.policy.set_state(policy_state)

    def numerics(self):
        """This process's numeric fingerprint (es_ray.play.numerics): numpy's kernels, a fresh
        policy of the run's on fixed inputs and, with `workers.lockstep`, its K-slot network."""
        from es_ray.play.numerics import fingerprint

        k = self.config.workers.lockstep  # K > 1 only with optimizer.noise: lowrank (es_ray.config)
        lockstep = (k, self.config.optimizer.lowrank_rank) if k > 1 else None
        return fingerprint(build_policy(self.config, self.env), self.env.observation_space, lockstep)

    def score(self, theta: np.ndarray, sigma: float, offspring: Offspring) -> Score:
        """`play` with the isotropic search of Canonical and OpenAI ES: θ + sign·σ·ε."""
        return self.play(IsotropicSearch(theta, sigma), offspring)

    def play(self, search, offspring: Offspring, training: bool = True, behaviour: str | None = None) -> Score:
        """One episode of the offspring's candidate, made by the generation's search state; a
        training episode also returns what the policy's statistic recorded, and with `behaviour`
        (an es_ray.registry.BEHAVIOURS name) the episode's behaviour characterisation."""
        t0 = time.perf_counter()
        if self.noise is None and offspring.perturbation.sign != 0:
            raise ValueError("this evaluator has no noise table: it plays θ itself only")
        if not self.policy.has_state():
            raise ValueError(f"this policy needs its policy state {list(self.policy.state_names)} before it plays")
        search.write(self.noise, offspring.perturbation, out=self.policy.flat_numpy)
        t1 = time.perf_counter()
        self.policy.refresh()
        self.timings.perturb += t1 - t0
        self.timings.refresh += time.perf_counter() - t1
        retries = self.config.workers.episode_retries
        for _attempt in range(retries + 1):
            try:
                statistic = self.policy.statistic if training else None
                recorder = statistic.recorder(offspring.env_seed) if statistic is not None else None
                ret, steps = run_episode(self.env, self.policy, offspring.env_seed, self.timings, recorder, training)
                if training:
                    ret -= self.config.env.reward_shift * steps  # ARS's shift (0 unless the config sets one)
                frames = episode_frames(self.config.env, self.env, steps)
                characterised = BEHAVIOURS.get(behaviour)(self.env, self.policy.last_obs) if behaviour else None
                return Score(offspring.id, ret, steps, frames, recorder.result() if recorder else None, characterised)
            except Exception as exc:  # an emulator or user env may raise anything
                error = exc
                try:  # a fresh environment for the retry: the old one may be in a broken state
                    self.env.close()
                except Exception:
                    pass
                self.env = self._make_env()
        raise EpisodeError(
            f"env {self.config.env.id}: episode (seed {offspring.env_seed}) raised "
            f"{type(error).__name__}: {error} on {retries + 1} attempts"
        )

    def play_chunk(self, search, offspring, training: bool = True, behaviour: str | None = None) -> list[Score]:
        """Scores of a chunk of offspring in their order: K at a time in lockstep where the run
        asks for it (`workers.lockstep`, training episodes of an isotropic low-rank search),
        otherwise one after the other."""
        k = self.config.workers.lockstep
        lowrank = isinstance(self.noise, LowRankNoise) and isinstance(search, IsotropicSearch)
        if not (k > 1 and training and lowrank):
            return [self.play(search, o, training, behaviour) for o in offspring]
        if not self.policy.has_state():
            raise ValueError(f"this policy needs its policy state {list(self.policy.state_names)} before it plays")
        if self.lockstep is None:
            from es_ray.play.lockstep import LockstepPlayer  # torch: only where lockstep plays

            frames = lambda env, steps: episode_frames(self.config.env, env, steps)  # noqa: E731
            self.lockstep = LockstepPlayer(self.policy, self.noise, k, self._make_env, frames)
            one_torch_thread()
        player, t0 = self.lockstep, time.perf_counter()
        reset, refresh = player.timings.reset, player.net.time["reference"]
        characterise = BEHAVIOURS.get(behaviour) if behaviour else None
        scores = player.play(search, offspring, training, characterise, self.config.workers.episode_retries)
        shift = self.config.env.reward_shift
        if training and shift:
            scores = [dataclasses.replace(s, ret=s.ret - shift * s.steps) for s in scores]
        reset, refresh = player.timings.reset - reset, player.net.time["reference"] - refresh
        self.timings.reset += reset
        self.timings.refresh += refresh  # each offspring's VBN statistics, when it enters a slot
        self.timings.play += time.perf_counter() - t0 - reset - refresh
        self.timings.episodes += len(scores)
        self.timings.steps += sum(s.steps for s in scores)
        return scores

    def score_theta(self, theta: np.ndarray, seed: int) -> Score:
        """An evaluation episode of θ itself (no statistic recorded)."""
        return self.play(IsotropicSearch(theta, 0.0), Offspring(0, Perturbation(0, 0), seed), training=False)
