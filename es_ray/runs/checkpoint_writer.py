"""When a run writes a checkpoint, and which it keeps: every `checkpoint.every` generations,
at the stop, and once at the paper's "1 hour" mark (2 h or 1 billion frames, whichever comes
first), which is never pruned."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from es_ray.config import CheckpointConfig
from es_ray.runs import checkpoint as ckpt
from es_ray.runs.budget import Budget, Progress

PAPER_MARK = "paper 1-hour mark (2 h / 1B frames)"


class CheckpointWriter:
    def __init__(self, run_path: str | Path, cfg: CheckpointConfig, budget: Budget, mark_done: bool):
        self.run_path, self.cfg, self.budget = Path(run_path), cfg, budget
        self.mark_done = mark_done  # the mark's checkpoint exists (a resumed run): not written twice

    def after_generation(
        self, generation: int, stop: str | None, progress: Progress, snapshot: Callable[[str | None], ckpt.Checkpoint]
    ) -> str | None:
        """Write `snapshot(mark)` if one is due after `generation` finished generations and prune
        the old ones; return a line to report when this checkpoint is the paper's mark."""
        mark = None
        if not self.mark_done and self.budget.at_mark(progress):
            mark, self.mark_done = PAPER_MARK, True
        every = self.cfg.every
        if not (stop or mark or (every is not None and generation % every == 0)):
            return None
        path = self.write(snapshot(mark))
        ckpt.prune(self.run_path, self.cfg.keep)
        if mark:
            return (
                f"checkpoint {path.name} marks the paper's '1 hour' solution "
                f"(2 h or 1 billion frames, whichever came first)"
            )
        return None

    def write(self, checkpoint: ckpt.Checkpoint) -> Path:
        return ckpt.save(self.run_path, checkpoint)

    def newest_is(self, generation: int) -> Path | None:
        """The newest checkpoint, if it is that of `generation`."""
        newest = ckpt.list_checkpoints(self.run_path)
        return newest[-1] if newest and newest[-1].name == f"gen_{generation:06d}" else None
