"""Part m, a worker's memory on every path: the peak PSS of each training worker over a short
run (a sampler reads /proc every 50 ms), at a small θ and a large one, θ on the driver and on
the node. PSS counts a page shared by n processes as 1/n, so θ_t mapped from the node's object
store by every worker and the store counts once over them, not once a worker. The figure that
matters is the large run's peak less the small run's, in θ's (`theta_per_worker`): one
candidate buffer is 1 θ.

    python -m es_ray.bench --parts m
"""

from __future__ import annotations

import json
import tempfile
import threading
import time
from pathlib import Path

MIB = 2**20


def pss(pid: int) -> int:
    """The process's PSS in bytes: /proc/PID/smaps_rollup, the kernel's one sum (reading the
    whole smaps, as psutil does, costs a sampled process several times more CPU)."""
    with open(f"/proc/{pid}/smaps_rollup") as f:
        for line in f:
            if line.startswith("Pss:"):
                return int(line.split()[1]) * 1024
    raise OSError(f"no Pss in /proc/{pid}/smaps_rollup")


class PeakPSS:
    """The largest PSS seen of each process in `pids()` (called each time: workers start late),
    every `every_s`. The kernel walks a process's pages to sum its PSS, so a sampler costs the
    CPUs it measures on: timed runs sample seldom."""

    def __init__(self, pids, every_s: float = 0.05):
        self.pids, self.every_s = pids, every_s
        self.peak: dict[int, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            for pid in self.pids():
                try:
                    now = pss(pid)
                except (OSError, ValueError):
                    continue
                self.peak[pid] = max(self.peak.get(pid, 0), now)
            self._stop.wait(self.every_s)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()


def worker_pids(out: Path):
    def pids() -> list[int]:
        try:
            return [w["pid"] for w in json.loads((out / "run.json").read_text())["workers"]]
        except (OSError, ValueError, KeyError):
            return []

    return pids


def objective_run(dim: int, theta: str, out: Path, generations: int = 3) -> dict:
    """A run of the sphere with counter noise on 2 workers (es_ray.train, its own Ray): the
    workers' peak PSS in MiB."""
    import ray

    from es_ray.api import train

    sets = {
        "seed": 0,
        "objective.function": "sphere",
        "objective.dim": dim,
        "objective.theta0": 0.5,
        "optimizer.name": "canonical",
        "optimizer.lam": 8,
        "optimizer.mu": 2,
        "optimizer.sigma": 0.01,
        "noise.source": "counter",
        "workers.num": 2,
        "workers.theta": theta,
        "workers.dispatch": "direct" if theta == "driver" else "per_node",
        "eval.episodes": 0,
        "checkpoint.every": None,
        "stop.generations": generations,
        "stop.eval_return": None,
    }
    try:
        with PeakPSS(worker_pids(out)) as sampler:
            train(config=None, out=out, overrides=sets, echo=lambda *_: None)
    finally:
        ray.shutdown()
    peaks = sorted(sampler.peak.values())
    return {"dim": dim, "theta": theta, "theta_mib": dim * 4 / MIB, "worker_peak_pss_mib": [p / MIB for p in peaks]}


def worker_memory(quick: bool = False) -> list[dict]:
    """For θ on the driver and on the node: the 1,000-parameter run, the large one (30M; quick:
    3M), and what the large one adds a worker, in θ's."""
    large = 3_000_000 if quick else 30_000_000
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for theta in ("driver", "node"):
            small = objective_run(1_000, theta, Path(tmp) / f"small-{theta}")
            big = objective_run(large, theta, Path(tmp) / f"large-{theta}")
            base = max(small["worker_peak_pss_mib"])
            added = [p - base for p in big["worker_peak_pss_mib"]]
            rows.append(
                {
                    "theta": theta,
                    "dim": large,
                    "theta_mib": big["theta_mib"],
                    "small_peak_pss_mib": small["worker_peak_pss_mib"],
                    "large_peak_pss_mib": big["worker_peak_pss_mib"],
                    "theta_per_worker": [a / big["theta_mib"] for a in added],
                    "measured_at": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                }
            )
    return rows
