"""A training run, one generation at a time: the object the `Driver` actor holds.

Each generation: ask the strategy for λ perturbations, put its search state (θ_t) once (with
`workers.theta: node`, instead, check that each node's dispatcher holds the same θ_t, which
it moved itself by the last generation's step plan), hand the offspring out through the
worker pool (es_ray.runtime.pool: whichever worker is free, a dead or hung one's chunk
handed out again, so every generation is scored in full), let the
evaluation worker play θ_t meanwhile, tell the strategy the scores in offspring order, fold
what the episodes recorded into the policy state (es_ray.policies.state), log, checkpoint,
check the budgets (es_ray.runs.budget).
"""

from __future__ import annotations

import dataclasses
import math
import os
import socket
import threading
import time

import numpy as np
import ray

from es_ray.config import Config, to_dict
from es_ray.envs.behaviour import resolve as behaviour_name
from es_ray.errors import RunError
from es_ray.optimizers import make_optimizer
from es_ray.optimizers.lowrank import noise_of_config
from es_ray.optimizers.noise import Perturbation
from es_ray.optimizers.replica import ReplicaState, theta_checksum
from es_ray.play.kinds import kind_of
from es_ray.play.players import policy_facts
from es_ray.play.protocol import NodeTheta, Offspring, PolicyFacts, Score, Task
from es_ray.policies import state as policy_state
from es_ray.runs import checkpoint as ckpt
from es_ray.runs.budget import Budget, Progress
from es_ray.runs.checkpoint_writer import CheckpointWriter
from es_ray.runs.metrics import MetricsLog
from es_ray.runs.resume import Counters, resume_point
from es_ray.runs.rundir import RunDir, disk_writes, versions
from es_ray.runtime.noise_table import NoiseTableMaker, noise_seed
from es_ray.runtime.pool import Members, WorkerPool
from es_ray.runtime.resources import num_workers
from es_ray.runtime.store_free import Released, StoreGauge, inert
from es_ray.seeding import (
    BEHAVIOUR_EPISODE,
    EVAL_EPISODE,
    NOISE_INDICES,
    TRAIN_EPISODE,
    VALIDATION_EPISODE,
    episode_seed,
    episode_seeds,
    stream,
)


