"""The Ray driver actor: owns the optimizer, the workers and the run directory.

Each generation: ask the strategy for λ perturbations, put its search state (θ_t) once, hand
the offspring out through the worker pool (es_ray.pool: whichever worker is free, a dead or
hung one's chunk handed out again, so every generation is scored in full), let the evaluation
worker play θ_t meanwhile, tell the strategy the scores in offspring order, fold what the
episodes recorded into the policy state (es_ray.policy_state), log, checkpoint, check the
budgets (es_ray.budget).
"""

from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np
import ray
import torch

from . import checkpoint as ckpt
from . import policy_state
from .behaviour import resolve as behaviour_name
from .budget import Budget, Progress
from .config import Config, to_dict
from .envs import make_env
from .lowrank import noise_of_run
from .noise import Perturbation, make_table
from .optimizers import make_optimizer
from .pool import Members, RunFailed, WorkerPool
from .protocol import Offspring, Score, Task
from .resources import REPORT_S, eval_cpus
from .rollout import build_policy
from .rundir import RunDir, versions
from .seeding import (
    BEHAVIOUR_EPISODE,
    EVAL_EPISODE,
    INIT,
    NOISE_INDICES,
    REFERENCE,
    TRAIN_EPISODE,
    VALIDATION_EPISODE,
    episode_seed,
    stream,
)
from .tensorboard import ScalarLog


def generations(driver, on_pending=lambda pending: None):
    """The one driver loop, for es_ray.run and each es_ray.tune trial: start the `Driver` actor
    (`on_pending(n)` every REPORT_S seconds while n workers are still starting), then yield one
    metrics row per generation until a stop condition, the driver's workers shut down before the
    last one. On an exception the caller kills the driver (its workers go with it). A finished
    run resumed without a larger budget yields {"stop": reason, "nothing_to_do": True}."""
    while pending := ray.get(driver.start.remote(REPORT_S)):
        on_pending(pending)
    done = ray.get(driver.stop_reached.remote())
    if done:
        ray.get(driver.shutdown.remote())
        yield {"stop": done, "nothing_to_do": True}
        return
    while True:
        row = ray.get(driver.step.remote())
        if row["stop"]:  # the workers go before the last row is handed over (the caller may kill the driver)
            ray.get(driver.shutdown.remote())
        yield row
        if row["stop"]:
            return


def default_num_workers(eval_cpus: float) -> int:
    """One per CPU in the cluster, minus those reserved to evaluate θ_t (one, as in the paper)."""
    return max(1, int(ray.cluster_resources().get("CPU", 1) - eval_cpus))


