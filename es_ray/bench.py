"""`python -m es_ray.bench [--quick] [--json FILE]`: throughput, driver cost and memory.

    a. the plain limit: one process, one thread, Pong with the paper's preprocessing and the
       Nature+VBN network at batch 1, no Ray — frames/s with the library path (gymnasium
       wrappers, torch modules) and with es_ray's fast paths (the ones workers use);
    b. es_ray itself: full ES generations on Pong on all cores — training frames/s per core,
       and b / a;
    c. the driver: one update (tell) at d ≈ 1.7M, λ = 798 for every strategy with the bytes of
       the search state it puts per generation, and the
       dispatch-and-collect cost per offspring with a null environment at λ = 10,000;
    d. memory: the noise table (1 GB) and N workers — resident memory per worker process and
       for the node, with the table counted once (PSS / USS from /proc);
    f. sep-CMA-ES and SNES against pycma (CMA_diagonal=True) and EvoTorch's SNES: function
       evaluations to 1e-8 on 20-D sphere and ellipsoid (the README's reference table);
    e. the Atari step alone (no network), Pong, random actions, resets not counted: ms per
       agent step of both pipelines (env.preprocessing paper | gymnasium), library wrappers and
       fast step, measured in turns (each combination once per round, median of the rounds).

    g. continuous control: HalfCheetah-v5, the linear policy on normalised observations — env
       steps/s of a plain loop (one process, the same env and policy, no Ray), alone and one per
       core side by side, against steps/s per core of PGPE generations on all cores and on one
       worker, in turns (3 rounds); the median ratios to the loop alone and to the loops side
       by side.

    b, g and h also say where the machine's CPU time went over the measured generations
    (`es_ray.cpu_usage`: training and evaluation workers, driver, Ray's processes, the rest, idle, steal).

    h. low-rank lockstep (issue 14): Pong, on all cores, in turns with the plain loop: the
       full-rank path and low-rank lockstep (r = 1, K slots per worker), both with the
       evaluation worker sharing the cores and evaluating every 5th generation — training
       frames/s per core, their ratio, the ratio of the full-rank path to the plain loop, and
       where a lockstep step's time goes (emulator, shared forward, corrections, VBN).

`--quick` shrinks every part (it is CI's smoke test); its numbers are not the targets.
"""

from __future__ import annotations

import json
import logging
import os
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import cpu_usage
from .cli import ArgParser

PAPER_LAMBDA, PAPER_MU = 798, 50
PARTS = "feabdghc"  # in the order they run
PHASES = ("play", "reset", "refresh", "perturb")  # fields of rollout.Timings


def _pong_config(sets: list[str]):
    from .config import load_config

    base = [
        "env.id=ALE/Pong-v5",
        "policy.name=nature",
        "optimizer.sigma=0.01",
        "stop.eval_return=null",
        "policy.reference_prob=0.2",
        "checkpoint.every=null",
    ]
    return load_config(None, base + sets)


def plain_limit(steps: int, fast: bool) -> dict:
    """Agent steps of a random-initialised Nature net on Pong in this process, one thread."""
    import cv2
    import torch

    from .envs import make_env, make_fast_env
    from .policies import collect_reference_batch
    from .rollout import build_policy

    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    config = _pong_config([f"policy.fast={str(fast).lower()}", "env.max_episode_steps=100000"])
    env = make_fast_env(config.env, fast) if fast else make_env(config.env)
    policy = build_policy(config, env)
    rng = np.random.default_rng(0)
    policy.set_reference(collect_reference_batch(make_env(config.env), 128, 0.2, rng))
    policy.set_flat(policy.init_theta(rng))
    policy.refresh()
    obs, _ = env.reset(seed=0)
    for _ in range(20):  # warm-up
        obs, *_ = env.step(policy.act(obs))
    t0 = time.perf_counter()
    for _ in range(steps):
        obs, _, terminated, truncated, _ = env.step(policy.act(obs))
        if terminated or truncated:
            obs, _ = env.reset()
    elapsed = time.perf_counter() - t0
    return {"frames_per_s": steps * 4 / elapsed, "ms_per_step": elapsed / steps * 1e3, "steps": steps}


