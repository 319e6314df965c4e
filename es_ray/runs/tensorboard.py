"""TensorBoard scalars next to metrics.jsonl (tensorboardX: no TensorFlow needed)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

SCALARS = ("train_mean", "train_max", "train_min", "eval_return", "sigma", "theta_norm", "step_norm", "gen_fps")


def summary_writer_class():
    """tensorboardX's SummaryWriter. tensorboardX imports torch when it can (to accept tensors);
    the driver writes floats only and otherwise imports no torch (1.2 s of CPU and ~200 MB per
    run), so torch is hidden while tensorboardX is first imported, unless it is there already."""
    if "tensorboardX" in sys.modules or "torch" in sys.modules:
        from tensorboardX import SummaryWriter

        return SummaryWriter
    sys.modules["torch"] = None  # meanwhile `import torch` raises ImportError, which tensorboardX expects
    try:
        from tensorboardX import SummaryWriter
    finally:
        del sys.modules["torch"]
    return SummaryWriter


class ScalarLog:
    def __init__(self, run_dir: str | Path):
        SummaryWriter = summary_writer_class()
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
