"""Shared by the strategy test modules: a small CartPole run that checkpoints every generation."""

from __future__ import annotations

from es_ray.config import load_config


def small_cartpole(strategy: list[str], workers: int, generations: int, *extra: str):
    """`strategy` (optimizer.name first, then its keys) on CartPole: λ small, 200-step episodes,
    an 8-unit MLP, one evaluation episode, a checkpoint every generation, all kept."""
    return load_config(
        None,
        [
            *strategy,
            f"workers.num={workers}",
            "workers.chunk_size=1",
            "noise.size=1000000",
            f"stop.generations={generations}",
            "stop.eval_return=null",
            "eval.episodes=1",
            "policy.hidden=[8]",
            "env.max_episode_steps=200",
            "checkpoint.every=1",
            "checkpoint.keep=null",
            *extra,
        ],
    )
