"""A run's node memory: what the node spends on it, the figure that runs out.

Sampled every `every_s` over the whole run (start-up, the θ hand-over, every generation,
checkpoints, evaluation): the sum over every process of the run (this process and all its
descendants: Ray's own, the driver actor, node dispatchers, workers) of its USS, plus the bytes
the object store holds resident. A page of the store is counted once, in the store: each
process's private pages of shared-memory mappings (/dev/shm, where Ray's store lives) are left
out of its USS, and the store's resident bytes are the blocks allocated to each shared-memory
file the run's processes map, each file once (tmpfs allocates a page only when it is written;
Ray unlinks its store's file, so it is reached through /proc/PID/map_files). Another Ray on
the same machine, or anything else on /dev/shm, is not counted. PSS would count the
store's pages that n workers map as 1/n in each and hide what the store itself holds; a
worker that lets go of its mapped pages (madvise) lowers its PSS and the node keeps the bytes.

`ideal_thetas` is what a run needs in θ's, from which `NodeMemory.peak_bytes` is judged: the
driver's θ, θ_t in the store, one candidate buffer a worker, the strategy's search state, and
one θ for each node dispatcher that holds θ on the node.
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass, field

MIB = 2**20
SHM = "/dev/shm"


def children(pid: int) -> list[int]:
    """Every descendant of `pid` (from /proc/*/stat's parent ids; a process gone meanwhile is skipped)."""
    parent: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                stat = f.read()
        except OSError:
            continue
        ppid = int(stat[stat.rindex(")") + 2 :].split()[1])  # the name may hold spaces and ')'
        parent.setdefault(ppid, []).append(int(entry))
    out, todo = [], [pid]
    while todo:
        for child in parent.get(todo.pop(), ()):
            out.append(child)
            todo.append(child)
    return out


def uss_outside_shm(pid: int) -> int:
    """The process's private bytes (Private_Clean + Private_Dirty of /proc/PID/smaps), its
    shared-memory mappings left out (their pages are the store's, counted there)."""
    total, in_shm = 0, False
    with open(f"/proc/{pid}/smaps") as f:
        for line in f:
            head = line[:1]
            if head.islower() or head.isdigit():  # a mapping's first line: "start-end perms offset dev inode path"
                in_shm = SHM in line
            elif not in_shm and line.startswith("Private_"):  # Private_Clean, Private_Dirty, Private_Hugetlb
                total += int(line.split()[1]) * 1024
    return total


def shm_files(pid: int) -> dict[tuple[int, int], int]:
    """The shared-memory files (/dev/shm, deleted or not) the process maps: (device, inode) to
    the bytes allocated to each (its blocks, not its size: a page unwritten holds none)."""
    out: dict[tuple[int, int], int] = {}
    with open(f"/proc/{pid}/maps") as f:
        for line in f:
            if SHM not in line:
                continue
            span = line.split(maxsplit=1)[0]
            try:
                st = os.stat(f"/proc/{pid}/map_files/{span}")
            except OSError:  # unmapped meanwhile
                continue
            out[(st.st_dev, st.st_ino)] = st.st_blocks * 512
    return out


def role(pid: int) -> str:
    """What a process of the run is, from its command line: a Ray actor's class (Ray names an
    actor's process `ray::Class` or `ray::Class.method`), raylet, gcs_server, …, or `caller`."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            argv = f.read().split(b"\0")
    except OSError:
        return "gone"
    first = argv[0].decode(errors="replace")
    if first.startswith("ray::"):
        return first[5:].split(".")[0] or "ray::"
    words = [a.decode(errors="replace") for a in argv if a]
    for word in words[:3]:
        base = os.path.basename(word)
        if base in ("raylet", "gcs_server"):
            return base
        if base.endswith(".py"):
            return base[:-3]
    return os.path.basename(words[0]) if words else "?"


@dataclass
class Sample:
    """One moment's node memory: each process's USS (shared memory left out) and the store's bytes."""

    uss: dict[int, int]
    store: int
    roles: dict[int, str] = field(default_factory=dict)

    @property
    def total(self) -> int:
        return sum(self.uss.values()) + self.store


@dataclass
class NodeMemory:
    """Samples this process's run (`root`: this process) every `every_s` in a thread, as a
    context manager; `peak` is the sample of the largest total, with each process's role."""

    root: int = field(default_factory=os.getpid)
    every_s: float = 0.05
    peak: Sample | None = None
    samples: int = 0

    def __post_init__(self):
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="node-memory")

    def sample(self) -> Sample:
        uss, roles, store = {}, {}, {}
        for pid in [self.root, *children(self.root)]:
            try:
                uss[pid] = uss_outside_shm(pid)
                store.update(shm_files(pid))
            except (OSError, ValueError):  # gone meanwhile
                continue
            roles[pid] = role(pid)  # each time: an actor's process is named for its class once it has one
        return Sample(uss, sum(store.values()), roles)

    def _run(self) -> None:
        while True:
            now = self.sample()
            self.samples += 1
            if self.peak is None or now.total > self.peak.total:
                self.peak = now
            if self._stop.wait(self.every_s):
                return

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()

    @property
    def peak_bytes(self) -> int:
        return 0 if self.peak is None else self.peak.total

    def by_role(self) -> dict[str, int]:
        """The peak's bytes by role (the store as `object store`), largest first."""
        if self.peak is None:
            return {}
        out: dict[str, int] = {"object store": self.peak.store}
        for pid, b in self.peak.uss.items():
            name = self.peak.roles.get(pid, "?")
            out[name] = out.get(name, 0) + b
        return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def ideal_thetas(workers: int, search_state: float = 0.0, node_dispatchers: int = 0) -> float:
    """θ's a run needs on its node at the least: the driver's θ and θ_t in the store (2), the
    search state `search_state` (in θ's: 0 Canonical, 2 Adam, 1 a CSA path), one candidate
    buffer a worker, one θ a node dispatcher that holds θ on the node. Language-model lockstep
    shares one candidate buffer on a worker: count it as one worker."""
    return 2 + search_state + workers + node_dispatchers


# ---------------------------------------------------------------------------- part m
def objective_run(dim: int, workers: int, theta: str, noise: str, out, noise_size: int, generations: int = 3) -> dict:
    """A run of the sphere (Canonical ES, λ = 8, a checkpoint every generation) on `workers`
    workers, θ on the `theta` (driver | node), `noise` (counter | table of `noise_size`
    floats), es_ray.train in this process with its own Ray: the node memory at its peak."""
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
        "noise.source": noise,
        "noise.size": noise_size,
        "workers.num": workers,
        "workers.theta": theta,
        "workers.dispatch": "direct" if theta == "driver" else "per_node",
        "eval.episodes": 0,
        "checkpoint.every": 1,
        "stop.generations": generations,
        "stop.eval_return": None,
        "stop.time_s": None,
    }
    try:
        with NodeMemory() as sampler:
            train(config=None, out=out, overrides=sets, echo=lambda *_: None)
    finally:
        ray.shutdown()
    return {"peak_mib": sampler.peak_bytes / MIB, "by_role_mib": {k: v / MIB for k, v in sampler.by_role().items()}}


def node_memory(quick: bool = False, settings=None) -> list[dict]:
    """For each setting (workers, θ's place, noise; quick: two of them): the run at d = 1,000
    and at d = 30M (quick: 3M), the large one's node peak less the small one's in θ's, beside
    `ideal_thetas`."""
    import tempfile
    import time
    from pathlib import Path

    large = 3_000_000 if quick else 30_000_000
    theta_bytes = large * 4
    every = [(w, t, n) for n in ("counter", "table") for t in ("driver", "node") for w in (1, 2)]
    settings = settings or ([(1, "driver", "counter"), (2, "node", "table")] if quick else every)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for k, (workers, theta, noise) in enumerate(settings):
            runs = {
                dim: objective_run(dim, workers, theta, noise, Path(tmp) / f"{k}-{dim}", noise_size=2 * large)
                for dim in (1_000, large)
            }
            small, big = runs[1_000], runs[large]
            above = (big["peak_mib"] - small["peak_mib"]) * MIB
            ideal = ideal_thetas(workers, 0.0, node_dispatchers=1 if theta == "node" else 0)
            rows.append(
                {
                    "dim": large,
                    "theta_mib": theta_bytes / MIB,
                    "workers": workers,
                    "theta": theta,
                    "noise": noise,
                    "small_peak_mib": small["peak_mib"],
                    "large_peak_mib": big["peak_mib"],
                    "above_small_thetas": above / theta_bytes,
                    "ideal_thetas": ideal,
                    "of_ideal": above / theta_bytes / ideal,
                    "large_by_role_mib": big["by_role_mib"],
                    "small_by_role_mib": small["by_role_mib"],
                    "measured_at": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                }
            )
    return rows


def language_model_run(
    model,
    out,
    theta: str,
    lockstep: int = 1,
    workers: int = 2,
    lam: int = 4,
    problems: int = 2,
    max_new_tokens: int = 4,
    generations: int = 2,
) -> dict:
    """`generations` of configs/llm/countdown_qwen.yaml (OpenAI ES, plain step, counter noise)
    on `model` with `workers` workers, θ on the `theta`, full rank or (lockstep > 1) rank-1
    noise played K = `lockstep` at a time, λ = `lam`, `problems` × `max_new_tokens` an
    episode, a checkpoint each generation: node memory at its peak (by role) and tokens/s
    of the generations after the first."""
    import statistics
    from pathlib import Path

    import ray

    from es_ray.api import train

    sets = {
        "llm.model": str(model),
        "llm.problems": problems,
        "llm.max_new_tokens": max_new_tokens,
        "optimizer.lam": lam,
        "workers.num": workers,
        "workers.theta": theta,
        "eval.episodes": 0,
        "checkpoint.every": 1,
        "stop.generations": generations,
        "stop.time_s": None,
    }
    if lockstep > 1:
        sets.update({"optimizer.noise": "lowrank", "optimizer.rank": 1, "workers.lockstep": lockstep})
    config = Path(__file__).resolve().parents[2] / "configs" / "llm" / "countdown_qwen.yaml"  # a checkout's
    try:
        with NodeMemory(every_s=0.2) as sampler:
            run = train(config=config, out=out, overrides=sets, echo=lambda *_: None)
    finally:
        ray.shutdown()
    rows = run.metrics
    rates = [(b["frames"] - a["frames"]) / (b["time_s"] - a["time_s"]) for a, b in zip(rows, rows[1:], strict=False)]
    return {
        "peak_mib": sampler.peak_bytes / MIB,
        "by_role_mib": {k: v / MIB for k, v in sampler.by_role().items()},
        "tokens_per_s": statistics.median(rates) if rates else rows[-1]["frames"] / rows[-1]["time_s"],
        "generations": len(rows),
        "run_s": rows[-1]["time_s"],
    }
