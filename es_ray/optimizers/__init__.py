"""ES optimizers behind one ask/tell interface (see `base.py`); no Ray and no config schema
inside. Strategies are listed in `es_ray.registry.STRATEGIES`; each declares its `Params`."""

from __future__ import annotations

import numpy as np

from ..noise import NoiseTable
from ..registry import STRATEGIES
from .base import ESOptimizer
from .canonical import CanonicalES, log_weights
from .ga import DeepGA
from .openai import OpenAIES, centered_ranks
from .pgpe import PGPE
from .sep_cma import SepCMAES
from .snes import SNES

__all__ = [
    "ESOptimizer",
    "CanonicalES",
    "OpenAIES",
    "SepCMAES",
    "SNES",
    "PGPE",
    "DeepGA",
    "log_weights",
    "centered_ranks",
    "make_optimizer",
]


def make_optimizer(cfg, theta0: np.ndarray, noise: NoiseTable) -> ESOptimizer:
    """The registered strategy `cfg.name` with the parameters `cfg.params` (its `Params`), as
    in `config.optimizer` of a run."""
    return STRATEGIES.get(cfg.name).from_params(cfg.params, theta0, noise)
