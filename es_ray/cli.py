"""What every command shares: one-line errors and exit status 2 for bad input."""

from __future__ import annotations

import argparse
import sys
from typing import NoReturn


def fail(exc: Exception) -> int:
    print(f"error: {exc}", file=sys.stderr)
    return 2


class ArgParser(argparse.ArgumentParser):
    """argparse, but a usage error is one `error:` line (no usage dump), exit status 2."""

    def error(self, message: str) -> NoReturn:
        print(f"error: {message} (see {self.prog} --help)", file=sys.stderr)
        sys.exit(2)
