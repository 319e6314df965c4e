"""Where the test suite's CPU goes: a pytest plugin that charges every process a test process
started (its subprocesses, the Ray instances it started, their daemons and actors) to the test
that was running at the time, by process kind.

    PYTHONPATH=benchmarks python -m pytest -q -p suite_cpu         # writes suite-cpu/<worker>.jsonl
    python benchmarks/suite_cpu.py suite-cpu                       # the report

Each test process (an xdist worker, or the one process of `-n 0`) samples /proc every 0.25 s
from a thread of its own. It puts its name in SUITE_CPU_TAG, and a process is its if it carries
that tag (every child inherits it: Ray's daemons and workers take the environment of the
process that started Ray). A process's kind is read from its command line, again while it is still booting: a Ray
worker starts as `default_worker.py`, shows `ray::IDLE` until it takes an actor, then the actor's
class (`ray::Worker`, `ray::Driver`). What a process spends after its last sample is not seen
(at most 0.25 s of CPU each), and the sampling itself costs the test process a little CPU, so
use it to see where CPU goes, not to time the suite. Every 2 s it also looks for torch's library
in the memory maps of the actors and commands that have not loaded it yet, and counts those that
have (one that loads it less than 2 s before it ends is missed).
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from collections import Counter
from pathlib import Path

SAMPLE_S = 0.25
TAG = "SUITE_CPU_TAG"
OUT_DIR = Path(os.environ.get("SUITE_CPU_DIR", "suite-cpu"))
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")
# The first of these that a command line contains names the process's kind.
KINDS = (
    "ray::Driver",
    "ray::Worker",
    "ray::ImplicitFunc",  # a Tune trial
    "ray::IDLE",
    "ray::",
    "default_worker",
    "log_monitor",
    "dashboard/agent",
    "runtime_env",
    "dashboard.py",
    "monitor.py",
    "gcs_server",
    "raylet",
    "es_ray.run",
    "es_ray.tune",
    "es_ray.evaluate",
    "es_ray.bench",
    "pip",
    "python",
)
BOOTING = ("?", "default_worker", "ray::IDLE", "python")  # kinds that may still change
TORCH_EVERY = 8  # samples between looks for torch in the memory maps of the processes without it
TORCH_LIBRARY = b"libtorch_cpu"


def kind_of(command: str) -> str:
    return next((k for k in KINDS if k in command), "other")


class Sampler:
    """The CPU seconds of this worker's processes, by (test, kind), and the processes first seen
    during each test."""

    def __init__(self, worker: str):
        os.environ[TAG] = worker  # inherited by every process this one starts from now on
        self.tag = f"{TAG}={worker}\0".encode()
        self.me = os.getpid()
        self.test = "<collection>"
        self.kind: dict[int, str | None] = {}  # pid → kind, None for a process not of this worker
        self.cpu_seen: dict[int, float] = {}
        self.cpu: dict[str, Counter] = {}
        self.started: dict[str, Counter] = {}
        self.wall: dict[str, float] = {}  # test → seconds
        self.test_began = 0.0  # time.time() when the running test began
        self.torch_pids: set[int] = set()  # processes seen with torch loaded
        self.with_torch: Counter = Counter()  # test → processes first seen with torch loaded during it
        self.samples = 0
        self.lock = threading.Lock()

    def _kind(self, pid: int) -> str | None:
        kind = self.kind.get(pid, "?")
        if pid not in self.kind:
            environ = Path(f"/proc/{pid}/environ").read_bytes()
            if pid != self.me and self.tag not in environ:
                self.kind[pid] = None
                return None
        if kind in BOOTING:
            command = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            kind = "test process" if pid == self.me else kind_of(command)
            self.kind[pid] = kind
        return kind

    def _look_for_torch(self, pid: int) -> None:
        if pid not in self.torch_pids and TORCH_LIBRARY in Path(f"/proc/{pid}/maps").read_bytes():
            self.torch_pids.add(pid)
            self.with_torch[self.test] += 1

    def sample(self) -> None:
        with self.lock:
            self.samples += 1
            for name in os.listdir("/proc"):
                if not name.isdigit():
                    continue
                pid = int(name)
                try:
                    kind = self._kind(pid)
                    if kind is None:
                        continue
                    stat = Path(f"/proc/{pid}/stat").read_text()
                    if self.samples % TORCH_EVERY == 0 and kind.startswith(("ray::", "es_ray")):
                        self._look_for_torch(pid)  # actors and commands: the daemons never load it
                except (FileNotFoundError, ProcessLookupError, PermissionError):
                    continue  # gone (or not ours to read) between the listing and the read
                fields = stat[stat.rfind(")") + 2 :].split()
                cpu = (int(fields[11]) + int(fields[12])) / CLOCK_TICKS  # utime + stime
                if pid not in self.cpu_seen:
                    self.started.setdefault(self.test, Counter())[kind] += 1
                self.cpu.setdefault(self.test, Counter())[kind] += cpu - self.cpu_seen.get(pid, 0.0)
                self.cpu_seen[pid] = cpu

    def run_forever(self) -> None:
        while True:
            self.sample()
            time.sleep(SAMPLE_S)

    def write(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("w") as out:
            for test, cpu in self.cpu.items():
                row = {"test": test, "cpu": dict(cpu), "started": dict(self.started.get(test, {}))}
                row["with_torch"] = self.with_torch[test]
                out.write(json.dumps({**row, "wall": self.wall.get(test)}) + "\n")


# pytest hooks (the plugin: -p suite_cpu) ----------------------------------------------------

_sampler: Sampler | None = None


def pytest_configure(config):
    global _sampler
    if hasattr(config, "workerinput") or config.getoption("numprocesses", None) in (None, 0):
        _sampler = Sampler(os.environ.get("PYTEST_XDIST_WORKER", "main"))
        threading.Thread(target=_sampler.run_forever, daemon=True).start()


def pytest_runtest_protocol(item, nextitem):
    if _sampler is not None:
        _sampler.sample()
        _sampler.test, _sampler.test_began = item.nodeid, time.time()


def pytest_runtest_logfinish(nodeid, location):
    if _sampler is not None:
        _sampler.sample()
        _sampler.wall[nodeid] = time.time() - _sampler.test_began
        _sampler.test = "<between tests>"


def pytest_unconfigure(config):
    if _sampler is not None:
        _sampler.sample()
        _sampler.write(OUT_DIR / f"{os.environ.get('PYTEST_XDIST_WORKER', 'main')}.jsonl")


# the report ------------------------------------------------------------------------------


def report(folder: Path, top: int = 30) -> str:
    rows = [json.loads(line) for path in sorted(folder.glob("*.jsonl")) for line in path.read_text().splitlines()]
    by_kind, started = Counter(), Counter()
    for row in rows:
        by_kind.update(row["cpu"])
        started.update(row["started"])
    total = sum(by_kind.values())
    with_torch = sum(row.get("with_torch", 0) for row in rows)
    lines = [
        f"{total:.0f} CPU-s in all; {with_torch} processes (besides the test processes) loaded torch",
        "",
        "| kind | CPU-s | share | processes first seen as this kind |",
        "|---|---|---|---|",
    ]
    lines += [f"| {k} | {v:.0f} | {v / total:.1%} | {started[k]} |" for k, v in by_kind.most_common()]
    lines += [
        "",
        f"| test (the {top} costliest) | CPU-s | wall s | processes started | of them with torch | most CPU in |",
        "|---|---|---|---|---|---|",
    ]
    for row in sorted(rows, key=lambda r: -sum(r["cpu"].values()))[:top]:
        most = ", ".join(f"{k} {v:.0f}" for k, v in Counter(row["cpu"]).most_common(3))
        wall = f"{row['wall']:.0f}" if row["wall"] is not None else ""
        cpu, n = sum(row["cpu"].values()), sum(row["started"].values())
        lines.append(f"| {row['test']} | {cpu:.0f} | {wall} | {n} | {row.get('with_torch', 0)} | {most} |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(report(Path(sys.argv[1] if len(sys.argv) > 1 else OUT_DIR)))
