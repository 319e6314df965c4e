"""Part e: the Atari step alone (no network), Pong, random actions, resets not counted; ms per
agent step of both pipelines, library wrappers and fast step, in turns."""

from __future__ import annotations

import statistics
import time

import numpy as np


def atari_steps(steps: int, rounds: int) -> dict:
    """ms per agent step of each Atari pipeline and path, in turns so drift hits all alike."""
    import cv2

    from es_ray.config import EnvConfig
    from es_ray.envs.make import make_env, make_fast_env

    cv2.setNumThreads(1)
    times: dict = {}
    for _ in range(rounds):
        for pre in ("paper", "gymnasium"):
            for fast in (False, True):
                cfg = EnvConfig(id="ALE/Pong-v5", max_episode_steps=100_000, preprocessing=pre)
                env = make_fast_env(cfg) if fast else make_env(cfg)
                env.reset(seed=0)
                actions = np.random.default_rng(0).integers(env.action_space.n, size=steps)
                played = 0.0
                for a in actions:
                    t0 = time.perf_counter()
                    _, _, terminated, truncated, _ = env.step(int(a))
                    played += time.perf_counter() - t0
                    if terminated or truncated:
                        env.reset(seed=0)
                times.setdefault(f"{pre}_{'fast' if fast else 'library'}", []).append(1e3 * played / steps)
                env.close()
    return {k: {"ms_per_step": statistics.median(v), "rounds": [round(x, 4) for x in v]} for k, v in times.items()}
