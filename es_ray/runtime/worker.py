"""The Ray worker actor: a persistent `Evaluator` serving chunks of offspring."""

from __future__ import annotations

import dataclasses
import os
import time

import ray

from es_ray.config import Config
from es_ray.play.players import make_evaluator, policy_facts
from es_ray.play.protocol import Task, TaskResult, WorkerInfo
from es_ray.play.timings import Timings


class NotAttached(RuntimeError):
    """The worker was restarted by Ray and has not been given the shared arrays again."""


# `heartbeat` runs on a thread of its own, beside the episode being played (es_ray.runtime.liveness)
@ray.remote(num_cpus=1, max_restarts=-1, concurrency_groups={"heartbeat": 1})
class Worker:
    """Holds one environment and one network for its whole life; `attach` hands it the noise
    table. It comes by a method call, not the constructor, so that Ray can restart the actor
    without keeping constructor arguments in the object store; the driver attaches a restarted
    worker again before it gets work. The search state (each generation) and the policy state
    (each time it changes) come as ObjectRefs inside the tasks: the search state mapped for the
    task only, the policy state installed once per change."""

    def __init__(self, config: Config, index: int):
        self.config, self.index = config, index
        self.evaluator = None  # an es_ray.play.players evaluator, made on attach
        self.numerics = None  # its numeric fingerprint (es_ray.play.numerics), made with it
        self._policy_state_id = None  # the ObjectRef id of the policy state installed
        self._timings_since = time.perf_counter()

    def reset(self, config: Config, index: int) -> None:
        """Become a new worker of another run (es_ray.runtime.kept): everything the last run
        gave it goes (environment, network, noise table, policy state), as if it were made now."""
        if self.evaluator is not None:
            try:
                self.evaluator.close()
            except Exception:  # an environment that fails to close must not stop the next run
                pass
        self.__init__(config, index)

    def attach(self, refs: list, config: Config | None = None, index: int | None = None) -> WorkerInfo:
        # refs = [noise table or None], inside a list so Ray hands it over unresolved; ray.get
        # maps it read-only from this node's object store (zero-copy, one copy per node).
        # The environment and the network first: at a run's start the table may still be being
        # made (es_ray.runtime.noise_table), and this overlaps with it. `config` and `index`:
        # the run's, for a worker that Ray restarted with the arguments it was made with, which
        # are another run's when it was kept from one.
        if config is not None and (config, index) != (self.config, self.index):
            self.reset(config, index)
        (noise_ref,) = refs
        if self.evaluator is None:
            self.evaluator = make_evaluator(self.config, None)
            self.numerics = self.evaluator.numerics()
        if noise_ref is not None and self.evaluator.noise is None:
            self.evaluator.use_noise_table(ray.get(noise_ref))
        return self.info()

    def policy_facts(self, fresh: bool, config: Config, index: int) -> ray.ObjectRef:
        """A reference to the run's θ₀, parameter shapes, statistic and (`fresh`) first policy
        state (a PolicyFacts), for the driver, which imports no torch (es_ray.runtime.training).
        `config`, `index`: the run's, as for `attach` (a worker that Ray restarted holds the
        arguments it was made with)."""
        if (config, index) != (self.config, self.index):
            self.reset(config, index)
        # put here, and a reference returned: θ₀ (a language model's whole size) crosses to the
        # driver through the store, never as a return value copied through this process's memory
        return ray.put(policy_facts(self.config, fresh))

    @ray.method(concurrency_group="heartbeat")
    def heartbeat(self) -> float:
        """A sign of life, answered while an episode plays (es_ray.runtime.liveness): a process
        that cannot answer this (stopped, or stuck holding the GIL) is restarted."""
        return time.time()

    def info(self) -> WorkerInfo:
        return WorkerInfo(self.index, ray.get_runtime_context().get_node_id(), os.getpid(), self.numerics)

    def _install_policy_state(self, task: Task) -> None:
        if task.policy_state is not None and task.policy_state.hex() != self._policy_state_id:
            self.evaluator.set_state(ray.get(task.policy_state))
            self._policy_state_id = task.policy_state.hex()

    def evaluate(self, task: Task) -> TaskResult:
        if self.evaluator is None:
            raise NotAttached(f"worker {self.index} restarted and has no noise table yet")
        # The search state is mapped from the object store (zero-copy) for this task only and let
        # go with it: a worker that kept it would pin that generation's θ_t (128.7 MiB for the GA's
        # 20 parents on the Nature network) until its next task, which for the evaluation worker
        # comes only every eval.every generations (benchmarks/object_store_soak.py).
        t0 = time.perf_counter()
        search = ray.get(task.search)
        self._install_policy_state(task)
        scores = tuple(self.evaluator.play_chunk(search, task.offspring, task.training, task.behaviour))
        del search
        return TaskResult(task.generation, self.index, scores, time.perf_counter() - t0)

    def take_timings(self) -> dict:
        """The evaluator's `Timings` since the last call, plus the wall time they cover (the
        difference is time spent waiting for work or in Ray), then start counting afresh."""
        now, t = time.perf_counter(), self.evaluator.timings
        out = {**dataclasses.asdict(t), "busy": t.busy(), "wall": now - self._timings_since}
        self.evaluator.timings = Timings()
        if self.evaluator.lockstep is not None:  # where a lockstep step's time went
            out["lockstep"] = self.evaluator.lockstep.take_timings()
        self._timings_since = now
        return out

    def modules(self) -> list[str]:
        """The modules imported in this process (a test checks that a numpy MLP's has no torch)."""
        import sys

        return sorted(sys.modules)

    def noise_table_flags(self) -> dict:
        t = self.evaluator.noise.table
        return {"writeable": bool(t.flags.writeable), "owndata": bool(t.flags.owndata), "size": int(t.size)}
