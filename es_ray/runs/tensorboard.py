"""TensorBoard scalars next to metrics.jsonl (tensorboardX: no TensorFlow needed)."""

from __future__ import annotations

import math
from pathlib import Path

SCALARS = ("train_mean", "train_max", "train_min", "eval_return", "sigma", "theta_norm", "step_norm", "gen_fps")


class ScalarLog:
    def __init__(self, run_dir: str | Path):
        from tensorboardX import SummaryWriter

        self.writer = SummaryWriter(str(Path(run_dir) / "tensorboard"), flush_secs=10)

    def add(self, row: dict) -> None:
        for key in SCALARS:
            value = row.get(key)
            if value is not None and math.isfinite(value):
                # x axis: training frames, as in the paper's curves
                self.writer.add_scalar(f"es/{key}", value, global_step=row["frames"], walltime=None)
        self.writer.add_scalar("es/generation", row["generation"], global_step=row["frames"])

    def close(self) -> None:
        self.writer.flush()
        self.writer.close()
