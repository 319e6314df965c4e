"""Part h: low-rank lockstep against the full-rank path and the plain loop, on Pong, in turns."""

from __future__ import annotations

import statistics

from es_ray.bench.generations import es_generations
from es_ray.bench.plain_limit import plain_limit


def lockstep_comparison(cores: int, quick: bool, run_dir: str) -> dict:
    """h: the plain loop, the full-rank path, low-rank lockstep, the plain loop again."""
    import ray

    slots = 2 if quick else 8
    lam, cap, gens = 2 * slots * cores, 100 if quick else 1000, 2 if quick else 6
    shared = ("eval.episodes=2", "eval.num_cpus=0", "eval.every=5")  # gens 0 and 5: one measured
    steps = 300 if quick else 3000
    plain = [plain_limit(steps, fast=False)["frames_per_s"]]
    runs = {}
    for name, extra in (
        ("full_rank", shared),
        ("lowrank_lockstep", (*shared, "optimizer.noise=lowrank", "optimizer.rank=1", f"workers.lockstep={slots}")),
    ):
        result, driver = es_generations(cores, lam, cap, gens, 25_000_000, f"{run_dir}/{name}", extra)
        ray.get(driver.shutdown.remote())
        ray.kill(driver)
        runs[name] = result
    plain.append(plain_limit(steps, fast=False)["frames_per_s"])
    full, low = runs["full_rank"]["frames_per_s_per_core"], runs["lowrank_lockstep"]["frames_per_s_per_core"]
    return {
        "slots": slots,
        "lambda": lam,
        "plain_library_path_frames_per_s": plain,
        **runs,
        "lowrank_over_full_rank": low / full,
        "full_rank_over_plain": full / statistics.mean(plain),
    }
