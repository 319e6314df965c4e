"""The shared noise table of a run, placed in Ray's object store once: every worker on a node
maps the same copy (zero-copy numpy views), and offspring are only ever named by an index into
it."""

from __future__ import annotations

import ray

from es_ray.config import Config
from es_ray.optimizers.noise import make_table


def noise_seed(config: Config) -> int:
    return config.seed if config.noise.seed is None else config.noise.seed


def place_noise_table(config: Config) -> ray.ObjectRef:
    """Make the table (`noise.size` float32 entries from `noise_seed`) and put it; the ref is
    all that is handed on, so the driver holds no second copy."""
    table = make_table(config.noise.size, noise_seed(config))
    ref = ray.put(table)
    del table
    return ref
