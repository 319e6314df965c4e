"""Episodes that cost no CPU: an objective that sleeps for a time drawn from an episode-time
distribution, so that a run of es_ray's real workers on many (logical) CPUs measures what es_ray
and Ray themselves cost (es_ray.bench.scale). No Ray, no torch here: a worker imports this.

A candidate's duration is drawn from its seed alone, so the harness knows every duration of a
generation without asking the workers (`episode_duration`), and can replay them through the same
dispatch with no framework cost (`zero_cost_makespan`).
"""

from __future__ import annotations

import heapq
import json
import math
import time
from collections.abc import Sequence
from functools import cache
from pathlib import Path

import numpy as np

from es_ray.seeding import TRAIN_EPISODE, episode_seed

DURATION_STREAM = 0x51EE9  # mixed into a candidate's seed for its duration draw


@cache
def _recorded(path: str) -> np.ndarray:
    """The episode times (seconds) of a recorded distribution: a JSON file {"seconds": [...]}."""
    seconds = np.asarray(json.loads(Path(path).read_text())["seconds"], dtype=np.float64)
    if seconds.size == 0 or not np.all(seconds > 0):
        raise ValueError(f"{path}: 'seconds' must be a non-empty list of positive numbers")
    return seconds


def episode_duration(seed: int, median: float = 0.5, sigma: float = 0.5, recorded: str | None = None) -> float:
    """Seconds the candidate of `seed` plays: a lognormal draw (its median and the σ of its log),
    or a draw from the episode times in the JSON file `recorded`."""
    rng = np.random.default_rng([DURATION_STREAM, int(seed)])
    if recorded is not None:
        times = _recorded(recorded)
        return float(times[rng.integers(times.size)])
    return float(median * math.exp(sigma * rng.standard_normal()))


def generation_durations(seed: int, generation: int, lam: int, spec: dict) -> np.ndarray:
    """The durations of a run's training candidates in `generation` (run seed `seed`, λ = `lam`,
    `spec` = episode_duration's keywords), in offspring order."""
    return np.array([episode_duration(episode_seed(seed, TRAIN_EPISODE, generation, k), **spec) for k in range(lam)])


def sleep_episode(
    params: np.ndarray, seed: int, median: float = 0.5, sigma: float = 0.5, recorded: str | None = None
) -> float:
    """The objective (`objective.function: es_ray.bench.sleeping:sleep_episode`): sleep for the
    candidate's duration, then return −Σ x² so that the strategy has something to climb."""
    time.sleep(episode_duration(seed, median, sigma, recorded))
    x = params.astype(np.float64)
    return -float(x @ x)


def zero_cost_makespan(durations: Sequence[float], chunks: Sequence[int], workers: int, in_flight: int) -> float:
    """How long a generation takes with no framework cost at all: the chunks (sizes, in the order
    they are handed out) dealt as es_ray's pool deals them (breadth first, each worker holding up
    to `in_flight` chunks, a freed place refilled at once), each worker playing its chunks one
    candidate after the other."""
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


def oracle_bound(durations: Sequence[float], workers: int) -> float:
    """No schedule can beat this: the work spread evenly, or the longest episode."""
    return max(float(np.sum(durations)) / workers, float(np.max(durations)))
