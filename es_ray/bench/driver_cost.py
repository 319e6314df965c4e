"""Part c, the driver: one update (tell) at d ≈ 1.7M, λ = 798 for every strategy with the bytes
of the search state it puts, and the dispatch-and-collect cost per offspring (null env)."""

from __future__ import annotations

import statistics
import time

import numpy as np

from es_ray.bench.common import (
    PAPER_LAMBDA,
    PAPER_MU,
)


def optimizer_updates(noise_size: int, repeats: int) -> dict:
    """One `tell` of every registered strategy at the paper's d and λ, and the bytes of the search
    state the driver puts once per generation (pickled as Ray does, protocol 5)."""
    import pickle

    from es_ray.optimizers import ARS, PGPE, SNES, CanonicalES, DeepGA, OpenAIES, SepCMAES
    from es_ray.optimizers.lowrank import LowRankLayout, LowRankNoise
    from es_ray.optimizers.noise import NoiseTable, make_table
    from es_ray.optimizers.novelty import NSRES

    dim = 1_687_212  # the Nature network with 6 actions
    table = make_table(noise_size, 0)
    noise = NoiseTable(table, dim)
    shapes = [(32, 4, 8, 8), (32,), (64, 32, 4, 4), (64,), (64, 64, 3, 3), (64,), (512, 3136), (512,)]
    lowrank = LowRankNoise(table, LowRankLayout([*shapes, (6, 512), (6,), (6,)], rank=1))
    rng = np.random.default_rng(0)
    theta0 = np.zeros(dim, np.float32)
    out: dict = {"dim": dim, "lambda": PAPER_LAMBDA, "mu": PAPER_MU, "noise_size": noise_size, "strategies": []}
    strategies = (
        ("canonical", CanonicalES(theta0, noise, PAPER_LAMBDA, PAPER_MU, 0.01)),
        ("openai", OpenAIES(theta0, noise, PAPER_LAMBDA, 0.02, lr=0.01)),
        ("sep_cma_es", SepCMAES(theta0, noise, PAPER_LAMBDA, 0.01)),
        ("snes", SNES(theta0, noise, PAPER_LAMBDA, 0.01)),
        ("pgpe", PGPE(theta0, noise, PAPER_LAMBDA, radius_init=0.01 * np.sqrt(dim))),
        ("ga", DeepGA(theta0, noise, PAPER_LAMBDA, truncation=20, sigma=0.002)),  # the paper's T = 20
        ("nsr_es", NSRES(theta0, noise, PAPER_LAMBDA, sigma=0.02)),  # M = 5, k = 10, 128-byte behaviours
        ("ars", ARS(theta0, noise, PAPER_LAMBDA, sigma=0.02)),  # b = N = 399 directions
        ("canonical_lowrank", CanonicalES(theta0, lowrank, PAPER_LAMBDA, PAPER_MU, 0.01)),  # r = 1, from factors
        ("openai_lowrank", OpenAIES(theta0, lowrank, PAPER_LAMBDA, 0.02, lr=0.01)),
    )
    for name, opt in strategies:
        if name == "nsr_es":
            opt.archive += list(rng.integers(0, 256, (1000 - opt.meta_population, 128)).astype(np.float32))
        times = []
        for _ in range(repeats + (name == "ga")):  # the GA's first tell goes from 1 parent to T
            if name == "nsr_es":  # the parents' behaviour episodes, as the driver plays them first
                pending = opt.behaviour_candidates()
                behaviours = list(rng.integers(0, 256, (len(pending), 128)).astype(np.float32))
                opt.tell_behaviours(pending, [0.0] * len(pending), behaviours)
            offspring = opt.ask(rng)
            scores = rng.standard_normal(PAPER_LAMBDA)
            told = {}
            if name == "ga":  # the validation returns of its elite candidates
                told["validation"] = rng.standard_normal(len(opt.validation_candidates(offspring, scores)))
            if name == "nsr_es":  # RAM-sized behaviours, against an archive of 1,000
                told["behaviours"] = list(rng.integers(0, 256, (PAPER_LAMBDA, 128)).astype(np.float32))
            t0 = time.perf_counter()
            opt.tell(offspring, scores, **told)
            times.append(time.perf_counter() - t0)
        times = times[1:] if name == "ga" else times
        out["strategies"].append(name)
        out[f"{name}_update_s"] = statistics.median(times)
        out[f"{name}_search_state_bytes"] = len(pickle.dumps(opt.search_state(), protocol=5))
    return out


def dispatch_cost(cores: int, lam: int, run_dir: str) -> dict:
    import ray

    from es_ray.config import load_config
    from es_ray.runtime.driver import Driver

    config = load_config(
        None,
        [
            "env.id=es_ray/Null-v0",
            f"optimizer.lam={lam}",
            "optimizer.mu=10",
            f"workers.num={cores}",
            "noise.size=100000",
            "eval.episodes=0",
            "stop.eval_return=null",
            "policy.hidden=[4]",
            "checkpoint.every=null",
        ],
    )
    driver = Driver.remote(config, run_dir)
    ray.get(driver.step.remote())  # warm-up
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        ray.get(driver.step.remote())
        times.append(time.perf_counter() - t0)
    ray.get(driver.shutdown.remote())
    ray.kill(driver)
    per = statistics.median(times) / lam
    return {"lambda": lam, "workers": cores, "generation_s": statistics.median(times), "per_offspring_us": per * 1e6}
