"""The optional parts of the install (pyproject.toml's extras) and the one line that names a
missing one. The core install trains a numpy objective or a gymnasium control task; Atari,
MuJoCo, the analysis commands and language models each need their extra, and a config or
command that needs a missing one stops before Ray starts, naming what to install."""

from __future__ import annotations

import importlib.util

from es_ray.errors import ConfigError

# extra → the modules it installs that es_ray imports (found without importing them)
EXTRAS: dict[str, tuple[str, ...]] = {
    "atari": ("ale_py",),
    "mujoco": ("mujoco",),
    "analysis": ("rliable", "matplotlib", "tensorboardX"),
    "llm": ("transformers",),
    "rl": ("trl",),
    "tracking": ("mlflow", "wandb"),
}


def missing_modules(extra: str, modules: tuple[str, ...] | None = None) -> list[str]:
    """The modules of `extra` (those of `modules` only, where given) that this Python cannot import."""
    return [module for module in modules or EXTRAS[extra] if not _findable(module)]


def _findable(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # a finder that refuses the name, a module without a spec
        return False


class MissingExtra(ConfigError):
    """A config or command needs an extra this install lacks: one line, naming the extra and
    the pip line that installs it (exit status 2, as any bad input)."""

    def __init__(self, key: str, needed_by: str, extra: str):
        self.extra, self.needed_by = extra, needed_by
        super().__init__(key, f"{needed_by} needs the [{extra}] extra", f"pip install 'es_ray[{extra}]'")
        self.args = (f"{key}: {needed_by} needs the [{extra}] extra, not installed: pip install 'es_ray[{extra}]'",)

    def __str__(self) -> str:
        return self.args[0]

    def __reduce__(self):
        return MissingExtra, (self.key, self.needed_by, self.extra)


def require(extra: str, key: str, needed_by: str, modules: tuple[str, ...] | None = None) -> None:
    """Raise MissingExtra on `key` unless `extra` is installed (of it, `modules` where the
    feature needs only those); `needed_by` says what the config or command asked for."""
    if missing_modules(extra, modules):
        raise MissingExtra(key, needed_by, extra)
