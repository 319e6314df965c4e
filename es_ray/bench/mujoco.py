"""Part g: continuous control, HalfCheetah-v5 with the linear policy on normalised observations;
the plain loop alone and side by side against PGPE generations on all cores and on one worker."""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from es_ray.bench.common import (
    cpu_shares,
    time_split,
)
from es_ray.runtime import cpu_usage


def _mujoco_config(sets: list[str]):
    from es_ray.config import load_config

    root = Path(__file__).resolve().parents[2]  # es_ray/bench/mujoco.py → the repository
    return load_config(root / "configs" / "mujoco" / "halfcheetah.yaml", ["checkpoint.every=null", *sets])


@dataclass(frozen=True)
class PlainPolicy:
    """What the plain loop plays: the linear policy at θ + σ·N(0, I) (a fresh draw per episode,
    as a run's offspring), with the given policy state (observation moments)."""

    theta: np.ndarray
    sigma: float
    state: dict


def mujoco_plain(steps: int, plays: PlainPolicy, start=None) -> dict:
    """Env steps/s of HalfCheetah with the linear policy in this process, playing `plays`:
    reset, then act and step until `steps` steps are done; the clock starts after `start.wait()`
    when a barrier is given."""
    from es_ray.envs.make import make_env
    from es_ray.play.rollout import build_policy

    config = _mujoco_config([])
    env = make_env(config.env)
    policy = build_policy(config, env)
    policy.set_state(plays.state)
    if start is not None:
        start.wait()
    done, t0, episode = 0, time.perf_counter(), 0
    while done < steps:
        draw = np.random.default_rng(episode).standard_normal(plays.theta.size)
        policy.set_flat((plays.theta + plays.sigma * draw).astype(np.float32))
        obs, _ = env.reset(seed=episode)
        episode += 1
        while done < steps:
            obs, _, terminated, truncated, _ = env.step(policy.act(obs))
            done += 1
            if terminated or truncated:
                break
    return {"steps": steps, "steps_per_s": steps / (time.perf_counter() - t0)}


def _plain_in_process(steps: int, plays: PlainPolicy, start, results) -> None:
    results.put(mujoco_plain(steps, plays, start)["steps_per_s"])


def mujoco_plain_side_by_side(processes: int, steps: int, plays: PlainPolicy) -> list[float]:
    """`mujoco_plain` in `processes` processes at once, started together: the steps/s of a plain
    loop when every core is busy, as every core is in a training run."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")  # no fork of a process that holds Ray's threads
    start, results = ctx.Barrier(processes), ctx.Queue()
    procs = [ctx.Process(target=_plain_in_process, args=(steps, plays, start, results)) for _ in range(processes)]
    for proc in procs:
        proc.start()
    rates = [results.get(timeout=600) for _ in procs]
    for proc in procs:
        proc.join()
    return sorted(rates)


def mujoco_generations(cores: int, lam: int, generations: int, run_dir: str) -> dict:
    """PGPE generations on HalfCheetah with one worker per core: env steps/s per core, and what
    the run plays at its end (θ_t, its mean σ and the policy state) for the plain loop."""
    import ray

    from es_ray.runtime.driver import Driver

    config = _mujoco_config(
        [f"optimizer.lam={lam}", f"workers.num={cores}", "eval.episodes=0", f"stop.generations={generations + 10}"]
    )
    driver = Driver.remote(config, run_dir)
    ray.get(driver.step.remote())  # warm-up
    ray.get(driver.worker_timings.remote())
    training = set(ray.get(driver.worker_pids.remote()))
    before = cpu_usage.snapshot(training)
    rows = [ray.get(driver.step.remote()) for _ in range(generations)]
    cpu = cpu_shares(before, training)
    split = time_split(ray.get(driver.worker_timings.remote()))
    plays = PlainPolicy(ray.get(driver.theta.remote()), rows[-1]["sigma"], ray.get(driver.policy_state_arrays.remote()))
    ray.get(driver.shutdown.remote())
    ray.kill(driver)
    fps = statistics.median(r["gen_fps"] for r in rows)
    out = {"workers": cores, "lambda": lam, "steps_per_s": fps, "steps_per_s_per_core": fps / cores, **split, **cpu}
    return out, plays


def mujoco_speed(cores: int, quick: bool, run_dir: str) -> dict:
    """g: rounds in turns, so that drift hits all alike, of the training run on every core and
    on one worker (the driver and Ray then have a core of their own), each followed by a lone
    plain loop and plain loops on every core at once. The plain loops play what the runs play
    (offspring of the run's θ_t at its σ, with its observation moments; a warm-up run gives
    them before the first round): how fast MuJoCo steps depends on what the policy does. Each
    round's ratios are to the mean of the baselines just before and just after it; the medians
    over rounds are the result."""
    plain_steps = 3_000 if quick else 30_000
    lam, gens, rounds = (2 * cores, 1, 1) if quick else (20 * cores, 4, 3)
    _, plays = mujoco_generations(cores, lam, gens, f"{run_dir}/warm_up")  # the θ_t every run on all cores ends at

    def baselines() -> tuple[float, float]:
        return mujoco_plain(plain_steps, plays)["steps_per_s"], statistics.mean(
            mujoco_plain_side_by_side(cores, plain_steps, plays)
        )

    alone, beside = baselines()
    lone, side, runs, one = [alone], [beside], [], []
    for r in range(rounds):
        runs.append(mujoco_generations(cores, lam, gens, f"{run_dir}/{r}")[0])
        one.append(mujoco_generations(1, lam // cores, gens, f"{run_dir}/{r}_one")[0])
        alone, beside = baselines()
        lone.append(alone)
        side.append(beside)

    def around(baseline: list[float], r: int) -> float:  # the baselines either side of round r
        return (baseline[r] + baseline[r + 1]) / 2

    per_core = [x["steps_per_s_per_core"] for x in runs]
    one_rate = [x["steps_per_s"] for x in one]
    cpu = [x["machine_cpu"] for x in runs if "machine_cpu" in x]
    return {
        **runs[-1],
        **({"machine_cpu_median": {k: statistics.median(c[k] for c in cpu) for k in cpu[0]}} if cpu else {}),
        "rounds": rounds,
        "plain_plays_sigma": plays.sigma,
        "steps_per_s_per_core_by_round": per_core,
        "plain_steps_per_s": lone,
        "plain_side_by_side_steps_per_s": side,
        "ratio_to_plain": statistics.median(per_core[r] / around(lone, r) for r in range(rounds)),
        "ratio_to_plain_side_by_side": statistics.median(per_core[r] / around(side, r) for r in range(rounds)),
        "one_worker": {
            **one[-1],
            "steps_per_s_by_round": one_rate,
            "ratio_to_plain": statistics.median(one_rate[r] / around(lone, r) for r in range(rounds)),
        },
    }
