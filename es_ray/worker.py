"""The Ray worker actor: a persistent `Evaluator` serving chunks of offspring."""
from __future__ import annotations

import os

import numpy as np
import ray

from .config import Config
from .protocol import Task, TaskResult, WorkerInfo
from .rollout import Evaluator


@ray.remote(num_cpus=1, max_restarts=-1)
class Worker:
    def __init__(self, config: Config, refs: list, index: int):
        # refs = [noise table, VBN reference batch or None], inside a list so Ray hands them
        # over unresolved; ray.get then maps them read-only from this node's object store
        # (zero-copy, one copy per node).
        self.index = index
        noise_ref, reference_ref = refs
        reference = ray.get(reference_ref) if reference_ref is not None else None
        self.evaluator = Evaluator(config, ray.get(noise_ref) if noise_ref is not None else None, reference)
        self._theta_generation, self._theta = None, None

    def info(self) -> WorkerInfo:
        return WorkerInfo(self.index, ray.get_runtime_context().get_node_id(), os.getpid())

    def _theta_for(self, task: Task) -> np.ndarray:
        if self._theta_generation != task.generation:  # fetch θ_t once per generation
            self._theta, self._theta_generation = ray.get(task.theta), task.generation
        return self._theta

    def evaluate(self, task: Task) -> TaskResult:
        theta = self._theta_for(task)
        scores = tuple(self.evaluator.score(theta, task.sigma, o) for o in task.offspring)
        return TaskResult(task.generation, self.index, scores)

    def noise_table_flags(self) -> dict:
        t = self.evaluator.noise.table
        return {"writeable": bool(t.flags.writeable), "owndata": bool(t.flags.owndata), "size": int(t.size)}
