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
    `in_flight` = 1: greedy list scheduling in offspring order). A worker takes a chunk behind
    another only while more chunks than workers wait: the last wave goes to whoever is free."""
    starts = np.concatenate([[0], np.cumsum(chunks)])
    work = [float(np.sum(durations[starts[i] : starts[i + 1]])) for i in range(len(chunks))]
    queue = list(range(len(chunks)))
    busy_until = [0.0] * workers  # when each worker finishes what it holds
    load = [0] * workers
    done: list[tuple[float, int]] = []  # (finish time, worker) of each chunk handed out

    def fill(now: float) -> None:
        for depth in range(in_flight):
            for w in range(workers):
                if queue and load[w] <= depth and (depth == 0 or len(queue) > workers):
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


# ------------------------------------------------------------------------------ bit-identity
# The one check of the invariant every run keeps: the same config and seed give θ of the same
# bytes whatever the number of workers or nodes, and after any resume.


def theta_of(source) -> np.ndarray:
    """θ of an es_ray.Run (its `theta`), a run or checkpoint directory (its theta.npy) or an array."""
    if isinstance(source, (str, Path)):
        return np.load(Path(source) / "theta.npy", allow_pickle=False)
    return np.asarray(source.theta if hasattr(source, "theta") else source)


def assert_same_theta(*sources, unlike: Sequence = ()) -> np.ndarray:
    """Every source's θ (see `theta_of`) is float32 of the same bytes, and each of `unlike`
    (another noise, another config) has other bytes; returns that θ."""
    thetas = [theta_of(s) for s in sources]
    first = thetas[0]
    assert first.dtype == np.float32, first.dtype
    for k, theta in enumerate(thetas[1:], 1):
        assert theta.dtype == first.dtype and theta.tobytes() == first.tobytes(), (
            f"θ of {sources[k]!r} differs from θ of {sources[0]!r}"
        )
    for other in unlike:
        assert theta_of(other).tobytes() != first.tobytes(), f"θ of {other!r} is the same bytes"
    return first


def bit_identity_runs(
    train,
    root: Path,
    workers: Sequence[int] = (1, 2),
    generations: int = 3,
    stop_after: int = 1,
    stop_on: int | None = None,
    resume_on: int | None = None,
) -> dict[str, Path]:
    """The runs of a bit-identity test: `train(out, workers, generations, resume)` (a function of
    the test's, which trains its config into `out`) on each count of `workers` for
    `generations`, and once stopped after `stop_after` generations on `stop_on` workers (the
    last count unless given) and resumed to `generations` on `resume_on` (the first unless
    given); asserts that all their θ have the same bytes and returns their directories by name:
    "w<N>" for each count, and "resumed"."""
    runs = {}
    for n in workers:
        runs[f"w{n}"] = root / f"w{n}"
        train(runs[f"w{n}"], n, generations, False)
    runs["resumed"] = root / "resumed"
    train(runs["resumed"], workers[-1] if stop_on is None else stop_on, stop_after, False)
    train(runs["resumed"], workers[0] if resume_on is None else resume_on, generations, True)
    assert_same_theta(*runs.values())
    return runs
