"""The Ray driver actor: owns the optimizer, the workers and the run directory.

Each generation: ask the optimizer for λ perturbations, put θ_t once, hand the offspring
out in small chunks to whichever worker is free (episode lengths vary 100×, so a static
split would wait on the slowest worker), let the evaluation worker play θ_t meanwhile,
collect the scores in offspring order, tell the optimizer, log, check the stop conditions.
"""
from __future__ import annotations

import math
import socket
import time
from collections import deque

import numpy as np
import ray
import torch
from ray.exceptions import RayActorError

from .config import Config, to_dict
from .envs import frames_per_step, make_env
from .noise import NoiseTable, Perturbation, make_table
from .optimizers import make_optimizer
from .protocol import Offspring, Score, Task
from .rollout import build_policy, collect_reference_batch
from .rundir import RunDir, versions
from .seeding import EVAL_EPISODE, INIT, NOISE_INDICES, REFERENCE, TRAIN_EPISODE, episode_seed, stream
from .worker import Worker

IN_FLIGHT_PER_WORKER = 2  # a second queued chunk hides the round trip between chunks


def default_num_workers(eval_cpus: float) -> int:
    """One per CPU in the cluster, minus those reserved to evaluate θ_t (one, as in the paper)."""
    return max(1, int(ray.cluster_resources().get("CPU", 1) - eval_cpus))


