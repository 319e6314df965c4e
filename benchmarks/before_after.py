"""What the before/after benchmarks share: an earlier commit checked out into a temporary git
worktree, and the (working directory, environment) that runs each version with the same
interpreter and packages (PYTHONPATH pointing at the old checkout), in alternating order."""

from __future__ import annotations

import contextlib
import os
import subprocess
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@contextlib.contextmanager
def versions(before: str):
    """{"before": (cwd, env), "now": (cwd, env)} while the worktree of `before` exists, and a
    scratch folder for the runs' outputs."""
    with tempfile.TemporaryDirectory() as tmp:
        old = Path(tmp) / "before"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "-q", "--detach", str(old), before], check=True)
        try:
            yield (
                {
                    "before": (old, {**os.environ, "PYTHONPATH": str(old)}),
                    "now": (ROOT, {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}),
                },
                Path(tmp),
            )
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(old)], check=False)


def in_turns(pair: int) -> tuple[str, str]:
    """Which version goes first in pair `pair`: they alternate, so that drift hits both."""
    return ("before", "now") if pair % 2 == 0 else ("now", "before")
