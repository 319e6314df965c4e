"""Low-rank perturbations (EGGROLL: Sarkar et al. 2025, "Evolution Strategies at the Hyperscale").

With `optimizer.noise: lowrank` an offspring's ε is no longer d numbers of the table but

    for every weight matrix W (out × in; a convolution viewed as out × in·kh·kw):
        ε_W = A Bᵀ / √r,   A: out × r,  B: in × r                     (EGGROLL eq. 4)
    for every vector (biases, VBN shifts and scales): ε_v, full rank

with A, B and ε_v read one after the other from the noise table at the offspring's index, so an
offspring is still (index, sign) and its noise slice holds Σ r·(out + in) + Σ |v| numbers
(`noise_dim`, about 6,300 for the Nature network at r = 1 against its 1.7M parameters). The
entries of A Bᵀ/√r have mean 0 and variance 1, as those of full-rank ε.

`LowRankNoise` has the interface of `es_ray.optimizers.noise.NoiseTable`, with `get` giving the full ε
(for strategies and workers that need the vector), and an update Σ_k c_k ε_k computed from the
factors, matrix by matrix, as (A_1 … A_n)·diag(c)·(B_1 … B_n)ᵀ / √r: n × noise_dim numbers are
read, nothing n × d exists. A worker in lockstep (es_ray.play.lockstep) never builds ε at all.
With `noise.source: counter` the slice is made from counters instead (`CounterLowRankNoise`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from es_ray.config import Config, noise_seed
from es_ray.optimizers.counter_noise import CounterNoise, counter_indices, keyed_normal
from es_ray.optimizers.noise import SUM_BLOCK, NoiseTable, add_theta

NOISE_KINDS = ("full", "lowrank")


@dataclass(frozen=True)
class Block:
    """One parameter tensor of the flat θ: θ[offset : offset + rows·cols] is a rows × cols
    matrix (row-major, as torch lays out a weight) or, with cols 0, a vector of `rows`."""

    offset: int
    rows: int
    cols: int

    @property
    def size(self) -> int:
        return self.rows * max(self.cols, 1)

    @property
    def is_matrix(self) -> bool:
        return self.cols > 0


class LowRankLayout:
    """Where each block's factors sit in an offspring's noise slice: for a matrix A (rows × r)
    then B (cols × r), for a vector its ε_v."""

    def __init__(self, shapes: Sequence[tuple[int, ...]], rank: int):
        if rank < 1:
            raise ValueError(f"rank {rank} is below 1")
        self.rank, self.blocks, self.noise_offsets = rank, [], []
        offset = noise_offset = 0
        for shape in shapes:
            rows = int(shape[0])
            cols = int(np.prod(shape[1:])) if len(shape) > 1 else 0
            block = Block(offset, rows, cols)
            self.blocks.append(block)
            self.noise_offsets.append(noise_offset)
            offset += block.size
            noise_offset += rank * (rows + cols) if block.is_matrix else rows
        self.dim, self.noise_dim = offset, noise_offset
        self.inv_sqrt_rank = np.float32(1.0 / np.sqrt(rank))

    def factors(self, z: np.ndarray, i: int) -> tuple[np.ndarray, np.ndarray] | np.ndarray:
        """Block i's (A, B), or its vector ε_v, as views of the noise slice z."""
        block, start, r = self.blocks[i], self.noise_offsets[i], self.rank
        if not block.is_matrix:
            return z[start : start + block.rows]
        a = z[start : start + block.rows * r].reshape(block.rows, r)
        b = z[start + block.rows * r : start + r * (block.rows + block.cols)].reshape(block.cols, r)
        return a, b

    def expand(self, z: np.ndarray, out: np.ndarray) -> np.ndarray:
        """The full ε (d numbers) of the noise slice z, written into `out`."""
        for i, block in enumerate(self.blocks):
            target = out[block.offset : block.offset + block.size]
            f = self.factors(z, i)
            if block.is_matrix:
                a, b = f
                np.matmul(a * self.inv_sqrt_rank, b.T, out=target.reshape(block.rows, block.cols))
            else:
                target[:] = f
        return out


