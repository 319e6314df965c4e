"""Episodes that cost no CPU: an objective that sleeps for a time drawn from an episode-time
distribution, so that a run of es_ray's real workers on many (logical) CPUs measures what es_ray
and Ray themselves cost (es_ray.bench.scale). No Ray, no torch here: a worker imports this.

A candidate's duration is drawn from its seed alone, so the harness knows every duration of a
generation without asking the workers (`episode_duration`), and can replay them through the same
dispatch with no framework cost (es_ray.bench.model with every cost zero).
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Sequence
from functools import cache
from pathlib import Path

import numpy as np

from es_ray.seeding import TRAIN_EPISODE, episode_seed

DURATION_STREAM = 0x51EE9  # mixed into a candidate's seed for its duration draw
DATA = Path(__file__).parent / "data"  # the recorded episode times (es_ray/bench/data/*.json)


@cache
def _recorded(path: str) -> np.ndarray:
    """The episode times (seconds) of a recorded distribution: a JSON file {"seconds": [...]}. A
    path that is not there (a results file written in another checkout) is read by its name from
    es_ray/bench/data, where the recorded files ship."""
    where = Path(path)
    if not where.exists() and (DATA / where.name).exists():
        where = DATA / where.name
    seconds = np.asarray(json.loads(where.read_text())["seconds"], dtype=np.float64)
    if seconds.size == 0 or not np.all(seconds > 0):
        raise ValueError(f"{path}: 'seconds' must be a non-empty list of positive numbers")
    return seconds


def episode_duration(
    seed: int, median: float = 0.5, sigma: float = 0.5, recorded: str | None = None, time_scale: float = 1.0
) -> float:
    """Seconds the candidate of `seed` plays: a lognormal draw (its median and the σ of its log),
    or a draw from the episode times in the JSON file `recorded` times `time_scale` (a recorded
    distribution run faster, its shape kept)."""
    rng = np.random.default_rng([DURATION_STREAM, int(seed)])
    if recorded is not None:
        times = _recorded(recorded)
        return float(times[rng.integers(times.size)]) * time_scale
    return float(median * math.exp(sigma * rng.standard_normal()))


def generation_durations(seed: int, generation: int, lam: int, spec: dict) -> np.ndarray:
    """The durations of a run's training candidates in `generation` (run seed `seed`, λ = `lam`,
    `spec` = episode_duration's keywords), in offspring order."""
    return np.array([episode_duration(episode_seed(seed, TRAIN_EPISODE, generation, k), **spec) for k in range(lam)])


def sleep_episode(
    params: np.ndarray,
    seed: int,
    median: float = 0.5,
    sigma: float = 0.5,
    recorded: str | None = None,
    timeline: str | None = None,
    time_scale: float = 1.0,
) -> float:
    """The objective (`objective.function: es_ray.bench.sleeping:sleep_episode`): sleep for the
    candidate's duration, then return −Σ x² so that the strategy has something to climb. With
    `timeline` (a directory), each episode's seed, start and end (time.time()) are appended to
    <timeline>/<pid>.tsv, for `read_timeline`."""
    start = time.time()
    time.sleep(episode_duration(seed, median, sigma, recorded, time_scale))
    if timeline is not None:
        with open(os.path.join(timeline, f"{os.getpid()}.tsv"), "a") as f:
            f.write(f"{seed}\t{start!r}\t{time.time()!r}\n")
    x = params.astype(np.float64)
    return -float(x @ x)


def read_timeline(directory: str | Path) -> dict[int, tuple[int, float, float]]:
    """The episodes `sleep_episode` recorded under `directory`: seed → (pid, start, end)."""
    episodes = {}
    for path in Path(directory).glob("*.tsv"):
        for line in path.read_text().splitlines():
            seed, start, end = line.split("\t")
            episodes[int(seed)] = (int(path.stem), float(start), float(end))
    return episodes


def timeline_summary(episodes: dict[int, tuple[int, float, float]], seeds: Sequence[int], start: float, end: float):
    """Where a generation's time went, from the episodes of `seeds` played between `start` and
    `end` (time.time()): each worker's wait for its first episode (median and largest), the
    time its episodes left it idle in between (summed over workers), and the tail from the last
    episode's end to `end`. None unless every seed is there."""
    if not all(s in episodes for s in seeds):
        return None
    by_worker: dict[int, list[tuple[float, float]]] = {}
    for s in seeds:
        pid, t0, t1 = episodes[s]
        by_worker.setdefault(pid, []).append((t0, t1))
    first, gaps = [], 0.0
    for spans in by_worker.values():
        spans.sort()
        first.append(spans[0][0] - start)
        gaps += sum(max(b[0] - a[1], 0.0) for a, b in zip(spans, spans[1:], strict=False))
    last = max(t1 for spans in by_worker.values() for _, t1 in spans)
    return {
        "first_start_median_s": float(np.median(first)),
        "first_start_max_s": float(max(first)),
        "idle_between_s": gaps,
        "tail_s": end - last,
    }


def oracle_bound(durations: Sequence[float], workers: int) -> float:
    """No schedule can beat this: the work spread evenly, or the longest episode."""
    return max(float(np.sum(durations)) / workers, float(np.max(durations)))
