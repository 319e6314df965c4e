"""The shared noise table (Salimans et al. 2017).

One float32 array of N(0, 1) samples made from a seed. An offspring's noise vector ε is
the slice `table[index : index + dim]`, so an offspring is named by (index, sign) and
workers and driver exchange those two numbers instead of parameter vectors.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_BLOCK = 1 << 24  # entries generated per block, so making a 1 GB table needs no 2 GB temporary


def make_table(size: int, seed: int) -> np.ndarray:
    """`size` float32 N(0, 1) samples, identical for the same (size, seed) on any machine."""
    table = np.empty(size, dtype=np.float32)
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, 0x6E6F6973])))
    for start in range(0, size, _BLOCK):
        stop = min(size, start + _BLOCK)
        rng.standard_normal(stop - start, dtype=np.float32, out=table[start:stop])
    return table


@dataclass(frozen=True)
class Perturbation:
    """θ + sign·σ·ε with ε = table[index : index + dim]; sign 0 means θ itself. `parent` names
    which of the generation's parents θ is, for strategies with several (the Deep GA's)."""

    index: int
    sign: int
    parent: int = 0


SUM_BLOCK = 1 << 18  # entries of Σ c ε made at a time by `accumulate` (1 MiB of float32, twice)


def add_theta(out: np.ndarray, theta: np.ndarray, copy: bool = False) -> None:
    """out += θ (out = θ with `copy`), elementwise: every noise's candidate ends with it."""
    np.copyto(out, theta) if copy else np.add(out, theta, out=out)


class NoiseTable:
    """Read-only view of the table with the two operations ES needs."""

    def __init__(self, table: np.ndarray, dim: int):
        if table.dtype != np.float32 or table.ndim != 1:
            raise ValueError("noise table must be a 1-D float32 array")
        if table.size < dim:
            raise ValueError(f"noise table of {table.size} entries is smaller than the {dim} parameters")
        self.table, self.dim = table, dim

    def sample_indices(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.integers(0, self.table.size - self.dim + 1, size=n)

    def get(self, index: int) -> np.ndarray:
        return self.table[index : index + self.dim]

    def perturb(self, theta: np.ndarray, p: Perturbation, sigma: float, out: np.ndarray) -> np.ndarray:
        """Write θ + sign·σ·ε into `out` without allocating: ε·(sign·σ), then + θ."""
        if p.sign == 0:
            add_theta(out, theta, copy=True)
        else:
            np.multiply(self.get(p.index), np.float32(p.sign * sigma), out=out)
            add_theta(out, theta)
        return out

    def accumulate(self, indices, coeffs, visit) -> None:
        """`visit(lo, hi, z)` for consecutive blocks [lo, hi) covering [0, dim), z = Σ_k coeffs_k ·
        ε(indices_k)[lo:hi] summed one term after the other: the same bits as
        `weighted_sum(indices, coeffs)[lo:hi]`, with two blocks of scratch instead of a d-vector,
        so that a strategy steps θ a block at a time (`z` is scratch: the next block overwrites it)."""
        terms = [(int(i), np.float32(c)) for i, c in zip(indices, coeffs, strict=True)]
        z, scratch = np.empty(min(SUM_BLOCK, self.dim), np.float32), np.empty(min(SUM_BLOCK, self.dim), np.float32)
        for lo in range(0, self.dim, SUM_BLOCK):
            hi = min(lo + SUM_BLOCK, self.dim)
            block, term = z[: hi - lo], scratch[: hi - lo]
            block.fill(0)
            for i, c in terms:
                np.multiply(self.table[i + lo : i + hi], c, out=term)
                block += term
            visit(lo, hi, block)

    def weighted_sum(self, indices, coeffs, batch_size: int | None = None) -> np.ndarray:
        """Σ_k coeffs_k · ε(indices_k): one slice after the other (batch_size None: Canonical
        ES's μ terms, in rank order), or at most `batch_size` slices stacked per matrix product
        (OpenAI ES's λ/2); never λ × d."""
        total = np.zeros(self.dim, dtype=np.float32)
        if batch_size is None:
            for i, c in zip(indices, coeffs, strict=True):
                total += np.float32(c) * self.get(int(i))
            return total
        rows = np.empty((min(batch_size, len(indices)), self.dim), dtype=np.float32)
        for start in range(0, len(indices), batch_size):
            idx, c = indices[start : start + batch_size], np.asarray(coeffs[start : start + batch_size])
            for row, i in enumerate(idx):
                rows[row] = self.get(int(i))
            total += c.astype(np.float32) @ rows[: len(idx)]
        return total