class LowRankNoise(NoiseTable):
    """The noise table read as low-rank perturbations of the parameters `layout` describes."""

    def __init__(self, table: np.ndarray, layout: LowRankLayout):
        super().__init__(table, layout.noise_dim)
        self.dim, self.layout = layout.dim, layout  # dim: the parameters', as for a NoiseTable

    def sample_indices(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return rng.integers(0, self.table.size - self.layout.noise_dim + 1, size=n)

    def slice(self, index: int) -> np.ndarray:
        """The offspring's noise slice z: its factors and vector noise, `noise_dim` numbers."""
        return self.table[index : index + self.layout.noise_dim]

    def get(self, index: int) -> np.ndarray:
        return self.layout.expand(self.slice(index), np.empty(self.dim, dtype=np.float32))

    def perturb(self, theta: np.ndarray, p, sigma: float, out: np.ndarray) -> np.ndarray:
        """θ + sign·σ·ε, ε expanded from its factors."""
        if p.sign == 0:
            add_theta(out, theta, copy=True)
            return out
        self.layout.expand(self.slice(p.index), out)
        out *= np.float32(p.sign * sigma)
        add_theta(out, theta)
        return out

    def weighted_sum(self, indices, coeffs, batch_size: int | None = None) -> np.ndarray:
        """Σ_k coeffs_k · ε(indices_k) from the factors: per matrix one (rows × n·r)·(n·r × cols)
        product of the stacked, weighted A's and the stacked B's; `batch_size` is not needed."""
        total = np.empty(self.dim, dtype=np.float32)
        self._sum_blocks(indices, coeffs, lambda block: total[block.offset : block.offset + block.size])
        return total

    def accumulate(self, indices, coeffs, visit) -> None:
        """`visit(lo, hi, z)` for blocks of at most SUM_BLOCK entries, a parameter array after
        the other (see NoiseTable.accumulate): the same bits as `weighted_sum`, with one array's
        scratch (the widest) instead of a d-vector, and `visit`'s own temporaries a block's size,
        not an array's (a language model's embedding is a third of θ)."""
        widest = max((b.size for b in self.layout.blocks), default=0)
        scratch = np.empty(widest, dtype=np.float32)

        def done(block, z: np.ndarray) -> None:
            for lo in range(0, block.size, SUM_BLOCK):
                hi = min(lo + SUM_BLOCK, block.size)
                visit(block.offset + lo, block.offset + hi, z[lo:hi])

        self._sum_blocks(indices, coeffs, lambda block: scratch[: block.size], done)

    def _sum_blocks(self, indices, coeffs, target_of, done=lambda block, z: None) -> None:
        """Each parameter array's Σ_k coeffs_k · ε(indices_k) into `target_of(block)`, then `done(block, it)`."""
        layout = self.layout
        slices = np.stack([self.slice(int(i)) for i in indices])  # n × noise_dim, never n × d
        c = np.asarray(coeffs, dtype=np.float32)
        for i, block in enumerate(layout.blocks):
            start, target = layout.noise_offsets[i], target_of(block)
            if not block.is_matrix:
                target[:] = c @ slices[:, start : start + block.rows]
                done(block, target)
                continue
            r, rows, cols = layout.rank, block.rows, block.cols
            a = slices[:, start : start + rows * r].reshape(-1, rows, r)  # n × rows × r
            b = slices[:, start + rows * r : start + r * (rows + cols)].reshape(-1, cols, r)
            weighted_a = (a * (c * layout.inv_sqrt_rank)[:, None, None]).transpose(1, 0, 2).reshape(rows, -1)
            np.matmul(weighted_a, b.transpose(0, 2, 1).reshape(-1, cols), out=target.reshape(rows, cols))
            done(block, target)


class CounterLowRankNoise(LowRankNoise):
    """Low-rank perturbations whose factors come from counters (`noise.source: counter`): an
    offspring's noise slice z, its factors and vector noise, is stream 0 of the key (seed,
    index) (es_ray.optimizers.counter_noise), made when asked for: `noise_dim` numbers, about
    6,300 for the Nature network at r = 1, and no table."""

    table = None

    def __init__(self, seed: int, layout: LowRankLayout):
        self.seed, self.layout, self.dim = int(seed) % (1 << 64), layout, layout.dim

    def sample_indices(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return counter_indices(rng, n)

    def slice(self, index: int) -> np.ndarray:
        return keyed_normal(self.seed, index, 0, np.empty(self.layout.noise_dim, dtype=np.float32))


def make_noise(table: np.ndarray, shapes: Sequence[tuple[int, ...]], kind: str = "full", rank: int = 1) -> NoiseTable:
    """The noise of a run: the full-rank table (the paper's), or its low-rank reading."""
    if kind == "lowrank":
        return LowRankNoise(table, LowRankLayout(shapes, rank))
    return NoiseTable(table, sum(int(np.prod(s)) for s in shapes))


def noise_of_run(table: np.ndarray, shapes: Sequence[tuple[int, ...]], optimizer) -> NoiseTable:
    """The noise a run's `optimizer:` section asks for (`optimizer.noise`, `optimizer.rank`, for
    a strategy that declares lowrank_noise; others read the table full rank), for the driver
    and every worker alike."""
    rank = optimizer.lowrank_rank
    return make_noise(table, shapes, "full" if rank is None else "lowrank", rank or 1)


def noise_of_config(config: Config, shapes: Sequence[tuple[int, ...]], table: np.ndarray | None):
    """A run's noise, for the driver and every worker alike: ε from counters keyed by the run's
    noise seed (`noise.source: counter`: no table), or read from `table` (None: not yet there)."""
    if config.noise.source == "counter":
        if config.optimizer.lowrank_rank is not None:
            return CounterLowRankNoise(noise_seed(config), LowRankLayout(shapes, config.optimizer.lowrank_rank))
        return CounterNoise(noise_seed(config), shapes)
    return None if table is None else noise_of_run(table, shapes, config.optimizer)