def atari_steps(steps: int, rounds: int) -> dict:
    """ms per agent step of each Atari pipeline and path, in turns so drift hits all alike."""
    import cv2

    from .config import EnvConfig
    from .envs import make_env, make_fast_env

    cv2.setNumThreads(1)
    times: dict = {}
    for _ in range(rounds):
        for pre in ("paper", "gymnasium"):
            for fast in (False, True):
                cfg = EnvConfig(id="ALE/Pong-v5", max_episode_steps=100_000, preprocessing=pre)
                env = make_fast_env(cfg) if fast else make_env(cfg)
                env.reset(seed=0)
                actions = np.random.default_rng(0).integers(env.action_space.n, size=steps)
                played = 0.0
                for a in actions:
                    t0 = time.perf_counter()
                    _, _, terminated, truncated, _ = env.step(int(a))
                    played += time.perf_counter() - t0
                    if terminated or truncated:
                        env.reset(seed=0)
                times.setdefault(f"{pre}_{'fast' if fast else 'library'}", []).append(1e3 * played / steps)
                env.close()
    return {k: {"ms_per_step": statistics.median(v), "rounds": [round(x, 4) for x in v]} for k, v in times.items()}


def strategy_references(seeds: int, dim: int = 20, budget: int = 30_000) -> dict:
    """Function evaluations until the best offspring is below 1e-8, on `dim`-D sphere and
    ellipsoid (condition 1e6): es_ray's sep-CMA-ES against pycma (CMA_diagonal=True) and
    es_ray's SNES against EvoTorch's, same start (1), σ_0 (0.5) and λ (4 + ⌊3 ln d⌋)."""
    import cma
    import torch
    from evotorch import Problem
    from evotorch.algorithms import SNES as EvoTorchSNES

    from .noise import NoiseTable, make_table
    from .optimizers import SNES, SepCMAES

    lam, weights = 4 + int(3 * np.log(dim)), 10 ** (6 * np.arange(dim) / (dim - 1))
    problems = {
        "sphere": lambda x: float(np.sum(np.asarray(x, np.float64) ** 2)),
        "ellipsoid": lambda x: float(np.sum(weights * np.asarray(x, np.float64) ** 2)),
    }
    noise = NoiseTable(make_table(2_000_000, 0), dim)

    def ours(make, f, seed):
        opt, rng, evals = make(), np.random.default_rng(seed), 0
        while evals < budget:
            offspring = opt.ask(rng)
            scores = [-f(opt.candidate(p)) for p in offspring]
            evals += lam
            opt.tell(offspring, scores)
            if -max(scores) < 1e-8:
                break
        return evals

    def pycma(f, seed):
        es = cma.CMAEvolutionStrategy(
            np.ones(dim),
            0.5,
            {
                "CMA_diagonal": True,
                "seed": seed + 1,
                "verbose": -9,
                "popsize": lam,
                "ftarget": 1e-8,
                "maxfevals": budget,
            },
        )
        while not es.stop():
            x = es.ask()
            es.tell(x, [f(v) for v in x])
        return es.result.evaluations

    def evotorch(f, seed):
        torch.manual_seed(seed)
        problem = Problem(
            "min",
            lambda x: torch.tensor(f(x.numpy())),
            solution_length=dim,
            initial_bounds=(-1, 1),
            dtype=torch.float64,
            vectorized=False,
        )
        searcher, evals = (
            EvoTorchSNES(problem, stdev_init=0.5, popsize=lam, center_init=torch.ones(dim, dtype=torch.float64)),
            0,
        )
        while evals < budget:
            searcher.step()
            evals += lam
            if float(searcher.status["pop_best_eval"]) < 1e-8:
                break
        return evals

    logging.getLogger("evotorch").setLevel(logging.WARNING)
    out = {}
    for name, f in problems.items():
        runs = {
            "sep_cma_es": [
                ours(lambda: SepCMAES(np.ones(dim, np.float32), noise, lam, 0.5), f, s) for s in range(seeds)
            ],
            "pycma_diagonal": [pycma(f, s) for s in range(seeds)],
            "snes": [ours(lambda: SNES(np.ones(dim, np.float32), noise, lam, 0.5), f, s) for s in range(seeds)],
            "evotorch_snes": [evotorch(f, s) for s in range(seeds)],
        }
        out[name] = {k: {"median": statistics.median(v), "runs": v} for k, v in runs.items()}
    return out


