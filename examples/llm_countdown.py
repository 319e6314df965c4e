"""ES fine-tuning of a language model, end to end on this machine: a tiny GPT-2 with random
weights and a character tokenizer made here (nothing downloaded), trained by Canonical ES on
the easiest Countdown (one number from 1 to 3, which is its own target), with noise from
counters and θ held by the node dispatchers. The mean training reward rises from 0.

    python examples/llm_countdown.py [--generations 30] [--out runs/llm-countdown]

For a real model: configs/llm/countdown_qwen.yaml (after Qiu et al. 2025), with llm.model a hub id
in each node's cache or a local save_pretrained directory.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import es_ray
from es_ray.policies.causal_lm import make_random_model


def overrides(model: Path, generations: int, workers: int = 2, theta: str = "node") -> dict:
    """The run: the easiest Countdown (one number from 1 to 3, its own target), 6 problems an
    episode, Canonical ES (λ = 16, μ = 4, σ = 0.1) with noise from counters."""
    return {
        "seed": 0,
        "llm.model": str(model),
        "llm.task_kwargs": {"count": 1, "low": 1, "high": 3, "template": "{numbers}->{target}:"},
        "llm.problems": 6,
        "llm.max_new_tokens": 3,
        "optimizer.name": "canonical",
        "optimizer.lam": 16,
        "optimizer.mu": 4,
        "optimizer.sigma": 0.1,
        "noise.source": "counter",
        "workers.num": workers,
        "workers.theta": theta,
        "eval.episodes": 1,
        "eval.num_cpus": 0,
        "stop.generations": generations,
        "stop.eval_return": None,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--generations", type=int, default=30)
    p.add_argument("--out", default="runs/llm-countdown")
    args = p.parse_args()
    model = make_random_model(Path(args.out).with_name(Path(args.out).name + "-model"), seed=0)
    run = es_ray.train(overrides=overrides(model, args.generations), out=args.out)
    rewards = [r["train_mean"] for r in run.metrics]
    print(f"mean training reward, first 5 generations {sum(rewards[:5]) / 5:.3f}, last 5 {sum(rewards[-5:]) / 5:.3f}")


if __name__ == "__main__":
    main()
