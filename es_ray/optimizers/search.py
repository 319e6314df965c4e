"""Search states: what a worker needs, besides the noise table, to turn an offspring — a noise
index and a sign — into its parameter vector. A strategy hands one over per generation
(`ESOptimizer.search_state`); the driver puts it in the object store once, so what travels is
θ plus at most one d-vector of scales, never λ × d. Only the strategy knows which kind it has.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from es_ray.optimizers.noise import NoiseTable, Perturbation, add_theta


@dataclass(frozen=True)
class IsotropicSearch:
    """x = θ + sign · σ · ε (Canonical ES, OpenAI ES); sign 0 is θ itself."""

    mean: np.ndarray
    sigma: float

    def write(self, noise: NoiseTable | None, p: Perturbation, out: np.ndarray) -> np.ndarray:
        if p.sign == 0:
            add_theta(out, self.mean, copy=True)
            return out
        return noise.perturb(self.mean, p, self.sigma, out=out)

    def mean_scale(self) -> float:
        """The mean per-coordinate mutation scale, for logs: σ."""
        return float(self.sigma)


@dataclass(frozen=True)
class DiagonalSearch:
    """x = θ + sign · s ⊙ ε with a scale per coordinate (sep-CMA-ES: σ·√diag C; SNES: σ)."""

    mean: np.ndarray
    scale: np.ndarray  # float32, one entry per coordinate of θ

    def write(self, noise: NoiseTable | None, p: Perturbation, out: np.ndarray) -> np.ndarray:
        if p.sign == 0:
            np.copyto(out, self.mean)
            return out
        np.multiply(noise.get(p.index), self.scale, out=out)
        if p.sign < 0:
            np.negative(out, out=out)
        out += self.mean
        return out

    def mean_scale(self) -> float:
        return float(np.mean(self.scale, dtype=np.float64))


@dataclass(frozen=True)
class ParentSearch:
    """x = P[parent] + sign · σ · ε with several parents (the Deep GA's truncated population),
    put once per generation as one |P| × d array; an offspring names its parent by position."""

    parents: np.ndarray  # float32, |P| × d; parents[0] is θ
    sigma: float

    @property
    def mean(self) -> np.ndarray:
        return self.parents[0]

    def write(self, noise: NoiseTable | None, p: Perturbation, out: np.ndarray) -> np.ndarray:
        parent = self.parents[p.parent]
        if p.sign == 0:
            np.copyto(out, parent)
            return out
        np.multiply(noise.get(p.index), np.float32(p.sign * self.sigma), out=out)
        out += parent
        return out

    def mean_scale(self) -> float:
        return self.sigma
