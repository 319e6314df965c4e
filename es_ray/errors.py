"""The two kinds of error a user acts on: bad input (`ConfigError`, exit status 2, before Ray
starts) and a run that had to stop (`RunError`, exit status 1, its checkpoints kept)."""

from __future__ import annotations


class ConfigError(ValueError):
    """A bad configuration value, named by its dotted key; the CLI prints it as one line,
    `error: <key>: <problem> (allowed: <allowed>)`, and exits with status 2."""

    def __init__(self, key: str, problem: str, allowed: str):
        self.key, self.problem, self.allowed = key, problem, allowed
        super().__init__(f"{key}: {problem} (allowed: {allowed})")

    def __reduce__(self):  # picklable, so Ray can carry it back from a worker
        return ConfigError, (self.key, self.problem, self.allowed)


class RunError(RuntimeError):
    """A run stopped for a reason the user can act on (a full disk, an environment that keeps
    raising, an objective that fails on every candidate); the message is one line. Raised on
    the driver, it reaches `es_ray.train` as itself, not wrapped in Ray's RayTaskError."""
