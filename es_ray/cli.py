"""What every command shares: one-line errors and exit status 2 for bad input."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import NoReturn

import yaml

from es_ray.errors import ConfigError


def fail(exc: Exception) -> int:
    print(f"error: {exc}", file=sys.stderr)
    return 2


class ArgParser(argparse.ArgumentParser):
    """argparse, but a usage error is one `error:` line (no usage dump), exit status 2."""

    def error(self, message: str) -> NoReturn:
        print(f"error: {message} (see {self.prog} --help)", file=sys.stderr)
        sys.exit(2)


def read_runtime_env(path: str) -> dict:
    """The mapping in a --runtime-env FILE (YAML, or JSON, which YAML reads)."""
    p = Path(path)
    allowed = "a YAML or JSON file holding Ray's runtime_env mapping (working_dir, py_modules, pip, env_vars)"
    if not p.is_file():
        raise ConfigError("--runtime-env", f"no such file {path!r}", allowed)
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError:
        raise ConfigError("--runtime-env", f"cannot parse {path!r}", allowed) from None
    if not isinstance(data, dict):
        raise ConfigError("--runtime-env", f"{path!r} does not hold a mapping", allowed)
    return data
