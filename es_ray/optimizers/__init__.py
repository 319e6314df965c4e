"""ES optimizers behind one ask/tell interface (see `base.py`); no Ray inside."""

from __future__ import annotations

import numpy as np

from ..config import OptimizerConfig
from ..noise import NoiseTable
from .base import ESOptimizer
from .canonical import CanonicalES, log_weights
from .openai import OpenAIES, centered_ranks

__all__ = ["ESOptimizer", "CanonicalES", "OpenAIES", "log_weights", "centered_ranks", "make_optimizer"]


def make_optimizer(cfg: OptimizerConfig, theta0: np.ndarray, noise: NoiseTable) -> ESOptimizer:
    if cfg.name == "canonical":
        return CanonicalES(theta0, noise, cfg.lam, cfg.mu, cfg.sigma, lr=cfg.lr, csa=cfg.csa)
    if cfg.name == "openai":
        return OpenAIES(
            theta0,
            noise,
            cfg.lam,
            cfg.sigma,
            lr=cfg.lr,
            step=cfg.step,
            momentum=cfg.momentum,
            weight_decay=cfg.weight_decay,
            batch_size=cfg.batch_size,
            divide_by_sigma=cfg.divide_by_sigma,
        )
    raise ValueError(f"unknown optimizer {cfg.name!r} (allowed: canonical, openai)")
