"""The one error type of bad input, shared by the config, the registries and the plug-ins."""

from __future__ import annotations


class ConfigError(ValueError):
    """A bad configuration value, named by its dotted key; the CLI prints it as one line,
    `error: <key>: <problem> (allowed: <allowed>)`, and exits with status 2."""

    def __init__(self, key: str, problem: str, allowed: str):
        self.key, self.problem, self.allowed = key, problem, allowed
        super().__init__(f"{key}: {problem} (allowed: {allowed})")

    def __reduce__(self):  # picklable, so Ray can carry it back from a worker
        return ConfigError, (self.key, self.problem, self.allowed)
