"""`python -m es_ray.evaluate`: the paper's evaluation protocol for a trained θ.

    python -m es_ray.evaluate RUN_DIR_OR_CHECKPOINT [--episodes 30] [--seed S] [--max-steps 25000]
                              [--out FILE.json] [--video DIR] [--video-episodes 1] [--address ADDR]

30 episodes with up to 30 random no-ops at reset and the full 25,000-step cap, played in
parallel by Ray workers. Writes a JSON with one return and one length per episode, their
mean and std, and the checkpoint used. `--video` also records episodes in colour as MP4.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from es_ray.cli import ArgParser, fail
from es_ray.config import Config, ConfigError
from es_ray.envs.make import episode_frames, frames_per_step, is_atari
from es_ray.optimizers.noise import Perturbation
from es_ray.play.protocol import Offspring
from es_ray.runs.checkpoint import MANIFEST
from es_ray.runs.policy_source import load_source
from es_ray.seeding import EVALUATE, episode_seed


def parse_args(argv):
    p = ArgParser(prog="python -m es_ray.evaluate", description="Evaluate a trained policy (paper protocol).")
    p.add_argument("source", help="run directory or checkpoints/gen_<N> directory")
    p.add_argument("--episodes", type=int, default=30)
    p.add_argument("--seed", type=int, default=0, help="seed of the evaluation episodes (no-op starts)")
    p.add_argument(
        "--max-steps",
        type=int,
        default=None,
        help="episode cap in agent steps (default: 25,000 on Atari as in the paper, else the run's cap)",
    )
    p.add_argument("--out", help="JSON file (default: <run dir>/evaluation[_gen_<N>][_random]_seed<S>.json)")
    p.add_argument("--video", metavar="DIR", help="record episodes as colour MP4 files in DIR")
    p.add_argument("--video-episodes", type=int, default=1, help="how many of the episodes to record")
    p.add_argument(
        "--random",
        action="store_true",
        help="play uniformly random actions instead of θ (the baseline of the paper's tables)",
    )
    p.add_argument("--workers", type=int, default=None, help="Ray workers (default: one per CPU)")
    p.add_argument("--address", help="Ray cluster to join (default: start Ray locally)")
    args = p.parse_args(argv)
    for name, low in (("episodes", 1), ("max_steps", 1), ("video_episodes", 0)):
        if getattr(args, name) is not None and getattr(args, name) < low:
            raise ConfigError(f"--{name.replace('_', '-')}", f"{getattr(args, name)}", f"an integer >= {low}")
    if args.workers is not None and args.workers < 1:
        raise ConfigError("--workers", f"{args.workers}", "an integer >= 1")
    return args


def eval_config(config: Config, max_steps: int | None) -> Config:
    if max_steps is None:
        max_steps = 25_000 if is_atari(config.env.id) else config.env.max_episode_steps
    return dataclasses.replace(config, env=dataclasses.replace(config.env, max_episode_steps=max_steps))


def evaluate_parallel(
    config: Config,
    theta: np.ndarray,
    policy_state: dict,
    episodes: int,
    seed: int,
    num_workers: int | None = None,
    joined: bool = True,
) -> list:
    """Scores of `episodes` episodes of θ, spread over Ray workers (Ray must be initialised).
    More workers than a Ray started here (`joined` False) has CPUs is a ConfigError."""
    import ray

    from es_ray.optimizers.search import IsotropicSearch
    from es_ray.runtime import resources
    from es_ray.runtime.pool import Members, WorkerPool

    n = num_workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
    members = Members.evaluation(min(n, episodes))
    fixes = f"--workers <= {max(int(resources.available_cpus()), 1)}, or no --workers (one per CPU)"
    members.check(joined, fixes, key="--workers")
    policy_state_ref = ray.put(policy_state) if policy_state else None
    say = lambda line: print(f"note: {line}", file=sys.stderr)  # a worker lost and handed out again
    pool = WorkerPool(config, [None], members, say)
    try:
        while pending := pool.start(resources.REPORT_S):
            print(members.pending_line(pending), file=sys.stderr)
        search_ref = ray.put(IsotropicSearch(theta, 0.0))  # θ itself: every offspring here has sign 0
        offspring = [Offspring(k, Perturbation(0, 0), episode_seed(seed, EVALUATE, 0, k)) for k in range(episodes)]
        # One episode per request, to whichever worker is free: episode lengths differ a lot.
        return pool.dispatch(0, search_ref, offspring, range(len(members.cpus)), 1, policy_state_ref, training=False)
    finally:
        pool.kill()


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


def summarise(result: dict) -> str:
    r = result["returns"]
    return (
        f"{result['env']}: {len(r)} episodes of {result['source']}\n"
        f"return {result['mean']:.2f} ± {result['std']:.2f} (min {min(r):g}, max {max(r):g}), "
        f"mean length {np.mean(result['lengths']):.0f} steps"
    )


def main(argv=None) -> int:
    try:
        args = parse_args(argv)
        source = load_source(args.source, warn=lambda m: print(m, file=sys.stderr))
    except ConfigError as exc:
        return fail(exc)
    import ray

    config = eval_config(source.config, args.max_steps)
    if args.random:
        if args.video:
            return fail(ConfigError("--video", "not available with --random", "--video for a trained θ"))
        scores = evaluate_random(config, args.episodes, args.seed)
        return finish(args, config, "random actions", scores)
    from es_ray.runtime import resources

    ray_connection = resources.connect_ray(args.address)
    try:
        scores = evaluate_parallel(
            config,
            source.theta,
            source.policy_state,
            args.episodes,
            args.seed,
            args.workers,
            joined=ray_connection.joined,
        )
    except ConfigError as exc:  # more --workers than this Ray has CPUs
        return fail(exc)
    finally:
        if ray_connection.connected:
            ray.shutdown()
    return finish(args, config, source.label, scores, source)


def finish(args, config: Config, label: str, scores: list, source=None) -> int:
    returns = [s.ret for s in scores]
    result = {
        "source": label,
        "env": config.env.id,
        "episodes": args.episodes,
        "seed": args.seed,
        "max_episode_steps": config.env.max_episode_steps,
        "noop_max": config.env.noop_max,
        "returns": returns,
        "lengths": [s.steps for s in scores],
        "mean": float(np.mean(returns)),
        "std": float(np.std(returns)),
        "videos": [],
    }
    if args.video:
        Path(args.video).mkdir(parents=True, exist_ok=True)
        for k in range(min(args.video_episodes, args.episodes)):
            path = Path(args.video) / f"episode_{k:02d}.mp4"
            ret, steps = record_video(config, source.theta, source.policy_state, args.seed, k, path)
            result["videos"].append({"episode": k, "path": str(path), "return": ret, "steps": steps})
    src = Path(args.source)
    if (src / MANIFEST).is_file():  # a checkpoint: write beside the run's files, not into the checkpoint
        folder, prefix = src.parent.parent, f"evaluation_{src.name}"
    else:
        folder, prefix = src, "evaluation"
    out = Path(args.out) if args.out else folder / f"{prefix}{'_random' if args.random else ''}_seed{args.seed}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(summarise(result))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
