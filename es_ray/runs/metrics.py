"""A run's log of committed generations: one row each in `metrics.jsonl` and the same numbers
as TensorBoard scalars beside it."""

from __future__ import annotations

from es_ray.runs.rundir import RunDir
from es_ray.runs.tensorboard import ScalarLog


class MetricsLog:
    def __init__(self, run: RunDir):
        self.run, self.scalars = run, ScalarLog(run.path)

    def add(self, row: dict) -> None:
        self.run.append_metrics(row)
        self.scalars.add(row)

    def close(self) -> None:
        self.scalars.close()
