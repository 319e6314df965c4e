"""Shared by the test modules: the one small CartPole run that checkpoints every generation
(`SMALL_CARTPOLE`), as a Config (`small_cartpole`) or as overrides for es_ray.train
(`small_cartpole_overrides`); an `echo` that prints nothing (`quiet`); saved configs edited as
an older es_ray wrote them (`edit_saved_configs`)."""

from __future__ import annotations

import hashlib
import heapq
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import yaml

from es_ray.config import load_config

# The one small run that runtime tests start from (a key given later, by a test, wins).
SMALL_CARTPOLE = {
    "workers.num": 2,
    "workers.chunk_size": 1,
    "noise.size": 1_000_000,
    "stop.generations": 3,
    "stop.eval_return": None,
    "eval.episodes": 1,
    "policy.hidden": [8],
    "env.max_episode_steps": 200,
    "checkpoint.every": 1,
    "checkpoint.keep": None,
}
WITH_MU = ("canonical", "sep_cma_es")  # the strategies that take optimizer.mu


def quiet(line: str) -> None:
    """An `echo` for runs whose lines a test does not read."""


def strategy_sets(name: str) -> list[str]:
    """`name` with λ = 12 (and μ = 4 where it takes one), optimizer.name first so that the keys
    after it are read as its own."""
    return [f"optimizer.name={name}", "optimizer.lam=12", *(["optimizer.mu=4"] if name in WITH_MU else [])]


def _sets(keys: dict) -> list[str]:
    return [f"{k}={'null' if v is None else v}" for k, v in keys.items()]


def small_cartpole(strategy, workers: int, generations: int, *extra: str):
    """SMALL_CARTPOLE as a Config: `strategy` a name (strategy_sets) or its --set lines
    (optimizer.name first), `workers` training workers, `generations`, then `extra` --set lines."""
    strategy = strategy_sets(strategy) if isinstance(strategy, str) else list(strategy)
    keys = {**SMALL_CARTPOLE, "workers.num": workers, "stop.generations": generations}
    return load_config(None, [*strategy, *_sets(keys), *extra])


def small_cartpole_overrides(generations: int) -> dict:
    """SMALL_CARTPOLE as overrides of configs/cartpole.yaml for es_ray.train, the evaluation
    worker sharing the training CPUs (eval.num_cpus 0)."""
    return {**SMALL_CARTPOLE, "stop.generations": generations, "eval.num_cpus": 0}


def edit_saved_configs(run: Path, edit) -> None:
    """Apply `edit` (a function changing the mapping in place) to the config.yaml of a run and of
    each of its checkpoints, as an older es_ray would have written them; a checkpoint's manifest
    then lists the edited file, so that it still loads as intact."""
    for path in [run / "config.yaml", *run.glob("checkpoints/*/config.yaml")]:
        data = yaml.safe_load(path.read_text())
        data.pop("schema_version")  # written since es_ray 0.4: an older one wrote none
        edit(data)
        path.write_text(yaml.safe_dump(data))
        manifest = path.parent / "manifest.json"
        if manifest.exists():
            listed = json.loads(manifest.read_text())
            listed["files"]["config.yaml"] = {
                "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
                "bytes": path.stat().st_size,
            }
            manifest.write_text(json.dumps(listed, indent=2))


def list_schedule_makespan(durations: Sequence[float], chunks: Sequence[int], workers: int, in_flight: int) -> float:
    """An independent, step-by-step reference for es_ray.bench.model with every cost zero: how
    long a generation takes when the chunks (sizes, in the order they are handed out) are dealt
    breadth first, each worker holding up to `in_flight` chunks, a freed place refilled at once,
    each worker playing its chunks one candidate after the other (with chunks of one and
    `in_flight` = 1: greedy list scheduling in offspring order)."""
    starts = np.concatenate([[0], np.cumsum(chunks)])
    work = [float(np.sum(durations[starts[i] : starts[i + 1]])) for i in range(len(chunks))]
    queue = list(range(len(chunks)))
    busy_until = [0.0] * workers  # when each worker finishes what it holds
    load = [0] * workers
    done: list[tuple[float, int]] = []  # (finish time, worker) of each chunk handed out

    def fill(now: float) -> None:
        for depth in range(in_flight):
            for w in range(workers):
                if queue and load[w] <= depth:
                    c = queue.pop(0)
                    busy_until[w] = max(busy_until[w], now) + work[c]
                    load[w] += 1
                    heapq.heappush(done, (busy_until[w], w))

    fill(0.0)
    end = 0.0
    while done:
        t, w = heapq.heappop(done)
        load[w] -= 1
        end = max(end, t)
        fill(t)
    return end


def es_ray_script() -> list[str]:
    """The installed `es-ray` console script: beside this Python (a virtual environment's
    bin/), or on PATH."""
    import shutil
    import sys

    beside = Path(sys.executable).with_name("es-ray")
    found = str(beside) if beside.is_file() else shutil.which("es-ray")
    assert found, "the es-ray console script is not installed (pip install -e .)"
    return [found]


def joining(ray) -> list[str]:
    """`--address` of the test run's Ray, so that a resumed CLI run starts no Ray of its own."""
    return ["--address", ray.get_runtime_context().gcs_address]
