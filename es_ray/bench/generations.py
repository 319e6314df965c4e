"""Part b: full ES generations on Pong on all cores; training frames/s per core and where the
workers' and the machine's time went."""

from __future__ import annotations

import statistics

from es_ray.bench.common import (
    cpu_shares,
    lockstep_split,
    pong_config,
    time_split,
)
from es_ray.runtime import cpu_usage


def es_generations(
    cores: int, lam: int, cap: int, generations: int, noise_size: int, run_dir: str, extra: tuple[str, ...] = ()
) -> tuple:
    """Full ES generations on Pong with one worker per core (`extra`: more config settings, such
    as lockstep); returns (result, driver handle)."""
    import ray

    from es_ray.runtime.driver import Driver

    config = pong_config(
        [
            f"optimizer.lam={lam}",
            f"optimizer.mu={max(1, lam // 16)}",
            f"workers.num={cores}",
            f"env.max_episode_steps={cap}",
            f"noise.size={noise_size}",
            "eval.episodes=0",
            f"stop.generations={generations + 10}",
            *extra,
        ]
    )
    driver = Driver.remote(config, run_dir)
    first = ray.get(driver.step.remote())  # warms up: imports, first ROM loads, page faults
    ray.get(driver.worker_timings.remote())
    training = set(ray.get(driver.worker_pids.remote()))
    before = cpu_usage.snapshot(training)
    rows = [ray.get(driver.step.remote()) for _ in range(generations - 1)] or [first]
    cpu = cpu_shares(before, training)
    fps = [r["gen_fps"] for r in rows]
    median = statistics.median(fps)
    timings = ray.get(driver.worker_timings.remote())  # since the warm-up generation
    return {
        "workers": cores,
        "lambda": lam,
        "episode_cap": cap,
        "generations": generations,
        "frames_per_s": median,
        "frames_per_s_per_core": median / cores,
        "per_generation_fps": [round(f) for f in fps],
        "worker_time": time_split(timings),
        **({"lockstep_split": lockstep_split(timings)} if any("lockstep" in t for t in timings) else {}),
        **cpu,
    }, driver
