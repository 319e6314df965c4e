"""Part a, the plain limit: one process, one thread, Pong with the paper's preprocessing and the
Nature+VBN network at batch 1, no Ray; frames/s with the library path and with es_ray's fast paths."""

from __future__ import annotations

import time

import numpy as np

from es_ray.bench.common import (
    pong_config,
)


def plain_limit(steps: int, fast: bool) -> dict:
    """Agent steps of a random-initialised Nature net on Pong in this process, one thread."""
    import cv2
    import torch

    from es_ray.envs.make import make_env, make_fast_env
    from es_ray.play.rollout import build_policy
    from es_ray.policies.networks import collect_reference_batch

    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    config = pong_config([f"policy.fast={str(fast).lower()}", "env.max_episode_steps=100000"])
    env = make_fast_env(config.env, fast) if fast else make_env(config.env)
    policy = build_policy(config, env)
    rng = np.random.default_rng(0)
    policy.set_reference(collect_reference_batch(make_env(config.env), 128, 0.2, rng))
    policy.set_flat(policy.init_theta(rng))
    policy.refresh()
    obs, _ = env.reset(seed=0)
    for _ in range(20):  # warm-up
        obs, *_ = env.step(policy.act(obs))
    t0 = time.perf_counter()
    for _ in range(steps):
        obs, _, terminated, truncated, _ = env.step(policy.act(obs))
        if terminated or truncated:
            obs, _ = env.reset()
    elapsed = time.perf_counter() - t0
    return {"frames_per_s": steps * 4 / elapsed, "ms_per_step": elapsed / steps * 1e3, "steps": steps}