def es_generations(
    cores: int, lam: int, cap: int, generations: int, noise_size: int, run_dir: str, extra: tuple[str, ...] = ()
) -> tuple:
    """Full ES generations on Pong with one worker per core (`extra`: more config settings, such
    as lockstep); returns (result, driver handle)."""
    import ray

    from .driver import Driver

    config = _pong_config(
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
    cpu = _cpu_shares(before, training)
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
        "worker_time": _time_split(timings),
        **({"lockstep_split": _lockstep_split(timings)} if any("lockstep" in t for t in timings) else {}),
        **cpu,
    }, driver


def _cpu_shares(before, training_pids: set[int]) -> dict:
    """{"machine_cpu": shares} since `before` (a `cpu_usage.snapshot`), or {} off Linux."""
    after = cpu_usage.snapshot(training_pids)
    return {"machine_cpu": cpu_usage.shares(before, after)} if before and after else {}


def _cpu_line(shares: dict) -> str:
    return ", ".join(f"{k.replace('_', ' ')} {v:.1%}" for k, v in shares.items())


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


def _lockstep_split(timings: list[dict]) -> dict:
    """Where the lockstep workers' time went (summed over workers): ms per agent step (one
    batched forward of K slots) of each part of the forward, ms per slot-step of the emulator,
    ms per episode of an offspring entering its slot (its reset and VBN statistics among it),
    and each part's share of the wall; the disjoint parts are emulator, the forward's three,
    entering and the rest (Ray, waiting, the chunk's bookkeeping)."""
    parts = [t["lockstep"] for t in timings if "lockstep" in t]
    total = {k: sum(p[k] for p in parts) for k in parts[0]}
    wall = sum(t["wall"] for t in timings)
    episodes = max(sum(t["episodes"] for t in timings), 1)
    agent, slot_steps = max(total["agent_steps"], 1), max(total["slot_steps"], 1)
    slots = parts[0]["slots"]  # every worker of a run has the same K
    disjoint = ("emulator", "shared", "corrections", "vbn", "entering")
    share = {k: round(total[k] / wall, 3) for k in (*disjoint, "reset", "reference")}
    share["rest"] = round(1.0 - sum(total[k] for k in disjoint) / wall, 3)
    return {
        "ms_per_agent_step": {k: round(1e3 * total[k] / agent, 3) for k in ("shared", "corrections", "vbn")},
        "ms_per_slot_step_emulator": round(1e3 * total["emulator"] / slot_steps, 3),
        "ms_per_episode": {
            "entering": round(1e3 * total["entering"] / episodes, 1),
            "reset": round(1e3 * total["reset"] / episodes, 1),
            "vbn_statistics": round(1e3 * total["reference"] / episodes, 1),
        },
        "slot_occupancy": round(slot_steps / (agent * slots), 3),
        "share": share,
    }


def _time_split(timings: list[dict]) -> dict:
    """Where the workers' wall time went over the measured generations, summed over workers."""
    total = {k: sum(t[k] for t in timings) for k in timings[0] if k != "lockstep"}  # lockstep: _lockstep_split
    episodes = max(total["episodes"], 1)
    share = {k: round(total[k] / total["wall"], 4) for k in PHASES}
    share["waiting_or_ray"] = round(1.0 - total["busy"] / total["wall"], 4)
    return {
        "share": share,
        "episodes": total["episodes"],
        "ms_per_step_playing": 1e3 * total["play"] / max(total["steps"], 1),
        "ms_per_episode": {k: round(1e3 * total[k] / episodes, 1) for k in PHASES if k != "play"},
    }


def _mujoco_config(sets: list[str]):
    from .config import load_config

    root = Path(__file__).resolve().parents[1]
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
    from .envs import make_env
    from .rollout import build_policy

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

    from .driver import Driver

    config = _mujoco_config(
        [f"optimizer.lam={lam}", f"workers.num={cores}", "eval.episodes=0", f"stop.generations={generations + 10}"]
    )
    driver = Driver.remote(config, run_dir)
    ray.get(driver.step.remote())  # warm-up
    ray.get(driver.worker_timings.remote())
    training = set(ray.get(driver.worker_pids.remote()))
    before = cpu_usage.snapshot(training)
    rows = [ray.get(driver.step.remote()) for _ in range(generations)]
    cpu = _cpu_shares(before, training)
    split = _time_split(ray.get(driver.worker_timings.remote()))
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


