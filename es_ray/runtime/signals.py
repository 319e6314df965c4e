"""SIGINT and SIGTERM: a run stops with a checkpoint of its last finished generation.

`catch_signals` makes both raise `Interrupted`, a KeyboardInterrupt, so that no `except
Exception` on the way (Ray's start-up logs and goes on past one) swallows the user's Ctrl-C, and
so that Ray's own check for signals inside `ray.get` lets it through: that check knows only
KeyboardInterrupt (any other exception leaves a SystemError) and answers with a KeyboardInterrupt
of its own, which `SignalCatch.interrupted` turns back into the signal that arrived.
While Ray starts (`deferred_signals`, around `ray.init`) a signal is only recorded: raised in
the middle of Ray's start-up it would leave Ray's processes half made; it
is raised as soon as `ray.init` returns, where the caller shuts that Ray down again.
"""

from __future__ import annotations

import os
import signal
import threading
from contextlib import contextmanager

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived; `exit_code` is 130 or 143, `resume_line` what to tell the user
    (None where the run's checkpoint was not asked for: its directory says what there is)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.exit_code = 128 + signum
        self.resume_line: str | None = None


class SignalCatch:
    """The handler `catch_signals` installs: raises `Interrupted` and remembers which signal came."""

    def __init__(self) -> None:
        self.seen: int | None = None

    def __call__(self, signum, frame):
        # A second signal while the checkpoint is being written is ignored, so that it completes.
        for s in SIGNALS:
            signal.signal(s, signal.SIG_IGN)
        self.seen = signum
        raise Interrupted(signum)

    def interrupted(self, stop: KeyboardInterrupt) -> KeyboardInterrupt:
        """`stop` as the `Interrupted` of the signal this handler saw: `ray.get` replaces the
        handler's exception by a plain KeyboardInterrupt. A Ctrl-C this handler never saw (Python's
        own handler was in place) stays what it is."""
        if isinstance(stop, Interrupted) or self.seen is None:
            return stop
        return Interrupted(self.seen)


def catch_signals() -> SignalCatch:
    """SIGINT and SIGTERM raise `Interrupted` (after ray.init, which installs its own SIGTERM handler)."""
    catch = SignalCatch()
    for s in SIGNALS:
        signal.signal(s, catch)
    return catch


@contextmanager
def deferred_signals():
    """SIGINT and SIGTERM recorded, not acted on, inside the block; on the way out the handlers
    are back as they were and the first signal recorded goes to its handler then (raising
    `Interrupted` or KeyboardInterrupt). Outside the main thread, where Python runs no signal
    handler, nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    seen: list[int] = []
    before = {s: signal.signal(s, lambda signum, frame: seen.append(signum)) for s in SIGNALS}
    try:
        yield
    finally:
        for s, handler in before.items():
            signal.signal(s, handler)
        if seen:
            handler = before[seen[0]]
            if callable(handler):
                handler(seen[0], None)
            elif handler == signal.SIG_DFL:
                os.kill(os.getpid(), seen[0])
