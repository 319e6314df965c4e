"""Evaluation episodes that need no θ and no Ray: the paper's random-action baseline, and
episodes of θ recorded as colour video. Both start from the same seeds as the Ray-parallel
evaluation (es_ray.runtime.evaluation), so their episode k is that evaluation's episode k."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from es_ray.config import Config
from es_ray.envs.make import episode_frames, frames_per_step, is_atari
from es_ray.seeding import EVALUATE, episode_seed


def eval_config(config: Config, max_steps: int | None) -> Config:
    if max_steps is None:
        max_steps = 25_000 if is_atari(config.env.id) else config.env.max_episode_steps
    return dataclasses.replace(config, env=dataclasses.replace(config.env, max_episode_steps=max_steps))


def evaluate_random(config: Config, episodes: int, seed: int) -> list:
    """Uniformly random actions from the same episode starts as `evaluate_parallel`."""
    from es_ray.envs.make import make_env
    from es_ray.play.protocol import Score

    env, scores = make_env(config.env), []
    for k in range(episodes):
        s = episode_seed(seed, EVALUATE, 0, k)
        env.action_space.seed(s)
        env.reset(seed=s)
        total, steps, done = 0.0, 0, False
        while not done:
            _, reward, terminated, truncated, _ = env.step(env.action_space.sample())
            total, steps, done = total + float(reward), steps + 1, terminated or truncated
        scores.append(Score(k, total, steps, episode_frames(config.env, env, steps)))
    return scores


def record_video(
    config: Config, theta: np.ndarray, policy_state: dict, seed: int, index: int, path: Path
) -> tuple[float, int]:
    """Play episode `index` of the evaluation again with colour frames and write an MP4."""
    import cv2

    from es_ray.play.rollout import Evaluator

    ev = Evaluator(config, None, policy_state, render_mode="rgb_array")
    ev.policy.set_flat(theta)
    ev.policy.refresh()
    env = ev.env
    obs, _ = env.reset(seed=episode_seed(seed, EVALUATE, 0, index))
    frame = env.render()
    fps = 60 / frames_per_step(config.env) if is_atari(config.env.id) else 30
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (frame.shape[1], frame.shape[0]))
    if not writer.isOpened():
        raise RuntimeError(f"opencv cannot write {path}")
    total, steps = 0.0, 0
    try:
        while True:
            writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
            obs, reward, terminated, truncated, _ = env.step(ev.policy.act(obs))
            total, steps = total + float(reward), steps + 1
            frame = env.render()
            if terminated or truncated:
                writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
                return total, steps
    finally:
        writer.release()
