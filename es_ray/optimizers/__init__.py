"""ES optimizers behind one ask/tell interface (see `base.py`), and the noise they read: the
shared noise table (`noise.py`) and its low-rank reading (`lowrank.py`). No Ray and no config
schema inside: every strategy runs on a plain numpy objective. Strategies are listed in
`es_ray.registry.STRATEGIES`; each declares its `Params`."""

from __future__ import annotations

import numpy as np

from es_ray.optimizers.ars import ARS
from es_ray.optimizers.base import ESOptimizer
from es_ray.optimizers.canonical import CanonicalES
from es_ray.optimizers.estimators import centered_ranks, log_weights
from es_ray.optimizers.ga import DeepGA
from es_ray.optimizers.noise import NoiseTable, Perturbation, make_table
from es_ray.optimizers.openai import OpenAIES
from es_ray.optimizers.pgpe import PGPE
from es_ray.optimizers.sep_cma import SepCMAES
from es_ray.optimizers.snes import SNES
from es_ray.registry import STRATEGIES

__all__ = [
    "ESOptimizer",
    "CanonicalES",
    "OpenAIES",
    "SepCMAES",
    "SNES",
    "PGPE",
    "DeepGA",
    "ARS",
    "log_weights",
    "centered_ranks",
    "make_optimizer",
    "NoiseTable",
    "Perturbation",
    "make_table",
]


def make_optimizer(cfg, theta0: np.ndarray, noise: NoiseTable) -> ESOptimizer:
    """The registered strategy `cfg.name` with the parameters `cfg.params` (its `Params`), as
    in `config.optimizer` of a run."""
    return STRATEGIES.get(cfg.name).from_params(cfg.params, theta0, noise)