@ray.remote(num_cpus=0)
class Driver:
    def __init__(self, config: Config, run_dir: str):
        self.cfg, self.run = config, RunDir(run_dir)
        self.t_start = time.time()
        torch.set_num_threads(1)
        probe = make_env(config.env)
        policy = build_policy(config, probe)
        theta0 = policy.init_theta(stream(config.seed, INIT))
        self.num_params = policy.num_params
        self.reference = None
        if policy.needs_reference:  # fixed for the whole run, saved beside its metrics
            self.reference = collect_reference_batch(probe, config.policy.reference_size,
                                                     config.policy.reference_prob, stream(config.seed, REFERENCE))
            self.run.save_array("reference_batch.npy", self.reference)
        probe.close()
        reference_ref = ray.put(self.reference) if self.reference is not None else None

        noise_seed = config.seed if config.noise.seed is None else config.noise.seed
        table = make_table(config.noise.size, noise_seed)
        self.noise_ref = ray.put(table)  # the only copy made; workers and driver map it
        del table
        self.noise = NoiseTable(ray.get(self.noise_ref), self.num_params)
        self.opt = make_optimizer(config.optimizer, theta0, self.noise)
        self.rng = stream(config.seed, NOISE_INDICES)

        n = config.workers.num or default_num_workers(config.eval.num_cpus if config.eval.episodes else 0)
        refs = [self.noise_ref, reference_ref]
        self.workers = [Worker.remote(config, refs, i) for i in range(n)]
        self.eval_worker = None
        if config.eval.episodes:
            self.eval_worker = Worker.options(num_cpus=config.eval.num_cpus).remote(config, refs, n)
        self.chunk_size = config.workers.chunk_size or max(1, math.ceil(config.optimizer.lam / (4 * n)))
        self.frames_per_step = frames_per_step(config.env)
        self.generation, self.frames, self.episodes = 0, 0, 0
        self.events: list[str] = []

        infos = ray.get([w.info.remote() for w in self.workers])
        eval_info = ray.get(self.eval_worker.info.remote()) if self.eval_worker else None
        self.run.create(config, {
            "num_params": self.num_params,
            "versions": versions(),
            "driver_host": socket.gethostname(),
            "noise_table": {"size": config.noise.size, "seed": noise_seed, "bytes": config.noise.size * 4},
            "chunk_size": self.chunk_size,
            "workers": [vars(i) for i in infos],
            "eval_worker": vars(eval_info) if eval_info else None,
            "config": to_dict(config),
        })

    # ------------------------------------------------------------------ one generation
    def step(self) -> dict:
        gen, cfg = self.generation, self.cfg
        perturbations = self.opt.ask(self.rng)
        offspring = [Offspring(k, p, episode_seed(cfg.seed, TRAIN_EPISODE, gen, k))
                     for k, p in enumerate(perturbations)]
        theta_ref = ray.put(self.opt.theta)  # once per generation, shared by every worker
        eval_ref = None
        if self.eval_worker is not None:
            eval_offspring = tuple(Offspring(k, Perturbation(0, 0), episode_seed(cfg.seed, EVAL_EPISODE, gen, k))
                                   for k in range(cfg.eval.episodes))
            eval_ref = self.eval_worker.evaluate.remote(Task(gen, theta_ref, 0.0, eval_offspring))

        scores = self._dispatch(gen, theta_ref, offspring)
        returns = np.array([s.ret for s in scores])
        eval_return = float(np.mean([s.ret for s in ray.get(eval_ref).scores])) if eval_ref else float("nan")

        self.frames += sum(s.steps for s in scores) * self.frames_per_step
        self.episodes += len(scores)
        elapsed = time.time() - self.t_start
        stop = self._stop_reason(gen + 1, elapsed, eval_return)
        sigma = self.opt.sigma
        if stop == "eval_return":
            step_norm = 0.0  # θ_t reached the target: keep it rather than step away from it
        else:
            step_norm = float(np.linalg.norm(self.opt.tell(perturbations, returns)))
        self.generation = gen + 1
        row = {
            "generation": gen, "frames": self.frames, "episodes": len(scores), "time_s": round(elapsed, 3),
            "train_mean": float(np.nanmean(returns)) if np.isfinite(returns).any() else float("nan"),
            "train_max": float(np.nanmax(returns)) if np.isfinite(returns).any() else float("nan"),
            "train_min": float(np.nanmin(returns)) if np.isfinite(returns).any() else float("nan"),
            "eval_return": eval_return, "sigma": sigma,
            "theta_norm": float(np.linalg.norm(self.opt.theta)), "step_norm": step_norm,
        }
        self.run.append_metrics(row)
        if stop:
            self.run.save_theta(self.opt.theta)
        events, self.events = self.events, []
        return {**row, "stop": stop, "events": events}

    def _dispatch(self, gen: int, theta_ref, offspring: list[Offspring]) -> list[Score]:
        """Chunks go to whichever worker is free; a chunk whose worker died is handed out again."""
        sigma = self.opt.sigma
        c = self.chunk_size
        chunks = deque(tuple(offspring[i : i + c]) for i in range(0, len(offspring), c))
        inflight: dict = {}
        results: dict[int, Score] = {}

        def submit(w: int) -> None:
            chunk = chunks.popleft()
            inflight[self.workers[w].evaluate.remote(Task(gen, theta_ref, sigma, chunk))] = (w, chunk)

        for _ in range(IN_FLIGHT_PER_WORKER):
            for w in range(len(self.workers)):
                if chunks:
                    submit(w)
        while inflight:
            ready, _ = ray.wait(list(inflight), num_returns=1)
            for ref in ready:
                w, chunk = inflight.pop(ref)
                try:
                    for s in ray.get(ref).scores:
                        results[s.id] = s
                except RayActorError as exc:
                    chunks.appendleft(chunk)  # Ray restarts the actor; its calls queue until then
                    self.events.append(f"worker {w} died in generation {gen} ({type(exc).__name__}); "
                                       f"{len(chunk)} offspring handed out again")
                if chunks:
                    submit(w)
        return [results[o.id] for o in offspring]  # offspring order, whatever the arrival order

    def _stop_reason(self, generations: int, elapsed: float, eval_return: float) -> str | None:
        s = self.cfg.stop
        if s.eval_return is not None and eval_return >= s.eval_return:
            return "eval_return"
        if s.generations is not None and generations >= s.generations:
            return "generations"
        if s.frames is not None and self.frames >= s.frames:
            return "frames"
        if s.time_s is not None and elapsed >= s.time_s:
            return "time_s"
        return None

    # ------------------------------------------------------------------ queries for tests and tools
    def theta(self) -> np.ndarray:
        return self.opt.theta.copy()

    def worker_noise_flags(self) -> list[dict]:
        return ray.get([w.noise_table_flags.remote() for w in self.workers])

    def shutdown(self) -> None:
        for w in self.workers + ([self.eval_worker] if self.eval_worker else []):
            ray.kill(w)
