"""The memory a run needs on one node, known before Ray starts: a model too large is refused in
one line instead of being stopped by the kernel minutes later.

A run holds θ (float32, 4 bytes a parameter) several times over on a node: the driver's θ and
its search state, θ_t in the object store, one candidate a worker playing full rank (none in
low-rank lockstep: its model reads θ_t from the store), and with `workers.theta: node` one θ a
node dispatcher (es_ray.bench.node_memory measures the same sum on a real run). On top of that
each process has its libraries: PROCESS_BYTES a worker (torch and, for a language model,
transformers), RAY_BYTES for Ray's own processes and the driver.
"""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

from es_ray.config import Config, ConfigError
from es_ray.play.kinds import LanguageModelRun, ObjectiveRun, kind_of

GIB = 2**30
PROCESS_BYTES = 600 * 2**20  # a worker's libraries and interpreter (torch, transformers), measured at d = 1,000
RAY_BYTES = 1024 * 2**20  # Ray's processes (raylet, GCS, dashboard agent, …) and the driver's libraries
DISPATCHER_GROUP = 16  # workers a node dispatcher deals to (es_ray.runtime.dealing.WORKERS_PER_DISPATCHER)


def safetensors_parameters(path: Path) -> int:
    """Entries of every tensor in a .safetensors file, read from its header (no weights loaded)."""
    with open(path, "rb") as f:
        (size,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(size))
    return sum(math.prod(t["shape"]) for name, t in header.items() if name != "__metadata__")


def model_parameters(model: str) -> int | None:
    """A language model's parameters from the headers of its safetensors files, for a local
    save_pretrained directory; None where that is not known without loading it (a hub id, weights
    in another format)."""
    path = Path(model).expanduser()
    files = sorted(path.glob("*.safetensors")) if path.is_dir() else []
    return sum(safetensors_parameters(f) for f in files) if files else None


def theta_bytes(config: Config) -> int | None:
    """θ's bytes, where they are known before anything is loaded: a language model's local
    weights, an objective's `dim`; None otherwise (a policy network's θ is small)."""
    kind = kind_of(config)
    if issubclass(kind, LanguageModelRun):
        n = model_parameters(config.llm.model)
        return None if n is None else 4 * n
    if issubclass(kind, ObjectiveRun) and config.objective.dim:
        return 4 * int(config.objective.dim)
    return None


def state_thetas(config: Config) -> float:
    """The strategy's search state besides θ, in θ's: Adam's two moments, a velocity, a CSA
    path, a per-coordinate scale."""
    opt = config.optimizer
    p = opt.params
    if opt.name == "canonical":
        return 1.0 if p.csa else 0.0
    if opt.name == "openai":
        return {"adam": 2.0, "sgd": 1.0 if p.momentum else 0.0}.get(p.step, 1.0)
    return {"sep_cma_es": 3.0, "snes": 1.0, "pgpe": 2.0}.get(opt.name, 0.0)


def needed(config: Config, workers: int) -> tuple[int, float, str] | None:
    """(bytes, θ's, what they are) a run of `workers` workers on one node needs; None where θ's
    size is not known before loading."""
    theta = theta_bytes(config)
    if theta is None:
        return None
    # a language model's lockstep slots play low-rank candidates on the shared θ_t: no copy a worker
    lockstep = kind_of(config).whole_lockstep_groups and config.workers.lockstep > 1
    lockstep = lockstep and config.optimizer.lowrank_rank is not None
    per_worker = 0 if lockstep else workers
    dispatchers = math.ceil(workers / DISPATCHER_GROUP) if config.workers.theta == "node" else 0
    state = state_thetas(config)
    thetas = 2 + state + per_worker + dispatchers
    parts = ["the driver's θ", "θ_t in the object store"]
    if state:
        parts.append(f"{state:g} θ of search state")
    parts.append(
        f"{per_worker} candidate{'s' if per_worker != 1 else ''} (one a worker)"
        if per_worker
        else "no candidate copies (lockstep)"
    )
    if dispatchers:
        parts.append(
            f"{dispatchers} node dispatcher{'s' if dispatchers > 1 else ''}' θ"
            if dispatchers > 1
            else "a node dispatcher's θ"
        )
    extra = RAY_BYTES + workers * PROCESS_BYTES
    return int(thetas * theta + extra), thetas, ", ".join(parts)


def available_bytes() -> int | None:
    """MemAvailable of this machine (/proc/meminfo), or None where there is none."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def check(config: Config, workers: int, available: int | None = None) -> None:
    """Refuse, before Ray starts here, a run whose θ does not fit this machine's memory."""
    need = needed(config, workers)
    available = available_bytes() if available is None else available
    if need is None or available is None or need[0] <= available:
        return
    total, thetas, parts = need
    theta = theta_bytes(config)
    key = "llm.model" if config.llm.model else "objective.dim"
    fixes = (
        "a smaller model, fewer workers.num, workers.theta: driver, or optimizer.noise: lowrank with workers.lockstep"
        if config.llm.model
        else "a smaller objective.dim or fewer workers.num"
    )
    raise ConfigError(
        key,
        f"the run needs about {total / GIB:.1f} GiB on this machine ({thetas:g} θ of {theta / GIB:.2f} GiB: "
        f"{parts}; and {(total - thetas * theta) / GIB:.1f} GiB for the processes) but {available / GIB:.1f} GiB "
        "is available",
        fixes,
    )
