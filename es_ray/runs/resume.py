"""Where a run starts: from nothing, or from the newest valid checkpoint of its directory.

Resuming restores everything a generation depends on (the strategy's state, the noise-index
RNG, the counters, the policy state) and cuts `metrics.jsonl` back to the checkpoint, so that
the generations after it are played and written again exactly as an uninterrupted run would.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from es_ray.runs import checkpoint as ckpt
from es_ray.runs.rundir import RunDir


class NothingToResume(RuntimeError):
    """`--resume` of a directory without a valid checkpoint."""


@dataclass(frozen=True)
class Counters:
    generation: int = 0  # generations finished: the next one to play
    frames: int = 0  # training frames so far (validation and behaviour episodes included)
    episodes: int = 0
    time_s: float = 0.0  # wall time the run has spent, across resumes


@dataclass(frozen=True)
class StartPoint:
    """A checkpoint as a run resumes from it."""

    counters: Counters
    optimizer: dict  # the strategy's state_dict
    rng_state: dict  # the noise-index generator's bit_generator.state
    policy_state: dict
    mark_done: bool  # the paper's "1 hour" checkpoint exists already

    def restore(self, optimizer, rng: np.random.Generator) -> None:
        optimizer.load_state_dict(self.optimizer)
        rng.bit_generator.state = self.rng_state


def resume_point(run: RunDir, warn) -> StartPoint:
    """The newest valid checkpoint of `run` (a damaged one is skipped with a line to `warn`),
    with `metrics.jsonl` cut back to it; `warn` also gets the line saying where it resumed."""
    resumed = ckpt.latest_valid(run.path, warn=warn)
    if resumed is None:
        raise NothingToResume(f"{run.path}: no valid checkpoint to resume from")
    run.truncate_metrics(resumed.generation)  # later rows are replayed identically
    warn(f"resumed from checkpoint gen_{resumed.generation:06d} ({resumed.frames:,} frames, {resumed.time_s:.0f} s)")
    return StartPoint(
        Counters(resumed.generation, resumed.frames, resumed.episodes, resumed.time_s),
        resumed.optimizer,
        resumed.rng_state,
        resumed.policy_state,
        mark_done=any(ckpt.is_marked(p) for p in ckpt.list_checkpoints(run.path)),
    )