class Training:
    def __init__(
        self,
        config: Config,
        run_dir: str,
        resume: bool = False,
        table_from_caller=False,
        launched=None,
        spare_workers: list | None = None,
    ):
        """`table_from_caller`: the caller makes the noise table and hands its ref to `start`
        (es_ray.runtime.launch makes it while Ray starts); otherwise it is made here, beside
        the workers' start. `launched`: when the caller began and when Ray was up (time.time()),
        kept in run.json's `startup` with this run's own marks. `spare_workers`: workers kept
        from the driver's last run, which this one resets and uses (es_ray.runtime.kept)."""
        self.cfg, self.run = config, RunDir(run_dir)
        self.startup = {**(launched or {}), "driver": time.time()}  # what run.json's `startup` says
        self.events: list[str] = []  # lines for the user, handed over with the next metrics row
        self.start_point = resume_point(self.run, self.events.append) if resume else None
        counters = self.start_point.counters if self.start_point else Counters()

        # The slow parts of a start, side by side: the workers start, each a process of its own
        # (importing its libraries, making its environment), while the noise table is made (in a thread
        # here, or by the caller); the workers and the strategy get the table in `start`. One
        # pool: members 0 … n−1 train, member n (if any) plays θ_t, as the paper's one CPU does.
        self.counter_noise = config.noise.source == "counter"  # ε from counters: no table at all
        self.noise_table = None if table_from_caller or self.counter_noise else NoiseTableMaker(config)
        self.attached = False  # the workers have their noise (the table's ref, or their counters)
        n = self.num_workers = num_workers(config)
        self.eval_member = n if config.eval.episodes else None
        self.pool = WorkerPool(
            config, None, Members.training(config, n), self.events_append, spare_workers, config.workers.theta
        )
        self.chunk_size = chunk_size(config, n)

        # The policy's facts (PolicyFacts: θ_0, parameter shapes, the statistic it declares and a
        # new run's policy state, es_ray.policies.state): an objective's made here, a network's by
        # training worker 0 (it builds the network anyway; this process then needs no torch for a
        # torch network, 1.2 s of CPU and ~200 MB less per run), asked for now so that it makes
        # them, a VBN reference batch played maybe, as soon as its process is up, while the noise
        # table is still being made.
        self.fresh = self.start_point is None
        self.facts = policy_facts(config, self.fresh) if kind_of(config).facts_on_driver else None
        self.facts_ref = (
            None if self.facts is not None else self.pool.members[0].policy_facts.remote(self.fresh, config, 0)
        )
        self.policy_state = self.policy_state_ref = None

        self.noise_ref = self.opt = None  # the strategy comes with the noise table and the facts, in `start`
        # workers.theta: node: the node dispatchers hold θ and move it by each generation's step
        # plan; the driver's state is put only when a dispatcher is made (`_replica_state`)
        self.theta_at_node = config.workers.theta == "node"
        self._replica_put: tuple | None = None  # (generation, state's ref, search state's ref) of the last put
        self.store = StoreGauge()  # this node's object store: a θ put waits for the last one's room
        self.theta_t_released = inert()  # the last θ_t put, freed before the next is put
        self.behaviour = None
        self.behaviour_episodes = 0  # this generation's behaviour episodes (metrics' episodes)
        self.deal_s = 0.0  # this generation's time from its first offspring sent to its last score in
        self.rng = stream(config.seed, NOISE_INDICES)
        self.generation, self.frames, self.episodes = counters.generation, counters.frames, counters.episodes
        self.t_start = time.time() - counters.time_s

        # What a checkpoint of the last finished generation holds, kept apart from the state that
        # step() moves while a generation is in flight (the noise-index RNG, the elapsed time);
        # the lock makes save_interrupted wait for a generation that is being committed.
        self.commit_lock = threading.Lock()
        self.interrupted = False  # set by save_interrupted: no generation is committed after it
        self.committed_rng_state, self.committed_elapsed = None, counters.time_s
        self.budget = Budget(config.stop, config.checkpoint)
        mark_done = bool(self.start_point and self.start_point.mark_done)
        self.checkpoints = CheckpointWriter(run_dir, config.checkpoint, self.budget, mark_done)
        self.metrics = MetricsLog(self.run, config.run.tensorboard)

        self.started = False  # the workers start in the background: on a cluster they may wait for CPUs
        self.resumed_generation = counters.generation if self.start_point is not None else None

    def _attach(self, noise: list | None) -> None:
        """Hand the workers the one noise table (`noise` = [its ref] from the caller, or the
        table made here); with counter noise, no table: each worker makes its own ε."""
        if not self.counter_noise:
            if noise is None and self.noise_table is None:
                raise ValueError("this run's noise table comes from its caller: start(timeout, [ref])")
            self.noise_ref = noise[0] if noise is not None else self.noise_table.put()
            self.noise_table = None
        self.startup["noise_table"] = time.time()
        self.pool.attach([self.noise_ref])  # None with counter noise
        self.attached = True

    def _take_facts(self, facts: PolicyFacts) -> None:
        """The policy state the run starts from: a new run's, saved beside its metrics, or the
        resume point's; put once for the workers."""
        if self.start_point is not None:
            self.policy_state = self.start_point.policy_state
        else:
            self.policy_state = facts.fresh_state
            if self.policy_state:
                self.run.save_policy_state(self.policy_state)
        self.policy_state_ref = ray.put(self.policy_state) if self.policy_state else None
        self.startup["policy"] = time.time()

    def _make_strategy(self, theta0: Released) -> None:
        """The strategy at θ_0 (self.facts), reading the noise table that the workers map too,
        restored to the resume point if any; `theta0`: worker 0's stored θ_0, let go here."""
        facts = self.facts
        self._take_facts(facts)
        config = self.cfg
        table = noise_of_config(
            config, list(facts.param_shapes), None if self.counter_noise else ray.get(self.noise_ref)
        )
        self.opt = make_optimizer(config.optimizer, facts.theta0, table)
        # θ₀'s numbers are the strategy's θ now; with a large θ the copy mapped from the store
        # matters: let go of it (this frame's name too) before the replicas' state is put
        self.facts = facts = dataclasses.replace(facts, theta0=None)
        named = self.opt.behaviour  # novelty search names how behaviours are characterised
        self.behaviour = behaviour_name(named, config.env.id) if named else None
        if self.start_point is not None:
            self.start_point.restore(self.opt, self.rng)
        self.committed_rng_state = self.rng.bit_generator.state
        theta0.wait()  # the θ put next (the replicas' or θ_0's) takes the stored θ_0's place
        if self.theta_at_node:
            self.pool.hold_theta(self._replica_state)

    def _replica_state(self):
        """The refs of the driver's ReplicaState at this generation, less θ, and of its search
        state, whose mean is θ, put once however many dispatchers are made in it: a dispatcher
        keeps the search state as its node's θ_t until its first step, so the store holds θ
        once (and, on a cluster, a node's fetched copy beside the driver's until then)."""
        if self._replica_put is None or self._replica_put[0] != self.generation:
            search_ref = ray.put(self.opt.search_state())
            state = ReplicaState.of(self.opt, self.generation, self.facts.param_shapes).without_theta()
            self._replica_put = (self.generation, ray.put(state), search_ref)
        return self._replica_put[1:]

    def start(self, timeout: float | None, noise: list | None = None) -> int:
        """Wait up to `timeout` s for the workers to start; return how many are still pending.
        At 0 the run directory has been written and `step` may be called. `noise` = [the
        noise table's ref] when the caller makes it (given on the first call at least)."""
        if self.started:
            return 0
        if not self.attached:
            self._attach(noise)
        pending = self.pool.start(timeout)
        if pending:
            return pending
        if self.opt is None:
            theta0 = inert()
            if self.facts is None:  # worker 0 is up and has made them, or is finishing them
                stored = ray.get(self.facts_ref)
                self.facts, self.facts_ref = ray.get(stored), None
                theta0 = self.store.release(stored, self.facts.theta0.nbytes)  # worker 0's copy goes
                stored = None
            self._make_strategy(theta0)
        self.started = True
        self.startup["workers"] = time.time()
        infos = list(self.pool.infos)
        eval_info = infos.pop() if self.eval_member is not None else None
        config = self.cfg
        run_info = {
            "num_params": int(self.opt.theta.size),
            "versions": versions(),
            "driver_host": socket.gethostname(),
            "driver_pid": os.getpid(),  # the Driver actor's process (what an operator, or a test, may kill)
            "ray_nodes": len([nd for nd in ray.nodes() if nd["Alive"]]),
            "noise_table": (
                {"source": "counter", "seed": noise_seed(config), "bytes": 0}
                if self.counter_noise
                else {
                    "source": "table",
                    "size": config.noise.size,
                    "seed": noise_seed(config),
                    "bytes": config.noise.size * 4,
                }
            ),
            "policy_state": policy_state.describe(self.policy_state),
            "chunk_size": self.chunk_size or "decreasing",
            "workers": [i.record() for i in infos],
            "eval_worker": eval_info.record() if eval_info else None,
            "config": to_dict(config),
            "startup": self.startup,  # time.time() of each: launched, ray, driver, policy, noise_table, workers
        }
        with disk_writes(self.run.path):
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
        if self.theta_at_node:  # θ_t is on every node already: check it is the driver's
            self.pool.sync_theta(gen, theta_checksum(self.opt.theta), range(self.num_workers))
            self._replica_put = None  # every dispatcher holds what it needs of them: the driver lets go
            search_ref = NodeTheta(gen)
        else:
            self.theta_t_released.wait()  # θ_{t-1}'s room in the store is θ_t's
            search_ref = ray.put(search)  # θ_t (and its scale), once per generation, shared by every worker
        if not self._play_behaviours(gen, search_ref):
            return {"stop": "interrupted", "events": []}
        perturbations = self.opt.ask(self.rng)  # λ × (noise index, sign, parent)
        env_seeds = episode_seeds(seed, TRAIN_EPISODE, gen, range(len(perturbations)))
        offspring = [Offspring(k, p, s) for k, (p, s) in enumerate(zip(perturbations, env_seeds, strict=True))]

        self.pool.collect_pings(timeout=0)  # workers back from a restart take work this generation
        eval_ref = None  # meanwhile the evaluation worker plays θ_t itself (every eval.every generations)
        evaluates = self.eval_member is not None and gen % self.cfg.eval.every == 0
        if evaluates:
            theta_parent = self.opt.theta_parent  # which parent θ is, for strategies with several
            theta_t = tuple(
                Offspring(k, Perturbation(0, 0, theta_parent), episode_seed(seed, EVAL_EPISODE, gen, k))
                for k in range(self.cfg.eval.episodes)
            )
            held = self.pool.theta_ref(self.eval_member) if self.theta_at_node else search_ref
            task = Task(gen, held, theta_t, self.policy_state_ref, training=False)
            eval_ref = self.pool.submit(self.eval_member, task)

        t_deal = time.perf_counter()
        scores = self._play(gen, search_ref, offspring, training=True)
        self.deal_s = time.perf_counter() - t_deal  # the rest of the generation is the driver's own, serial
        validation = self._validate(gen, search_ref, perturbations, scores)
        evaluation = self.pool.result(eval_ref, self.eval_member)
        # θ_t's last refs go now, before the update: the store frees it while `tell` runs, and
        # θ_{t+1} waits for that (a bounded time) to take its place instead of growing the store
        # by a θ for the rest of the run (Ray frees an object some ms after its last ref).
        self.theta_t_released = self.store.release(search_ref, self.opt.theta.nbytes)
        search_ref = eval_ref = task = None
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
        repeats = self.opt.validation_episodes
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
        returns = np.array([s.ret for s in scores], dtype=np.float64)
        # An objective's candidates that raised or gave NaN: a strategy told NaN ranks it worst
        # (es_ray.optimizers.base.sanitize); the row counts them.
        failed = [s for s in scores if not math.isfinite(s.ret)]
        if failed and len(failed) == len(scores):  # nothing to learn from: stop before anything is committed
            raise CandidateError(
                f"generation {gen}: all {len(scores)} candidates failed, the first with: {failed[0].error}"
            )
        if failed:
            self.events.append(
                f"generation {gen}: {len(failed)} of {len(scores)} candidates failed and rank worst; "
                f"the first with: {failed[0].error}"
            )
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
            if self.theta_at_node:  # the dispatchers apply the same plan while the driver does
                plan = self.opt.plan(perturbations, returns, gen)
                self.pool.advance_theta(plan)
                step = self.opt.apply(plan)
            else:
                step = self.opt.tell(perturbations, returns, **told)
            # a strategy's step, or its norm where it stepped θ a block at a time (Canonical ES)
            step_norm = float(step) if np.ndim(step) == 0 else float(np.linalg.norm(step))
        state = policy_state.advance(self.facts.statistic, self.policy_state, scores)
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
            "failed": len(failed),
            "deal_s": round(self.deal_s, 6),
        }
        row["requests"], row["worker_requests"] = self.pool.take_requests()  # the driver's, and all to workers
        row["in_flight"] = self.pool.in_flight  # chunks a worker held at once (es_ray.runtime.dealing.Pace)
        self.behaviour_episodes = 0
        with disk_writes(self.run.path):  # a full disk stops the run; what was written stays valid
            self.metrics.add(row)
            mark_line = self.checkpoints.after_generation(self.generation, stop, progress, self._snapshot)
            if stop:
                self.run.save_theta(self.opt.theta)
                if self.policy_state:
                    self.run.save_policy_state(self.policy_state)
                self.metrics.close()
        if mark_line:
            self.events.append(mark_line)
        events, self.events = self.events, []
        return {**row, "stop": stop, "events": events, "budget": self.budget.fraction(progress)}

    def _validation_means(self, validation: list[Score]) -> list[float]:
        """The mean return of each validation candidate (its episodes are consecutive)."""
        repeats = self.opt.validation_episodes
        returns = np.array([s.ret for s in validation], dtype=np.float64).reshape(-1, repeats)
        return [float(r) for r in returns.mean(axis=1)]

    def _snapshot(self, mark: str | None = None) -> ckpt.Checkpoint:
        """The last finished generation, as a checkpoint holds it (call with the commit lock held,
        and write it before letting go: it holds the strategy's own arrays, not copies)."""
        return ckpt.Checkpoint(
            self.generation,
            self.frames,
            self.episodes,
            round(self.committed_elapsed, 3),
            self.opt.theta,
            self.opt.state_dict(),
            self.committed_rng_state,
            self.cfg,
            self.policy_state,
            mark,
        )

    def save_interrupted(self) -> tuple[int, str] | None:
        """Runs beside a step in flight (the run was interrupted): checkpoint the last finished
        generation unless its checkpoint exists already; return (generation, path), or None when
        the workers had not started yet (no run directory, nothing to resume)."""
        if not self.started:
            return None
        with self.commit_lock:
            self.interrupted = True  # a generation finishing after this point is not written anywhere
            existing = self.checkpoints.newest_is(self.generation)
            with disk_writes(self.run.path):
                path = existing or self.checkpoints.write(self._snapshot())
            return self.generation, str(path)

    def finish(self) -> str:
        """End the run after its last committed generation (a callback asked for it): its
        checkpoint (unless written already), theta.npy and the policy state; returns the path."""
        with self.commit_lock:
            self.interrupted = True  # nothing is committed after this
            with disk_writes(self.run.path):
                path = self.checkpoints.newest_is(self.generation) or self.checkpoints.write(self._snapshot())
                self.run.save_theta(self.opt.theta)
                if self.policy_state:
                    self.run.save_policy_state(self.policy_state)
                self.metrics.close()
        self.pool.kill()
        return str(path)

    def stop_reached(self) -> str | None:
        """The stop condition already met before any step (a resumed, finished run), if any."""
        if self.generation == 0:
            return None
        return self.budget.stop_reason(Progress(self.generation, self.frames, time.time() - self.t_start))

    def events_append(self, line: str) -> None:
        self.events.append(line)  # the pool's lines: self.events is swapped for a new list every step

    def close(self, keep_workers: bool = False) -> list:
        """End the run: its workers end, or with `keep_workers` the (cpus, Worker) pairs of
        those that are up are returned for the next run (es_ray.runtime.kept)."""
        self.metrics.close()
        if keep_workers:
            return self.pool.release()
        self.pool.kill()
        return []


class CandidateError(RunError):
    """Every candidate of a generation failed (an objective that raises or returns NaN each time)."""


def chunk_size(config: Config, num_workers: int) -> int | None:
    """Offspring per request: `workers.chunk_size`; in lockstep a worker's whole share at once
    (at least K), so that a slot whose episode ends takes the next offspring; otherwise None,
    chunks that shrink as the generation goes (es_ray.runtime.dealing.chunk_sizes)."""
    lam, slots = config.optimizer.params.lam, config.workers.lockstep
    lockstep_chunk = max(slots, math.ceil(lam / num_workers)) if slots > 1 else None
    return config.workers.chunk_size or lockstep_chunk
