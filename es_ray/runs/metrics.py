"""A run's log of committed generations: one row each in `metrics.jsonl` and, where
`run.tensorboard` asks for them, the same numbers as TensorBoard scalars beside it."""

from __future__ import annotations

import importlib.util

from es_ray.runs.rundir import RunDir
from es_ray.runs.tensorboard import ScalarLog


class MetricsLog:
    def __init__(self, run: RunDir, tensorboard: bool | None = None):
        """`tensorboard`: run.tensorboard (None: when tensorboardX, the [analysis] extra, is there)."""
        write_scalars = importlib.util.find_spec("tensorboardX") is not None if tensorboard is None else tensorboard
        self.run, self.scalars = run, ScalarLog(run.path) if write_scalars else None

    def add(self, row: dict) -> None:
        self.run.append_metrics(row)
        if self.scalars is not None:
            self.scalars.add(row)

    def close(self) -> None:
        if self.scalars is not None:
            self.scalars.close()


def format_row(m: dict) -> str:
    """The one line a command prints for a committed generation (ETA from the budget's fraction)."""
    line = (
        f"gen {m['generation']:4d} | frames {m['frames']:>11,d} | {m['gen_fps']:8,.0f} f/s | "
        f"train mean {m['train_mean']:9.2f} max {m['train_max']:9.2f} | eval {m['eval_return']:9.2f} | "
        f"σ {m['sigma']:.4g} | {m['time_s']:7.1f} s"
    )
    if m.get("failed"):
        line += f" | {m['failed']} failed"
    budget = m.get("budget")
    if budget and 0 < budget < 1 and not m["stop"]:
        line += f" | ETA {m['time_s'] * (1 - budget) / budget:6.0f} s"
    return line
