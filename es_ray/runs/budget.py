"""A run's budgets: when it stops, how much of its nearest budget is spent, and when it reaches
the paper's early-comparison point (its "1 hour" solutions: 2 hours or 1 billion frames)."""

from __future__ import annotations

from dataclasses import dataclass

from es_ray.config import CheckpointConfig, StopConfig


@dataclass(frozen=True)
class Progress:
    generations: int  # finished
    frames: int  # training frames so far
    elapsed: float  # wall seconds, over every resume


@dataclass(frozen=True)
class Budget:
    stop: StopConfig
    checkpoint: CheckpointConfig

    def stop_reason(self, p: Progress, eval_return: float = float("nan")) -> str | None:
        """The first stop condition met (eval_return first: θ_t reached the target), or None."""
        s = self.stop
        if s.eval_return is not None and eval_return >= s.eval_return:
            return "eval_return"
        if s.generations is not None and p.generations >= s.generations:
            return "generations"
        if s.frames is not None and p.frames >= s.frames:
            return "frames"
        if s.time_s is not None and p.elapsed >= s.time_s:
            return "time_s"
        return None

    def fraction(self, p: Progress) -> float | None:
        """Share of the nearest stop budget used so far, for the console's ETA."""
        s, fractions = self.stop, []
        if s.generations is not None:
            fractions.append(p.generations / s.generations)
        if s.frames is not None:
            fractions.append(p.frames / s.frames)
        if s.time_s is not None:
            fractions.append(p.elapsed / s.time_s)
        return max(fractions) if fractions else None

    def at_mark(self, p: Progress) -> bool:
        """Whether the paper's early mark has been reached (whichever of its two comes first)."""
        k = self.checkpoint
        return (k.mark_frames is not None and p.frames >= k.mark_frames) or (
            k.mark_time_s is not None and p.elapsed >= k.mark_time_s
        )
