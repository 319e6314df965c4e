"""What every command shares: one-line errors and exit status 2 for bad input."""

from __future__ import annotations

import argparse
import sys
from typing import NoReturn


def connect_ray(address: str | None) -> bool:
    """Join the cluster at `address`, or start Ray on this machine (no dashboard) when None.
    Returns whether this call connected, so the caller knows to `ray.shutdown()` afterwards."""
    import logging

    import ray

    if ray.is_initialized():
        return False
    if address is None:
        ray.init(include_dashboard=False, logging_level=logging.WARNING)
    else:
        ray.init(address=address, logging_level=logging.WARNING)
    return True


def fail(exc: Exception) -> int:
    print(f"error: {exc}", file=sys.stderr)
    return 2


class ArgParser(argparse.ArgumentParser):
    """argparse, but a usage error is one `error:` line (no usage dump), exit status 2."""

    def error(self, message: str) -> NoReturn:
        print(f"error: {message} (see {self.prog} --help)", file=sys.stderr)
        sys.exit(2)
