"""What the tests share: one local Ray for the whole test run, a check at the end that no
process the tests started (a Ray instance, an actor, a subprocess) is left behind, and the fast
tier's guard: a test marked `unit` (`python -m pytest -m unit`) fails if it starts Ray, a
subprocess or an Atari emulator."""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
import time
from pathlib import Path

import psutil
import pytest

# Every process started by this test run inherits this variable (subprocesses, Ray's daemons and
# workers, and their orphans after a SIGKILL), which is how the end-of-run check finds them.
RUN_MARK = "ES_RAY_TEST_RUN"
# ray.shutdown() returns before all of its processes have exited: they get this long to go.
LEFTOVER_GRACE_S = float(os.environ.get("ES_RAY_TEST_LEFTOVER_GRACE_S", "30"))


class SharedRay:
    """A local Ray started on first use and kept for the rest of the run (starting one costs
    seconds), with 4 logical CPUs so that tests can run 3 training workers and an evaluation
    worker on a 2-core machine. A test that needs no Ray running (it starts a cluster of its
    own) stops it; the next test that asks for it starts it again.

    `actors` (an es_ray.KeptActors) holds the driver and workers of the last run of a test that
    asked for `kept_actors`, for the runs of the next such test; any other test ends them first,
    so that it finds all the CPUs free."""

    def __init__(self):
        from es_ray.runtime.kept import KeptActors

        self.actors = KeptActors()

    def start(self):
        import ray

        if not ray.is_initialized():
            # "local": never the Ray of another test process or of a test's own cluster
            ray.init(address="local", num_cpus=4, include_dashboard=False, logging_level=logging.WARNING)
        return ray

    def stop(self) -> None:
        import ray

        self.actors.end()
        if ray.is_initialized():
            ray.shutdown()


@pytest.fixture(scope="session")
def shared_ray():
    holder = SharedRay()
    yield holder
    holder.stop()


@pytest.fixture
def ray_local(shared_ray):
    """The test run's local Ray (the `ray` module, initialised), with all its CPUs free."""
    shared_ray.actors.end()
    return shared_ray.start()


@pytest.fixture
def kept_actors(shared_ray):
    """An es_ray.KeptActors for the runs of a test (`actors=` of es_ray.train and run_training)
    on the test run's Ray: each run starts on the driver and workers of the last one, of this
    test or of the last test that asked for them, instead of new processes (each 1.5–2 s of CPU).
    tests/test_kept_actors.py checks that such runs are the ones new actors give."""
    shared_ray.start()
    return shared_ray.actors


@pytest.fixture
def no_ray(shared_ray):
    """No Ray initialised in this process: for tests that start their own cluster."""
    shared_ray.stop()


@pytest.fixture
def ray_tmpdir():
    """A RAY_TMPDIR that does not exist yet, for a command that must not start Ray: one that did
    would make it. Short (under /tmp), so that such a Ray starts and the test fails on the
    folder's existence, not on the length of its socket paths."""
    root = Path(tempfile.mkdtemp(prefix="es_ray_", dir="/tmp"))
    yield root / "ray"
    shutil.rmtree(root, ignore_errors=True)


class NotInTheFastTier(RuntimeError):
    """A `unit` test reached what the fast tier leaves out."""


def _refuse(what: str):
    def refused(*args, **kwargs):
        raise NotInTheFastTier(f"a test marked unit {what}: drop the mark, or the call")

    return refused


@pytest.fixture(autouse=True)
def fast_tier_guard(request, monkeypatch):
    """For a test marked `unit`: starting Ray, a subprocess or an ALE emulator raises."""
    if request.node.get_closest_marker("unit") is None:
        yield
        return
    import subprocess

    import ale_py
    import ray

    monkeypatch.setattr(ray, "init", _refuse("starts Ray"))
    monkeypatch.setattr(subprocess.Popen, "__init__", _refuse("starts a subprocess"))
    monkeypatch.setattr(ale_py.ALEInterface, "loadROM", _refuse("loads an Atari ROM"))
    yield


def pytest_configure(config):
    if not hasattr(config, "workerinput"):  # the controller (or a plain run) marks the whole run
        os.environ.setdefault(RUN_MARK, f"{os.getpid()}-{time.time_ns()}")


def _leftovers() -> list[psutil.Process]:
    mark, me = os.environ.get(RUN_MARK), os.getpid()
    found = []
    for proc in psutil.process_iter(["pid", "name"]):
        if proc.pid == me:
            continue
        try:
            if proc.environ().get(RUN_MARK) == mark:
                found.append(proc)
        except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
            continue
    return found


def pytest_sessionfinish(session, exitstatus):
    """Fail the run if a process it started outlives it (after a grace period); end those."""
    if hasattr(session.config, "workerinput") or not os.environ.get(RUN_MARK):
        return  # only the controller checks, once every worker has gone
    deadline = time.time() + LEFTOVER_GRACE_S
    left = _leftovers()
    if not left:  # once more: a process started just before the end may not show its environment yet
        time.sleep(0.5)
        left = _leftovers()
    while left and time.time() < deadline:
        time.sleep(0.5)
        left = _leftovers()
    if not left:
        return
    lines = []
    for proc in left:
        try:
            lines.append(f"  pid {proc.pid}: {' '.join(proc.cmdline())[:160]}")
            proc.kill()  # started by this run: ours to end
        except psutil.Error:
            pass
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    text = f"{len(left)} process(es) started by the tests outlived them:\n" + "\n".join(lines)
    if reporter is not None:
        reporter.write_line(f"error: {text}", red=True)
    session.exitstatus = pytest.ExitCode.TESTS_FAILED
