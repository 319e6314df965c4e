"""The pieces of an ES update that several strategies share, each written once: fitness shaping
(the paper's log-weights, centered ranks) and sums of noise slices weighted by coefficients
(each slice read once, at most `batch_size` slices at a time: nothing λ × d exists). No Ray,
no config here; the strategies beside this module import from it, never from each other.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from es_ray.optimizers.noise import NoiseTable, Perturbation


def log_weights(mu: int) -> np.ndarray:
    """The paper's recombination weights w_j = log(μ + ½) − log j, j = 1 … μ, normalised to sum 1
    (Chrabaszcz et al. 2018, Algorithm 2; Canonical ES and sep-CMA-ES)."""
    w = np.log(mu + 0.5) - np.log(np.arange(1, mu + 1))
    return w / w.sum()


def centered_ranks(x: np.ndarray) -> np.ndarray:
    """Ranks of x scaled to [−0.5, 0.5]; ties broken by position so the result is deterministic."""
    ranks = np.empty(x.size, dtype=np.float64)
    ranks[np.argsort(x, kind="stable")] = np.arange(x.size)
    return ranks / (x.size - 1) - 0.5


def mirrored_coefficients(offspring: Sequence[Perturbation], weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(the distinct noise indices, sorted; each one's coefficient Σ weights_i · sign_i over the
    offspring that share it): a mirrored pair's slice is read once, with w⁺ − w⁻."""
    unique, inverse = np.unique([p.index for p in offspring], return_inverse=True)
    signs = np.array([p.sign for p in offspring], dtype=np.float64)
    return unique, np.bincount(inverse, weights=signs * weights, minlength=unique.size)


def mirrored_sum(
    noise: NoiseTable, offspring: Sequence[Perturbation], weights: np.ndarray, batch_size: int
) -> np.ndarray:
    """Σ_i weights_i · sign_i · ε_i, each slice read once (`mirrored_coefficients`; also NS-ES's
    and NSR-ES's update)."""
    unique, coeffs = mirrored_coefficients(offspring, weights)
    return noise.weighted_sum(unique, coeffs, batch_size)


def weighted_sums(
    noise: NoiseTable,
    indices,
    coeffs: np.ndarray,
    batch_size: int,
    coeffs_sq: np.ndarray | None = None,
    squares: bool = True,
) -> tuple[np.ndarray, np.ndarray | None]:
    """(Σ_k c_k ε_k, Σ_k c'_k ε_k²) in float64, c' = `coeffs_sq` or c, reading each slice once and
    at most `batch_size` slices at a time. `squares=False` (ARS, which needs no second moment):
    (Σ_k c_k ε_k, None), the same first sum for half the work."""
    coeffs_sq = coeffs if coeffs_sq is None else coeffs_sq
    first, second = np.zeros(noise.dim), (np.zeros(noise.dim) if squares else None)
    rows = np.empty((min(batch_size, len(indices)), noise.dim), dtype=np.float32)
    for start in range(0, len(indices), batch_size):
        idx, c = indices[start : start + batch_size], np.asarray(coeffs[start : start + batch_size], np.float32)
        for row, i in enumerate(idx):
            rows[row] = noise.get(int(i))
        block = rows[: len(idx)]
        first += c @ block
        if second is not None:
            np.square(block, out=block)
            second += np.asarray(coeffs_sq[start : start + batch_size], np.float32) @ block
    return first, second
