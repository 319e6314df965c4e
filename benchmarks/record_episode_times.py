"""Record the wall time of real training episodes, for the scale harness's sleeping candidates
(`python -m es_ray.bench.scale --recorded FILE`): offspring of a run's θ₀ (its first generation,
"early in training") played one after the other in this process, one thread, no Ray.

    python benchmarks/record_episode_times.py --config configs/paper/pong_canonical.yaml --episodes 40 \
        --out es_ray/bench/data/pong_early.json

Writes {"seconds": [...], "steps": [...], "config": ..., "machine": ..., "date": ...}.
"""

from __future__ import annotations

import argparse
import datetime
import json
import platform
import time
from pathlib import Path

import numpy as np

from es_ray.config import load_config
from es_ray.optimizers import make_optimizer
from es_ray.optimizers.noise import make_table
from es_ray.play.protocol import Offspring
from es_ray.play.rollout import Evaluator
from es_ray.seeding import INIT, NOISE_INDICES, REFERENCE, TRAIN_EPISODE, episode_seed, stream


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", required=True)
    p.add_argument("--episodes", type=int, default=40)
    p.add_argument("--noise-size", type=int, default=5_000_000, help="table size (smaller than a run's)")
    p.add_argument("--out", required=True)
    args = p.parse_args()
    config = load_config(args.config, [f"noise.size={args.noise_size}"])
    evaluator = Evaluator(config, make_table(args.noise_size, seed=0))
    policy = evaluator.policy
    if policy.state_names:
        evaluator.set_state(policy.initial_state(evaluator.env, stream(config.seed, REFERENCE)))
    strategy = make_optimizer(config.optimizer, policy.init_theta(stream(config.seed, INIT)), evaluator.noise)
    search = strategy.search_state()  # the run's first generation, as its strategy makes it
    rng = stream(config.seed, NOISE_INDICES)
    perturbations = []
    while len(perturbations) < args.episodes:
        perturbations += strategy.ask(rng)
    seconds, steps = [], []
    for k, perturbation in enumerate(perturbations[: args.episodes]):
        offspring = Offspring(k, perturbation, episode_seed(config.seed, TRAIN_EPISODE, 0, k))
        t0 = time.perf_counter()
        score = evaluator.play(search, offspring)
        seconds.append(round(time.perf_counter() - t0, 4))
        steps.append(score.steps)
        print(f"episode {k}: {score.steps} steps, {seconds[-1]:.2f} s", flush=True)
    record = {
        "seconds": seconds,
        "steps": steps,
        "config": args.config,
        "machine": platform.processor() or platform.machine(),
        "date": datetime.date.today().isoformat(),
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(record, indent=1) + "\n")
    print(f"wrote {args.out}: median {np.median(seconds):.2f} s, {len(seconds)} episodes")


if __name__ == "__main__":
    main()