def optimizer_updates(noise_size: int, repeats: int) -> dict:
    """One `tell` of every registered strategy at the paper's d and λ, and the bytes of the search
    state the driver puts once per generation (pickled as Ray does, protocol 5)."""
    import pickle

    from .lowrank import LowRankLayout, LowRankNoise
    from .noise import NoiseTable, make_table
    from .optimizers import PGPE, SNES, CanonicalES, DeepGA, OpenAIES, SepCMAES
    from .optimizers.novelty import NSRES

    dim = 1_687_212  # the Nature network with 6 actions
    table = make_table(noise_size, 0)
    noise = NoiseTable(table, dim)
    shapes = [(32, 4, 8, 8), (32,), (64, 32, 4, 4), (64,), (64, 64, 3, 3), (64,), (512, 3136), (512,)]
    lowrank = LowRankNoise(table, LowRankLayout([*shapes, (6, 512), (6,), (6,)], rank=1))
    rng = np.random.default_rng(0)
    theta0 = np.zeros(dim, np.float32)
    out = {"dim": dim, "lambda": PAPER_LAMBDA, "mu": PAPER_MU, "noise_size": noise_size}
    strategies = (
        ("canonical", CanonicalES(theta0, noise, PAPER_LAMBDA, PAPER_MU, 0.01)),
        ("openai", OpenAIES(theta0, noise, PAPER_LAMBDA, 0.02, lr=0.01)),
        ("sep_cma_es", SepCMAES(theta0, noise, PAPER_LAMBDA, 0.01)),
        ("snes", SNES(theta0, noise, PAPER_LAMBDA, 0.01)),
        ("pgpe", PGPE(theta0, noise, PAPER_LAMBDA, radius_init=0.01 * np.sqrt(dim))),
        ("ga", DeepGA(theta0, noise, PAPER_LAMBDA, truncation=20, sigma=0.002)),  # the paper's T = 20
        ("nsr_es", NSRES(theta0, noise, PAPER_LAMBDA, sigma=0.02)),  # M = 5, k = 10, 128-byte behaviours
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
        out[f"{name}_update_s"] = statistics.median(times)
        out[f"{name}_search_state_bytes"] = len(pickle.dumps(opt.search_state(), protocol=5))
    return out


def dispatch_cost(cores: int, lam: int, run_dir: str) -> dict:
    import ray

    from .config import load_config
    from .driver import Driver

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


def _mem(pid: int) -> dict:
    import psutil

    info = psutil.Process(pid).memory_full_info()
    return {"rss": info.rss, "pss": info.pss, "uss": info.uss}


def memory(driver, noise_bytes: int) -> dict:
    """Resident memory of the workers and of every Ray process of this node."""
    import psutil
    import ray
    from ray._private.internal_api import memory_summary

    workers = [_mem(pid) for pid in ray.get(driver.worker_pids.remote())]
    session = []
    for proc in psutil.process_iter(["cmdline"]):
        cmd = " ".join(proc.info["cmdline"] or [])
        if "ray::" in cmd or "raylet" in cmd or "gcs_server" in cmd or proc.pid == os.getpid():
            try:
                session.append(_mem(proc.pid))
            except (psutil.Error, OSError):
                pass
    summary = memory_summary(address=ray.get_runtime_context().gcs_address, stats_only=True)
    line = next((line for line in summary.splitlines() if "Plasma memory usage" in line), "")
    mib = 2**20
    return {
        "noise_table_mib": noise_bytes / mib,
        "workers": len(workers),
        "object_store": line.strip(),
        "worker_rss_mib": [round(w["rss"] / mib) for w in workers],
        "worker_uss_mib": [round(w["uss"] / mib) for w in workers],
        "node_pss_mib": round(sum(p["pss"] for p in session) / mib),
        "node_pss_if_each_worker_copied_the_table_mib": round(
            (sum(p["pss"] for p in session) + (len(workers) - 1) * noise_bytes) / mib
        ),
    }


def main(argv=None) -> int:
    p = ArgParser(prog="python -m es_ray.bench", description="Benchmark es_ray on this machine.")
    p.add_argument("--quick", action="store_true", help="small sizes: a smoke test, not the targets")
    p.add_argument("--json", help="also write the results to this JSON file")
    p.add_argument(
        "--parts",
        default=PARTS,
        help=f"which parts to run, as letters (default {PARTS}); b brings a and d with it, as it is compared with a",
    )
    args = p.parse_args(argv)
    unknown = sorted(set(args.parts) - set(PARTS))
    if unknown or not args.parts:
        p.error(
            f"--parts {args.parts!r}: unknown part(s) {', '.join(unknown) or 'none given'}; allowed: letters of {PARTS}"
        )
    parts = set(args.parts) | ({"a", "b", "d"} if set(args.parts) & {"b", "d"} else set())
    quick = args.quick
    cores = os.cpu_count() or 1
    results: dict = {"quick": quick, "cpus": cores, "machine": os.uname().machine}

    def show(key, text):
        print(f"{key}: {text}", flush=True)

    if "f" in parts:
        f = strategy_references(seeds=1 if quick else 5)
        results["f_strategy_references"] = f
        show(
            "f. evaluations to 1e-8, 20-D (median)",
            "; ".join(
                f"{problem}: " + ", ".join(f"{k} {v['median']:,}" for k, v in runs.items())
                for problem, runs in f.items()
            ),
        )

    if "e" in parts:
        e = atari_steps(300 if quick else 3000, rounds=1 if quick else 5)
        results["e_atari_step"] = e
        show(
            "e. Atari step alone (Pong, ms per agent step, median of rounds)",
            ", ".join(f"{k.replace('_', ' ')} {v['ms_per_step']:.3f}" for k, v in e.items()),
        )

    if "a" in parts:
        a_plain = plain_limit(300 if quick else 3000, fast=False)
        a_fast = plain_limit(300 if quick else 3000, fast=True)
        results["a_plain_limit"] = {"library_path": a_plain, "fast_path": a_fast}
        show(
            "a. plain limit (1 process, 1 thread, Pong, Nature+VBN)",
            f"{a_plain['frames_per_s']:,.0f} frames/s with gymnasium wrappers + torch modules; "
            f"{a_fast['frames_per_s']:,.0f} frames/s with es_ray's fast paths",
        )

    if not parts & {"b", "g", "h", "c"}:
        return _write(results, args.json)
    import ray

    ray.init(num_cpus=cores, include_dashboard=False, logging_level=logging.WARNING)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            if "b" in parts:
                noise_size = 25_000_000 if quick else 250_000_000
                b, driver = es_generations(
                    cores,
                    lam=2 * cores if quick else 8 * cores,
                    cap=200 if quick else 1000,
                    generations=2 if quick else 4,
                    noise_size=noise_size,
                    run_dir=f"{tmp}/b",
                )
                # a again right after b: this machine's speed drifts by tens of per cent over
                # minutes, so b is compared with the mean of the a measured on either side of it.
                a_after = plain_limit(300 if quick else 3000, fast=True)
                results["a_plain_limit"]["fast_path_after_b"] = a_after
                a_fast_mean = (a_fast["frames_per_s"] + a_after["frames_per_s"]) / 2
                b["ratio_to_plain_library_path"] = b["frames_per_s_per_core"] / a_plain["frames_per_s"]
                b["ratio_to_plain_fast_path"] = b["frames_per_s_per_core"] / a_fast_mean
                results["b_es_ray"] = b
                share = b["worker_time"]["share"]
                show(
                    "b. es_ray ES generations on Pong",
                    f"{b['frames_per_s_per_core']:,.0f} training frames/s per core "
                    f"({cores} workers); b/a = {b['ratio_to_plain_library_path']:.2f} (library path), "
                    f"{b['ratio_to_plain_fast_path']:.2f} (fast path, a = {a_fast['frames_per_s']:,.0f} before and "
                    f"{a_after['frames_per_s']:,.0f} after b); worker time: "
                    + ", ".join(f"{k} {v:.1%}" for k, v in share.items())
                    + (f"; machine CPU: {_cpu_line(b['machine_cpu'])}" if "machine_cpu" in b else ""),
                )
                d = memory(driver, noise_size * 4)
                results["d_memory"] = d
                show(
                    "d. memory",
                    f"noise table {d['noise_table_mib']:.0f} MiB, {d['workers']} workers: worker RSS "
                    f"{d['worker_rss_mib']} MiB, private (USS) {d['worker_uss_mib']} MiB; node total (PSS) "
                    f"{d['node_pss_mib']} MiB vs {d['node_pss_if_each_worker_copied_the_table_mib']} MiB if each "
                    f"worker copied the table; {d['object_store']}",
                )
                ray.get(driver.shutdown.remote())
                ray.kill(driver)
                del driver
            if "g" in parts:
                g = mujoco_speed(cores, quick, f"{tmp}/g")
                results["g_mujoco"] = g
                show(
                    "g. HalfCheetah, linear policy + observation normalisation",
                    f"{g['rounds']} round{'s' if g['rounds'] > 1 else ''} in turns; plain loop alone "
                    + " / ".join(f"{v:,.0f}" for v in g["plain_steps_per_s"])
                    + f" steps/s, {cores} side by side "
                    + " / ".join(f"{v:,.0f}" for v in g["plain_side_by_side_steps_per_s"])
                    + f" each; es_ray PGPE (λ = {g['lambda']}) on {cores} workers "
                    + " / ".join(f"{v:,.0f}" for v in g["steps_per_s_per_core_by_round"])
                    + " steps/s per core, on 1 worker "
                    + " / ".join(f"{v:,.0f}" for v in g["one_worker"]["steps_per_s_by_round"])
                    + f"; median ratio {g['ratio_to_plain']:.2f} to the loop alone, "
                    f"{g['ratio_to_plain_side_by_side']:.2f} to the loops side by side, on 1 worker "
                    f"{g['one_worker']['ratio_to_plain']:.2f} to the loop alone; worker time ({cores} workers, "
                    "last round): "
                    + ", ".join(f"{k} {v:.1%}" for k, v in g["share"].items())
                    + (
                        f"; machine CPU ({cores} workers, median of rounds): {_cpu_line(g['machine_cpu_median'])}"
                        if "machine_cpu_median" in g
                        else ""
                    ),
                )
            if "h" in parts:
                h = lockstep_comparison(cores, quick, f"{tmp}/h")
                results["h_lockstep"] = h
                split = h["lowrank_lockstep"]["lockstep_split"]
                show(
                    "h. low-rank lockstep (Pong, r = 1)",
                    f"plain loop {h['plain_library_path_frames_per_s'][0]:,.0f} / "
                    f"{h['plain_library_path_frames_per_s'][1]:,.0f} frames/s (library path, before / after); "
                    f"full rank {h['full_rank']['frames_per_s_per_core']:,.0f}, low-rank lockstep (K = {h['slots']}) "
                    f"{h['lowrank_lockstep']['frames_per_s_per_core']:,.0f} training frames/s per core "
                    f"(λ = {h['lambda']}, evaluation every 5th generation): lockstep / full rank "
                    f"{h['lowrank_over_full_rank']:.2f}, full rank / plain loop {h['full_rank_over_plain']:.2f}; "
                    f"a lockstep step: forward ms per {h['slots']} slots "
                    + ", ".join(f"{k} {v:.2f}" for k, v in split["ms_per_agent_step"].items())
                    + f"; emulator {split['ms_per_slot_step_emulator']:.2f} ms per slot-step; per episode, "
                    f"entering its slot {split['ms_per_episode']['entering']:.0f} ms, of which reset "
                    f"{split['ms_per_episode']['reset']:.0f} ms and VBN statistics "
                    f"{split['ms_per_episode']['vbn_statistics']:.0f} ms; slots busy {split['slot_occupancy']:.0%}; "
                    "share of the wall "
                    + ", ".join(f"{k} {v:.0%}" for k, v in split["share"].items())
                    + "".join(
                        f"; machine CPU, {name.replace('_', ' ')}: {_cpu_line(h[name]['machine_cpu'])}"
                        for name in ("full_rank", "lowrank_lockstep")
                        if "machine_cpu" in h[name]
                    ),
                )
            if "c" in parts:
                u = optimizer_updates(20_000_000 if quick else 250_000_000, repeats=1 if quick else 3)
                c = dispatch_cost(cores, 2_000 if quick else 10_000, f"{tmp}/c")
                results["c_driver"] = {"update": u, "dispatch": c}
                updates = ", ".join(
                    f"{n} {u[n + '_update_s']:.3f} s "
                    f"({u[n + '_search_state_bytes'] / 2**20:.1f} MiB put per generation)"
                    for n in ("canonical", "openai", "sep_cma_es", "snes", "pgpe", "ga", "nsr_es")
                    + ("canonical_lowrank", "openai_lowrank")
                )
                show(
                    "c. driver",
                    f"update at d={u['dim']:,}, λ={PAPER_LAMBDA}: {updates}; dispatch+collect "
                    f"{c['per_offspring_us']:.0f} µs per offspring (null env, λ={c['lambda']:,})",
                )
    finally:
        ray.shutdown()
    return _write(results, args.json)


def _write(results: dict, path: str | None) -> int:
    if path:
        Path(path).write_text(json.dumps(results, indent=2) + "\n")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
