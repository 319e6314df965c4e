"""The Ray driver actor: owns the optimizer, the workers and the run directory.

Each generation: ask the optimizer for λ perturbations, put θ_t once, hand the offspring
out in small chunks to whichever worker is free (episode lengths vary 100×, so a static
split would wait on the slowest worker), let the evaluation worker play θ_t meanwhile,
collect the scores in offspring order, tell the optimizer, log, checkpoint, check the
stop conditions. A worker that dies or hangs has its chunk handed out again, so every
generation is scored in full.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from collections import deque

import numpy as np
import ray
import torch
from ray.exceptions import GetTimeoutError, RayActorError, RayTaskError

from . import checkpoint as ckpt
from .config import Config, to_dict
from .envs import make_env
from .noise import NoiseTable, Perturbation, make_table
from .optimizers import make_optimizer
from .protocol import Offspring, Score, Task
from .resources import eval_cpus
from .rollout import EpisodeError, build_policy, collect_reference_batch
from .rundir import RunDir, versions
from .seeding import EVAL_EPISODE, INIT, NOISE_INDICES, REFERENCE, TRAIN_EPISODE, episode_seed, stream
from .tensorboard import ScalarLog
from .worker import NotAttached, Worker

IN_FLIGHT_PER_WORKER = 2  # a second queued chunk hides the round trip between chunks


def default_num_workers(eval_cpus: float) -> int:
    """One per CPU in the cluster, minus those reserved to evaluate θ_t (one, as in the paper)."""
    return max(1, int(ray.cluster_resources().get("CPU", 1) - eval_cpus))


class RunFailed(RuntimeError):
    """The run cannot go on (an environment kept raising); the message says why."""


@ray.remote(num_cpus=0, max_concurrency=2)  # a second thread: save_interrupted runs beside step
class Driver:
    def __init__(self, config: Config, run_dir: str, resume: bool = False):
        self.cfg, self.run = config, RunDir(run_dir)
        self.events: list[str] = []
        torch.set_num_threads(1)
        resumed = ckpt.latest_valid(run_dir, warn=self.events.append) if resume else None
        if resume and resumed is None:
            raise RunFailed(f"{run_dir}: no valid checkpoint to resume from")

        probe = make_env(config.env)
        policy = build_policy(config, probe)
        theta0 = policy.init_theta(stream(config.seed, INIT))
        self.num_params = policy.num_params
        self.reference = None
        if resumed is not None:
            self.reference = resumed.reference
        elif policy.needs_reference:  # fixed for the whole run, saved beside its metrics
            self.reference = collect_reference_batch(
                probe, config.policy.reference_size, config.policy.reference_prob, stream(config.seed, REFERENCE)
            )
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
        self.generation, self.frames, self.episodes, elapsed = 0, 0, 0, 0.0
        self.mark_done = False
        if resumed is not None:
            self.opt.load_state_dict(resumed.optimizer)
            self.rng.bit_generator.state = resumed.rng_state
            self.generation, self.frames, self.episodes = resumed.generation, resumed.frames, resumed.episodes
            elapsed = resumed.time_s
            self.mark_done = any(ckpt.is_marked(p) for p in ckpt.list_checkpoints(run_dir))
            self.run.truncate_metrics(resumed.generation)  # later rows are replayed identically
            self.events.append(
                f"resumed from checkpoint gen_{resumed.generation:06d} "
                f"({resumed.frames:,} frames, {resumed.time_s:.0f} s)"
            )
        self.t_start = time.time() - elapsed
        # What a checkpoint of the last finished generation holds, kept apart from the state that
        # step() moves while a generation is in flight (the noise-index RNG, the elapsed time);
        # the lock makes save_interrupted wait for a generation that is being committed.
        self.commit_lock = threading.Lock()
        self.committed_rng_state, self.committed_elapsed = self.rng.bit_generator.state, elapsed

        n = config.workers.num or default_num_workers(eval_cpus(config))
        self.refs = [self.noise_ref, reference_ref]
        self.workers = [Worker.remote(config, i) for i in range(n)]
        self.eval_worker = None
        if config.eval.episodes:
            self.eval_worker = Worker.options(num_cpus=config.eval.num_cpus).remote(config, n)
        # A worker whose process died is out until Ray has restarted it and it answers a ping:
        # calls to a restarting actor would queue, and on a lost node wait for a free CPU.
        self.available = [True] * (n + 1)  # index n: the evaluation worker
        self.pings: dict = {}  # ping ref -> worker index
        self.chunk_size = config.workers.chunk_size or max(1, math.ceil(config.optimizer.lam / (4 * n)))
        self.scalars = ScalarLog(run_dir)

        # Workers start in the background: on a cluster they may wait for CPUs (see `start`).
        handles = self.workers + ([self.eval_worker] if self.eval_worker else [])
        self.starting = [h.attach.remote(self.refs) for h in handles]
        self.resumed_generation = resumed.generation if resumed is not None else None

    def start(self, timeout: float) -> int:
        """Wait up to `timeout` s for the workers to start; return how many are still pending.
        At 0 the run directory has been written and `step` may be called."""
        if not self.starting:
            return 0
        ready, pending = ray.wait(self.starting, num_returns=len(self.starting), timeout=timeout)
        if pending:
            return len(pending)
        infos = ray.get(self.starting)
        self.starting = []
        eval_info = infos.pop() if self.eval_worker else None
        config, noise_seed = self.cfg, self.cfg.seed if self.cfg.noise.seed is None else self.cfg.noise.seed
        run_info = {
            "num_params": self.num_params,
            "versions": versions(),
            "driver_host": socket.gethostname(),
            "ray_nodes": len([nd for nd in ray.nodes() if nd["Alive"]]),
            "noise_table": {"size": config.noise.size, "seed": noise_seed, "bytes": config.noise.size * 4},
            "chunk_size": self.chunk_size,
            "workers": [vars(i) for i in infos],
            "eval_worker": vars(eval_info) if eval_info else None,
            "config": to_dict(config),
        }
        if self.resumed_generation is None:
            self.run.create(config, run_info)
        else:
            self.run.record_resume(config, run_info, self.resumed_generation)
        return 0

    # ------------------------------------------------------------------ one generation
    def step(self) -> dict:
        if self.starting:  # not started by the caller: wait for the workers however long it takes
            self.start(None)
        gen, cfg = self.generation, self.cfg
        t_gen = time.time()
        perturbations = self.opt.ask(self.rng)
        offspring = [
            Offspring(k, p, episode_seed(cfg.seed, TRAIN_EPISODE, gen, k)) for k, p in enumerate(perturbations)
        ]
        search = self.opt.search_state()
        search_ref = ray.put(search)  # θ_t and its scale, once per generation, shared by every worker
        eval_ref = None
        self._collect_pings(timeout=0)
        if self.eval_worker is not None and not self.available[-1]:
            self.events.append(f"evaluation worker not back yet; generation {gen} has no eval_return")
        elif self.eval_worker is not None:
            eval_offspring = tuple(
                Offspring(k, Perturbation(0, 0), episode_seed(cfg.seed, EVAL_EPISODE, gen, k))
                for k in range(cfg.eval.episodes)
            )
            eval_ref = self.eval_worker.evaluate.remote(Task(gen, search_ref, eval_offspring))

        scores = self._dispatch(gen, search_ref, offspring)
        returns = np.array([s.ret for s in scores])
        eval_return = self._eval_result(eval_ref)
        with self.commit_lock:
            return self._commit(gen, t_gen, perturbations, scores, returns, eval_return, search)

    def _commit(self, gen: int, t_gen: float, perturbations, scores, returns, eval_return, search) -> dict:
        """The end of a generation: counters, the update, metrics, checkpoints."""
        gen_frames = sum(s.frames for s in scores)
        self.frames += gen_frames
        self.episodes += len(scores)
        elapsed = time.time() - self.t_start
        stop = self._stop_reason(gen + 1, elapsed, eval_return)
        sigma = search.mean_scale()  # σ of this generation (the mean scale for per-coordinate strategies)
        if stop == "eval_return":
            step_norm = 0.0  # θ_t reached the target: keep it rather than step away from it
        else:
            step_norm = float(np.linalg.norm(self.opt.tell(perturbations, returns)))
        self.generation = gen + 1
        self.committed_rng_state, self.committed_elapsed = self.rng.bit_generator.state, elapsed
        finite = returns[np.isfinite(returns)]
        row = {
            "generation": gen,
            "frames": self.frames,
            "episodes": len(scores),
            "time_s": round(elapsed, 3),
            "train_mean": float(finite.mean()) if finite.size else float("nan"),
            "train_max": float(finite.max()) if finite.size else float("nan"),
            "train_min": float(finite.min()) if finite.size else float("nan"),
            "eval_return": eval_return,
            "sigma": sigma,
            "theta_norm": float(np.linalg.norm(self.opt.theta)),
            "step_norm": step_norm,
            "gen_fps": gen_frames / max(time.time() - t_gen, 1e-9),
        }
        self.run.append_metrics(row)
        self.scalars.add(row)
        self._maybe_checkpoint(stop, elapsed)
        if stop:
            self.run.save_theta(self.opt.theta)
            self.scalars.close()
        events, self.events = self.events, []
        return {**row, "stop": stop, "events": events, "budget": self._budget_fraction(elapsed)}

    def _eval_result(self, eval_ref) -> float:
        if eval_ref is None:
            return float("nan")
        try:
            return float(np.mean([s.ret for s in ray.get(eval_ref, timeout=self.cfg.workers.timeout_s).scores]))
        except GetTimeoutError:
            ray.kill(self.eval_worker, no_restart=False)
            self._lost(len(self.workers))
            self.events.append(
                "evaluation worker exceeded workers.timeout_s; restarted, no eval_return this generation"
            )
            return float("nan")
        except RayActorError:
            self._lost(len(self.workers))
            self.events.append("evaluation worker died; this generation has no eval_return")
            return float("nan")
        except RayTaskError as exc:
            if not isinstance(exc.as_instanceof_cause(), NotAttached):
                raise self._run_failed(exc) from None
            self._lost(len(self.workers))
            self.events.append("evaluation worker was restarted by Ray; this generation has no eval_return")
            return float("nan")

    def _dispatch(self, gen: int, search_ref, offspring: list[Offspring]) -> list[Score]:
        """Chunks go to whichever worker is free. A chunk whose worker died, or that ran past
        `workers.timeout_s`, is handed out again; Ray restarts the worker, which rejoins."""
        c, timeout = self.chunk_size, self.cfg.workers.timeout_s
        chunks = deque(tuple(offspring[i : i + c]) for i in range(0, len(offspring), c))
        inflight: dict = {}  # ref -> (worker, chunk, submit time)
        load = [0] * len(self.workers)
        results: dict[int, Score] = {}

        def fill() -> None:
            for w in range(len(self.workers)):
                while chunks and self.available[w] and load[w] < IN_FLIGHT_PER_WORKER:
                    chunk = chunks.popleft()
                    ref = self.workers[w].evaluate.remote(Task(gen, search_ref, chunk))
                    inflight[ref] = (w, chunk, time.time())
                    load[w] += 1

        def requeue(ref) -> None:
            w, chunk, _ = inflight.pop(ref)
            load[w] -= 1
            chunks.appendleft(chunk)

        fill()
        while inflight or chunks:
            waiting = list(inflight) + list(self.pings)
            ready, _ = ray.wait(waiting, num_returns=1, timeout=1.0 if timeout or self.pings else None)
            for ref in ready:
                if ref in self.pings:
                    self._answer_ping(ref)
                    continue
                w, chunk, _ = inflight[ref]
                try:
                    reply = ray.get(ref)
                except RayActorError as exc:
                    requeue(ref)
                    if self.available[w]:
                        self._lost(w)
                        self.events.append(
                            f"worker {w} died in generation {gen} ({type(exc).__name__}); "
                            f"its offspring are handed out again, the worker restarts"
                        )
                    continue
                except RayTaskError as exc:
                    if not isinstance(exc.as_instanceof_cause(), NotAttached):
                        raise self._run_failed(exc) from None
                    requeue(ref)  # it was restarted while idle: attach it again first
                    if self.available[w]:
                        self._lost(w)
                        self.events.append(f"worker {w} was restarted by Ray; attaching it again")
                    continue
                del inflight[ref]
                load[w] -= 1
                for s in reply.scores:
                    results[s.id] = s
            if timeout:
                now = time.time()
                for w in {w for w, _, t0 in inflight.values() if now - t0 > timeout}:
                    for ref in [r for r, (x, _, _) in inflight.items() if x == w]:
                        requeue(ref)
                    ray.kill(self.workers[w], no_restart=False)
                    self._lost(w)
                    self.events.append(
                        f"worker {w} exceeded workers.timeout_s = {timeout:g} s in generation "
                        f"{gen}; restarted, its offspring handed out again"
                    )
            fill()
        return [results[o.id] for o in offspring]  # offspring order, whatever the arrival order

    def _handle(self, w: int):
        return self.workers[w] if w < len(self.workers) else self.eval_worker

    def _lost(self, w: int) -> None:
        self.available[w] = False
        self.pings[self._handle(w).attach.remote(self.refs)] = w  # answers once restarted and attached

    def _answer_ping(self, ref) -> None:
        w = self.pings.pop(ref)
        try:
            info = ray.get(ref)
        except RayActorError:
            self.pings[self._handle(w).attach.remote(self.refs)] = w  # died again while restarting: ask again
            return
        self.available[w] = True
        self.events.append(
            f"{'worker ' + str(w) if w < len(self.workers) else 'evaluation worker'} "
            f"rejoined (pid {info.pid}, node {info.node_id[:12]})"
        )

    def _collect_pings(self, timeout: float) -> None:
        if self.pings:
            ready, _ = ray.wait(list(self.pings), num_returns=len(self.pings), timeout=timeout)
            for ref in ready:
                self._answer_ping(ref)

    def _run_failed(self, exc: RayTaskError) -> RunFailed:
        cause = exc.as_instanceof_cause() if hasattr(exc, "as_instanceof_cause") else exc
        if isinstance(cause, EpisodeError):
            return RunFailed(str(cause.args[0]) if cause.args else str(cause))
        return RunFailed(f"env {self.cfg.env.id}: worker raised {type(cause).__name__}: {cause}")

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

    def _budget_fraction(self, elapsed: float) -> float | None:
        """Share of the nearest stop budget used so far, for the console's ETA."""
        s, fractions = self.cfg.stop, []
        if s.generations is not None:
            fractions.append(self.generation / s.generations)
        if s.frames is not None:
            fractions.append(self.frames / s.frames)
        if s.time_s is not None:
            fractions.append(elapsed / s.time_s)
        return max(fractions) if fractions else None

    def _maybe_checkpoint(self, stop: str | None, elapsed: float) -> None:
        k, mark = self.cfg.checkpoint, None
        if not self.mark_done and (
            (k.mark_frames is not None and self.frames >= k.mark_frames)
            or (k.mark_time_s is not None and elapsed >= k.mark_time_s)
        ):
            mark, self.mark_done = "paper 1-hour mark (2 h / 1B frames)", True
        periodic = k.every is not None and self.generation % k.every == 0
        if not (stop or mark or periodic):
            return
        path = self._save_checkpoint(mark)
        ckpt.prune(self.run.path, k.keep)
        if mark:
            self.events.append(
                f"checkpoint {path.name} marks the paper's '1 hour' solution "
                f"(2 h or 1 billion frames, whichever came first)"
            )

    def _save_checkpoint(self, mark: str | None = None):
        """A checkpoint of the last finished generation (call with the commit lock held)."""
        return ckpt.save(
            self.run.path,
            ckpt.Checkpoint(
                self.generation,
                self.frames,
                self.episodes,
                round(self.committed_elapsed, 3),
                self.opt.theta.copy(),
                self.opt.state_dict(),
                self.committed_rng_state,
                self.cfg,
                self.reference,
                mark,
            ),
        )

    def save_interrupted(self) -> tuple[int, str]:
        """Runs beside a step in flight (the run was interrupted): checkpoint the last finished
        generation unless its checkpoint exists already; return (generation, path)."""
        with self.commit_lock:
            newest = ckpt.list_checkpoints(self.run.path)
            if newest and newest[-1].name == f"gen_{self.generation:06d}":
                return self.generation, str(newest[-1])
            return self.generation, str(self._save_checkpoint())

    def stop_reached(self) -> str | None:
        """The stop condition already met before any step (a resumed, finished run), if any."""
        if self.generation == 0:
            return None
        return self._stop_reason(self.generation, time.time() - self.t_start, float("nan"))

    # ------------------------------------------------------------------ queries for tests and tools
    def theta(self) -> np.ndarray:
        return self.opt.theta.copy()

    def worker_pids(self) -> list[int]:
        return [i.pid for i in ray.get([w.info.remote() for w in self.workers])]

    def worker_timings(self) -> list[dict]:
        """Each training worker's time split since the last call (see `Worker.take_timings`)."""
        return ray.get([w.take_timings.remote() for w in self.workers])

    def worker_noise_flags(self) -> list[dict]:
        return ray.get([w.noise_table_flags.remote() for w in self.workers])

    def shutdown(self) -> None:
        self.scalars.close()
        for w in self.workers + ([self.eval_worker] if self.eval_worker else []):
            ray.kill(w)
