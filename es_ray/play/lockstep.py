"""Lockstep play (`workers.lockstep: K`): one worker plays K episodes at once, one batched forward
per agent step for all K (es_ray.policies.lockstep_nets), each slot with its own environment. A slot whose
episode ends takes the chunk's next offspring; a slot with nothing left to play keeps its place
in the batch (its outputs are not used), so that the batch shapes never change. No Ray here.

Each offspring's episode is what it would be alone in its slot: its reset seed, its action-noise
draws, its recorder; its outputs do not depend on the slot or the companions (lockstep_nets).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from es_ray.optimizers.lowrank import LowRankNoise
from es_ray.play.protocol import EpisodeError, Offspring, Score


@dataclass
class Slot:
    """What one slot is playing: its offspring, the episode so far and its retries."""

    offspring: Offspring | None = None
    ret: float = 0.0
    steps: int = 0
    recorder: object = None
    noise_rng: np.random.Generator | None = None
    attempts: int = 0


@dataclass
class LockstepTimings:
    """Where a lockstep worker's time went besides its net's (`net.time`), in seconds."""

    emulator: float = 0.0  # env.step of every slot, and the observations into the batch
    entering: float = 0.0  # an offspring entering a slot: its reset and VBN statistics, included
    reset: float = 0.0  # env.reset(seed) when an offspring enters a slot
    agent_steps: int = 0  # batched forwards
    slot_steps: int = 0  # steps that an offspring took (≤ agent_steps × K)


class LockstepPlayer:
    """K environments and one policy whose network (`policy.lockstep`) plays K offspring of one
    generation's isotropic search at once, under low-rank noise."""

    def __init__(self, policy, noise: LowRankNoise, slots: int, make_env: Callable, env_frames: Callable):
        """`make_env()` builds one environment; `env_frames(env, steps)` counts an episode's frames."""
        self.policy, self.noise, self.slots = policy, noise, slots
        self.make_env, self.env_frames = make_env, env_frames
        self.envs = [make_env() for _ in range(slots)]
        self.net = policy.lockstep(slots, noise.layout)
        self.obs = None  # the batch of observations, allocated at the first one
        self.search = None  # the search state the net's shared weights were made from
        self.timings = LockstepTimings()

    def _observe(self, k: int, obs) -> None:
        """Slot k's observation into row k of the batch (the policy's input form)."""
        x = self.policy.lockstep_input(obs)
        if self.obs is None:
            self.obs = torch.zeros((self.slots, *x.shape), dtype=torch.float32)
            if self.obs.dim() == 4:  # frames: stored channels last, as the first convolution wants them
                self.obs = self.obs.contiguous(memory_format=torch.channels_last)
        self.obs[k].copy_(torch.from_numpy(x))  # uint8 frames become float here, in the copy

    def _enter(self, slot: Slot, k: int, offspring: Offspring, training: bool) -> None:
        """The offspring enters slot k: its perturbation into the net's slot (and the slot's VBN
        statistics), its own recorder and action-noise draws, its environment reset from its seed."""
        p = offspring.perturbation
        t_enter = time.perf_counter()
        z = self.noise.slice(p.index) if p.sign != 0 else None
        self.net.load(k, p.sign * self.search.sigma, z)
        statistic = self.policy.statistic if training else None
        slot.offspring, slot.ret, slot.steps = offspring, 0.0, 0
        slot.recorder = statistic.recorder(offspring.env_seed) if statistic is not None else None
        slot.noise_rng = self.policy.action_noise_rng(offspring.env_seed, training)
        t0 = time.perf_counter()
        obs, _ = self.envs[k].reset(seed=int(offspring.env_seed))
        self.timings.reset += time.perf_counter() - t0
        self._observe(k, obs)
        if slot.recorder is not None:
            slot.recorder.observe(obs)
        self.timings.entering += time.perf_counter() - t_enter

    def play(
        self, search, offspring: Sequence[Offspring], training: bool, behaviour_fn=None, retries: int = 3
    ) -> list[Score]:
        """Scores of `offspring` (in their order), played K at a time under `search`."""
        if search is not self.search:  # a new generation: θ_t into the shared weights, once
            self.net.set_theta(search.mean)
            self.search = search
        queue, scores = deque(offspring), {}
        slots = [Slot() for _ in range(self.slots)]
        for k, slot in enumerate(slots):
            if queue:
                self._enter(slot, k, queue.popleft(), training)
        while any(s.offspring is not None for s in slots):
            y = self.net.forward(self.obs).numpy()
            self.timings.agent_steps += 1
            t0, entering = time.perf_counter(), self.timings.entering
            for k, slot in enumerate(slots):
                if slot.offspring is None:
                    continue
                self.timings.slot_steps += 1
                try:
                    obs, reward, terminated, truncated, _ = self.envs[k].step(
                        self.policy.action_of(y[k], slot.noise_rng)
                    )
                except Exception as exc:  # an emulator may raise: this offspring again, on a fresh env
                    self._retry(slot, k, exc, retries, training)
                    continue
                slot.ret += float(reward)
                slot.steps += 1
                if terminated or truncated:
                    o = slot.offspring
                    frames = self.env_frames(self.envs[k], slot.steps)
                    characterised = behaviour_fn(self.envs[k], obs) if behaviour_fn else None
                    result = slot.recorder.result() if slot.recorder is not None else None
                    scores[o.id] = Score(o.id, slot.ret, slot.steps, frames, result, characterised)
                    slot.offspring, slot.attempts = None, 0
                    if queue:
                        self._enter(slot, k, queue.popleft(), training)
                    continue
                self._observe(k, obs)
                if slot.recorder is not None:
                    slot.recorder.observe(obs)
            # the slots' steps alone: offspring that entered meanwhile are timed as `entering`
            self.timings.emulator += time.perf_counter() - t0 - (self.timings.entering - entering)
        return [scores[o.id] for o in offspring]

    def take_timings(self) -> dict:
        """The split since the last call (emulator, entering with its reset, the net's shared /
        corrections / vbn / reference, agent and slot steps), then count afresh. The parts do not
        overlap, except that reset and reference (the slot's VBN statistics) are part of entering."""
        t = self.timings
        out = {"emulator": t.emulator, "entering": t.entering, "reset": t.reset, **self.net.time}
        out |= {"agent_steps": t.agent_steps, "slot_steps": t.slot_steps, "slots": self.slots}
        self.timings = LockstepTimings()
        self.net.time = dict.fromkeys(self.net.time, 0.0)
        return out

    def _retry(self, slot: Slot, k: int, exc: Exception, retries: int, training: bool) -> None:
        slot.attempts += 1
        if slot.attempts > retries:
            raise EpisodeError(
                f"episode (seed {slot.offspring.env_seed}) raised {type(exc).__name__}: {exc} on {retries + 1} attempts"
            )
        try:
            self.envs[k].close()
        except Exception:
            pass
        self.envs[k] = self.make_env()
        attempts = slot.attempts
        self._enter(slot, k, slot.offspring, training)
        slot.attempts = attempts