@ray.remote(num_cpus=0, max_concurrency=2)  # a second thread: save_interrupted runs beside step
class Driver:
    def __init__(self, config: Config, run_dir: str, resume: bool = False):
        self.cfg, self.run = config, RunDir(run_dir)
        self.budget = Budget(config.stop, config.checkpoint)
        self.events: list[str] = []
        torch.set_num_threads(1)
        resumed = ckpt.latest_valid(run_dir, warn=self.events.append) if resume else None
        if resume and resumed is None:
            raise RunFailed(f"{run_dir}: no valid checkpoint to resume from")

        # The policy: θ_0, and the state it declares besides θ (es_ray.policy_state).
        probe = make_env(config.env)
        self.policy = build_policy(config, probe)
        theta0 = self.policy.init_theta(stream(config.seed, INIT))
        self.num_params = self.policy.num_params
        if resumed is not None:
            self.policy_state = resumed.policy_state
        else:  # fixed parts made once (the VBN reference batch), saved beside the run's metrics
            self.policy_state = self.policy.initial_state(probe, stream(config.seed, REFERENCE))
            if self.policy_state:
                self.run.save_policy_state(self.policy_state)
        probe.close()
        self.policy_state_ref = ray.put(self.policy_state) if self.policy_state else None

        noise_seed = config.seed if config.noise.seed is None else config.noise.seed
        table = make_table(config.noise.size, noise_seed)
        self.noise_ref = ray.put(table)  # the only copy made; workers and driver map it
        del table
        self.noise = noise_of_run(ray.get(self.noise_ref), self.policy.param_shapes(), config.optimizer)
        self.opt = make_optimizer(config.optimizer, theta0, self.noise)
        # A strategy that reads behaviours (novelty search) names how they are characterised.
        named = getattr(self.opt, "behaviour", None)
        self.behaviour = behaviour_name(named, config.env.id) if named else None
        self.behaviour_episodes = 0  # this generation's behaviour episodes (metrics' episodes)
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
        self.interrupted = False  # set by save_interrupted: no generation is committed after it
        self.committed_rng_state, self.committed_elapsed = self.rng.bit_generator.state, elapsed

        n = self.num_workers = config.workers.num or default_num_workers(eval_cpus(config))
        # One pool: members 0 … n−1 train, member n (if any) plays θ_t, as the paper's one CPU does.
        self.eval_member = n if config.eval.episodes else None
        self.pool = WorkerPool(config, [self.noise_ref], Members.training(config, n), self.events_append)
        # A lockstep worker gets its whole share at once (at least K), so that a slot whose episode
        # ends takes the next offspring; otherwise chunks that shrink as the generation goes
        # (None: pool.chunk_sizes).
        lam, slots = config.optimizer.lam, config.workers.lockstep
        lockstep_chunk = max(slots, math.ceil(lam / n)) if slots > 1 else None
        self.chunk_size = config.workers.chunk_size or lockstep_chunk
        self.scalars = ScalarLog(run_dir)

        self.started = False  # the workers start in the background: on a cluster they may wait for CPUs
        self.resumed_generation = resumed.generation if resumed is not None else None

    def start(self, timeout: float) -> int:
        """Wait up to `timeout` s for the workers to start; return how many are still pending.
        At 0 the run directory has been written and `step` may be called."""
        if self.started:
            return 0
        pending = self.pool.start(timeout)
        if pending:
            return pending
        self.started = True
        infos = list(self.pool.infos)
        eval_info = infos.pop() if self.eval_member is not None else None
        config, noise_seed = self.cfg, self.cfg.seed if self.cfg.noise.seed is None else self.cfg.noise.seed
        run_info = {
            "num_params": self.num_params,
            "versions": versions(),
            "driver_host": socket.gethostname(),
            "ray_nodes": len([nd for nd in ray.nodes() if nd["Alive"]]),
            "noise_table": {"size": config.noise.size, "seed": noise_seed, "bytes": config.noise.size * 4},
            "policy_state": policy_state.describe(self.policy_state),
            "chunk_size": self.chunk_size or "decreasing",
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
        """One generation, as the paper's loop: λ offspring of θ_t, each scored by one episode on
        whichever worker is free, then the strategy's update from the scores in offspring order."""
        if not self.started:  # not started by the caller: wait for the workers however long it takes
            self.start(None)
        gen, seed, t_gen = self.generation, self.cfg.seed, time.time()
        search = self.opt.search_state()
        search_ref = ray.put(search)  # θ_t (and its scale), once per generation, shared by every worker
        if not self._play_behaviours(gen, search_ref):
            return {"stop": "interrupted", "events": []}
        perturbations = self.opt.ask(self.rng)  # λ × (noise index, sign, parent)
        offspring = [Offspring(k, p, episode_seed(seed, TRAIN_EPISODE, gen, k)) for k, p in enumerate(perturbations)]

        self.pool.collect_pings(timeout=0)  # workers back from a restart take work this generation
        eval_ref = None  # meanwhile the evaluation worker plays θ_t itself (every eval.every generations)
        evaluates = self.eval_member is not None and gen % self.cfg.eval.every == 0
        if evaluates:
            theta_parent = getattr(self.opt, "theta_parent", 0)  # which parent θ is, for strategies with several
            theta_t = tuple(
                Offspring(k, Perturbation(0, 0, theta_parent), episode_seed(seed, EVAL_EPISODE, gen, k))
                for k in range(self.cfg.eval.episodes)
            )
            task = Task(gen, search_ref, theta_t, self.policy_state_ref, training=False)
            eval_ref = self.pool.submit(self.eval_member, task)

        scores = self._play(gen, search_ref, offspring, training=True)
        validation = self._validate(gen, search_ref, perturbations, scores)
        evaluation = self.pool.result(eval_ref, self.eval_member)
        if evaluates and evaluation is None:
            self.events.append(f"generation {gen} has no eval_return")
        eval_return = float(np.mean([s.ret for s in evaluation.scores])) if evaluation else float("nan")
        with self.commit_lock:
            if self.interrupted:  # save_interrupted has run: this generation is dropped, as it said
                return {"stop": "interrupted", "events": []}
            return self._commit(gen, t_gen, perturbations, scores, eval_return, search, validation)

    def _play_behaviours(self, gen: int, search_ref) -> bool:
        """Novelty search needs the behaviour of each parent it may pick (the ones not played
        since they last changed): one episode each, committed at once with its frames, so that a
        checkpoint taken while the rest of the generation is in flight stays consistent. False:
        the run was interrupted meanwhile."""
        pending = self.opt.behaviour_candidates() if self.behaviour else []
        if not pending:
            return True
        seed = self.cfg.seed
        offspring = [Offspring(k, p, episode_seed(seed, BEHAVIOUR_EPISODE, gen, k)) for k, p in enumerate(pending)]
        scores = self._play(gen, search_ref, offspring, training=False)
        with self.commit_lock:
            if self.interrupted:
                return False
            self.opt.tell_behaviours(pending, [s.ret for s in scores], [s.behaviour for s in scores])
            self.frames += sum(s.frames for s in scores)
            self.episodes += len(scores)
            self.behaviour_episodes = len(scores)
        return True

    def _validate(self, gen: int, search_ref, perturbations, scores) -> list[Score] | None:
        """Strategies that pick among their best by extra episodes (the Deep GA's elite) name
        the candidates; each plays `validation_episodes` more episodes, no statistic recorded."""
        repeats = getattr(self.opt, "validation_episodes", 0)
        if not repeats:
            return None
        candidates = self.opt.validation_candidates(perturbations, [s.ret for s in scores])
        episodes = [p for p in candidates for _ in range(repeats)]
        seed = self.cfg.seed
        offspring = [Offspring(k, p, episode_seed(seed, VALIDATION_EPISODE, gen, k)) for k, p in enumerate(episodes)]
        return self._play(gen, search_ref, offspring, training=False)

    def _play(self, gen: int, search_ref, offspring: list[Offspring], training: bool) -> list[Score]:
        """Score `offspring` on the training workers with this generation's search and policy
        state; training episodes record the policy's statistic, every one its behaviour if asked."""
        return self.pool.dispatch(
            gen,
            search_ref,
            offspring,
            range(self.num_workers),
            self.chunk_size,
            self.policy_state_ref,
            training=training,
            behaviour=self.behaviour,
        )

    def _commit(self, gen: int, t_gen: float, perturbations, scores, eval_return, search, validation=None) -> dict:
        """The end of a generation: counters, the update, the policy state, metrics, checkpoints."""
        returns = np.array([s.ret for s in scores])
        played = scores + (validation or [])  # validation episodes count in the frame budget, as in the paper
        gen_frames = sum(s.frames for s in played)
        self.frames += gen_frames
        self.episodes += len(played)
        elapsed = time.time() - self.t_start
        progress = Progress(gen + 1, self.frames, elapsed)
        stop = self.budget.stop_reason(progress, eval_return)
        if stop == "eval_return":
            step_norm = 0.0  # θ_t reached the target: keep it rather than step away from it
        else:
            told = {} if validation is None else {"validation": self._validation_means(validation)}
            if self.behaviour:
                told["behaviours"] = [s.behaviour for s in scores]
            step_norm = float(np.linalg.norm(self.opt.tell(perturbations, returns, **told)))
        state = policy_state.advance(self.policy.statistic, self.policy_state, scores)
        if state is not self.policy_state:  # what the episodes accumulated, for the next generation
            self.policy_state, self.policy_state_ref = state, ray.put(state)
        self.generation = gen + 1
        self.committed_rng_state, self.committed_elapsed = self.rng.bit_generator.state, elapsed
        finite = returns[np.isfinite(returns)]
        row = {
            "generation": gen,
            "frames": self.frames,
            "episodes": len(played) + self.behaviour_episodes,
            "time_s": round(elapsed, 3),
            "train_mean": float(finite.mean()) if finite.size else float("nan"),
            "train_max": float(finite.max()) if finite.size else float("nan"),
            "train_min": float(finite.min()) if finite.size else float("nan"),
            "eval_return": eval_return,
            "sigma": search.mean_scale(),  # σ of this generation (the mean scale for per-coordinate strategies)
            "theta_norm": float(np.linalg.norm(self.opt.theta)),
            "step_norm": step_norm,
            "gen_fps": gen_frames / max(time.time() - t_gen, 1e-9),
        }
        self.behaviour_episodes = 0
        self.run.append_metrics(row)
        self.scalars.add(row)
        self._maybe_checkpoint(stop, progress)
        if stop:
            self.run.save_theta(self.opt.theta)
            if self.policy_state:
                self.run.save_policy_state(self.policy_state)
            self.scalars.close()
        events, self.events = self.events, []
        return {**row, "stop": stop, "events": events, "budget": self.budget.fraction(progress)}

    def _validation_means(self, validation: list[Score]) -> list[float]:
        """The mean return of each validation candidate (its episodes are consecutive)."""
        repeats = self.opt.validation_episodes
        returns = np.array([s.ret for s in validation], dtype=np.float64).reshape(-1, repeats)
        return [float(r) for r in returns.mean(axis=1)]

    def _maybe_checkpoint(self, stop: str | None, progress: Progress) -> None:
        mark = None
        if not self.mark_done and self.budget.at_mark(progress):
            mark, self.mark_done = "paper 1-hour mark (2 h / 1B frames)", True
        every = self.cfg.checkpoint.every
        if not (stop or mark or (every is not None and self.generation % every == 0)):
            return
        path = self._save_checkpoint(mark)
        ckpt.prune(self.run.path, self.cfg.checkpoint.keep)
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
                self.policy_state,
                mark,
            ),
        )

    def save_interrupted(self) -> tuple[int, str] | None:
        """Runs beside a step in flight (the run was interrupted): checkpoint the last finished
        generation unless its checkpoint exists already; return (generation, path), or None when
        the workers had not started yet (no run directory, nothing to resume)."""
        if not self.started:
            return None
        with self.commit_lock:
            self.interrupted = True  # a generation finishing after this point is not written anywhere
            newest = ckpt.list_checkpoints(self.run.path)
            if newest and newest[-1].name == f"gen_{self.generation:06d}":
                return self.generation, str(newest[-1])
            return self.generation, str(self._save_checkpoint())

    def stop_reached(self) -> str | None:
        """The stop condition already met before any step (a resumed, finished run), if any."""
        if self.generation == 0:
            return None
        return self.budget.stop_reason(Progress(self.generation, self.frames, time.time() - self.t_start))

    # ------------------------------------------------------------------ queries for tests and tools
    def theta(self) -> np.ndarray:
        return self.opt.theta.copy()

    def policy_state_arrays(self) -> dict[str, np.ndarray]:
        """The policy state the next generation plays with (es_ray.policy_state)."""
        return {k: np.array(v) for k, v in (self.policy_state or {}).items()}

    def events_append(self, line: str) -> None:
        self.events.append(line)  # the pool's lines: self.events is swapped for a new list every step

    def training_workers(self) -> list:
        return self.pool.members[: self.num_workers]

    def worker_pids(self) -> list[int]:
        return [i.pid for i in ray.get([w.info.remote() for w in self.training_workers()])]

    def worker_timings(self) -> list[dict]:
        """Each training worker's time split since the last call (see `Worker.take_timings`)."""
        return ray.get([w.take_timings.remote() for w in self.training_workers()])

    def worker_noise_flags(self) -> list[dict]:
        return ray.get([w.noise_table_flags.remote() for w in self.training_workers()])

    def shutdown(self) -> None:
        self.scalars.close()
        self.pool.kill()
