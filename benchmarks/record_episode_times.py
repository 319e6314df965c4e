"""Record the wall time of real training episodes, for the scale harness's sleeping candidates
(`python -m es_ray.bench.scale --recorded FILE`): offspring of a run's θ₀ (its first generation,
"early in training") played one after the other in this process, one thread, no Ray.

    python benchmarks/record_episode_times.py --config configs/paper/pong_canonical.yaml --episodes 40 \
        --out es_ray/bench/data/pong_early.json

Writes {"seconds": [...], "steps": [...], "config": ..., "machine": ..., "date": ...}.

No policy here plays Pong late in training (the paper trained it on 400 CPUs for 10 hours), so
`--late-pong` stands in for one: a scripted player that follows the ball from the emulator's RAM
(its paddle aimed a few pixels off the ball, the offset drawn per episode from 3 … 8) plays the
games a competent or looping policy plays: long rallies, some to the 25,000-step cap. Its episode
lengths times the seconds per step of a recorded file (the Nature network's episodes of
`--per-step-from`, their median) are the episode times:

    python benchmarks/record_episode_times.py --late-pong --per-step-from es_ray/bench/data/pong_early.json \
        --episodes 30 --out es_ray/bench/data/pong_late_scripted.json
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

PONG_BALL_Y, PONG_PLAYER_Y = 54, 51  # RAM addresses (Anand et al. 2019, AtariARI)
PONG_UP, PONG_DOWN, PONG_NOOP = 2, 3, 0  # RIGHT moves the paddle up, LEFT down


def late_pong(episodes: int, per_step_from: str, out: str) -> None:
    """The scripted ball-following player's episodes (see the module's docstring)."""
    from es_ray.envs.make import make_env

    config_file = "configs/paper/pong_canonical.yaml"
    env = make_env(load_config(config_file).env)
    ale = env.unwrapped.ale
    early = json.loads(Path(per_step_from).read_text())
    per_step = float(np.median(np.array(early["seconds"]) / np.array(early["steps"])))
    steps, returns, offsets = [], [], []
    for k in range(episodes):
        offset = int(np.random.default_rng(k).integers(3, 9))
        env.reset(seed=k)
        done, n, total = False, 0, 0.0
        while not done:
            ram = ale.getRAM()
            ball, me = int(ram[PONG_BALL_Y]), int(ram[PONG_PLAYER_Y])
            target = ball + offset
            action = PONG_NOOP if ball == 0 or abs(me - target) <= 2 else (PONG_UP if me > target else PONG_DOWN)
            _, reward, terminated, truncated, _ = env.step(action)
            n, total, done = n + 1, total + float(reward), terminated or truncated
        steps.append(n), returns.append(total), offsets.append(offset)
        print(f"episode {k}: offset {offset}, {n} steps, return {total:+.0f}", flush=True)
    record = {
        "seconds": [round(n * per_step, 4) for n in steps],
        "steps": steps,
        "returns": returns,
        "offsets": offsets,
        "seconds_per_step": per_step,
        "per_step_from": per_step_from,
        "config": config_file,
        "player": "scripted: follows the ball from RAM, aimed `offset` pixels off (a stand-in for late training)",
        "machine": platform.processor() or platform.machine(),
        "date": datetime.date.today().isoformat(),
    }
    Path(out).write_text(json.dumps(record, indent=1) + "\n")
    print(f"wrote {out}: median {np.median(record['seconds']):.2f} s, {episodes} episodes")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config")
    p.add_argument("--late-pong", action="store_true", help="the scripted stand-in for Pong late in training")
    p.add_argument("--per-step-from", help="with --late-pong: a recorded file whose seconds per step to use")
    p.add_argument("--episodes", type=int, default=40)
    p.add_argument("--noise-size", type=int, default=5_000_000, help="table size (smaller than a run's)")
    p.add_argument("--out", required=True)
    args = p.parse_args()
    if args.late_pong:
        if not args.per_step_from:
            p.error("--late-pong needs --per-step-from (a recorded file of the Nature network's episodes)")
        late_pong(args.episodes, args.per_step_from, args.out)
        return
    if not args.config:
        p.error("--config is required (or --late-pong)")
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
