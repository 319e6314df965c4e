"""The test run's own hygiene (tests/conftest.py): a process that a test leaves behind fails the
whole run, and is ended."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import psutil
from conftest import RUN_MARK

pytest_plugins = ["pytester"]

LEAKY_TEST = """
import subprocess, sys

def test_leaves_a_process_behind(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(300)"], start_new_session=True)
    (tmp_path.parent.parent / "leaked.pid").write_text(str(proc.pid))
"""

TIDY_TEST = """
import subprocess, sys

def test_waits_for_its_process():
    subprocess.run([sys.executable, "-c", "pass"], check=True)
"""


def _inner_run(pytester, monkeypatch, source: str):
    shutil.copy(Path(__file__).with_name("conftest.py"), pytester.path / "conftest.py")
    pytester.makepyfile(test_inner=source)
    # A mark of its own, so that the inner run's check never counts this run's processes.
    monkeypatch.setenv(RUN_MARK, f"inner-{time.time_ns()}")
    monkeypatch.setenv("ES_RAY_TEST_LEFTOVER_GRACE_S", "1")
    return pytester.runpytest_subprocess("-q", "-p", "no:cacheprovider", f"--basetemp={pytester.path / 'tmp'}")


def test_a_leftover_process_fails_the_run_and_is_ended(pytester, monkeypatch):
    result = _inner_run(pytester, monkeypatch, LEAKY_TEST)
    assert result.ret == 1, result.stdout.str()
    result.stdout.fnmatch_lines(["*error: 1 process(es) started by the tests outlived them*", "*1 passed*"])
    pid = int((pytester.path / "leaked.pid").read_text())
    deadline = time.time() + 10
    while psutil.pid_exists(pid) and psutil.Process(pid).status() != psutil.STATUS_ZOMBIE and time.time() < deadline:
        time.sleep(0.1)
    assert not psutil.pid_exists(pid) or psutil.Process(pid).status() == psutil.STATUS_ZOMBIE


def test_a_tidy_run_passes(pytester, monkeypatch):
    result = _inner_run(pytester, monkeypatch, TIDY_TEST)
    assert result.ret == 0, result.stdout.str()
    result.stdout.fnmatch_lines(["*1 passed*"])
