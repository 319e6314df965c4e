"""Noise from counters: ε made on demand from (noise seed, offspring index), no table.

    ε(i)[layer l] = standard_normal(n_l) of Generator(Philox(key = (seed, i), counter = (0, l, 0, 0)))

A counter-based generator (Salmon et al. 2011, Philox-4×64) is a pure function of its key and
counter: ε of offspring i, layer l, is the same bits wherever and whenever it is made (for the
pinned NumPy: `Generator.standard_normal` is NumPy's ziggurat, as the shared table's is). Each
layer is a stream of its own (its own counter block), so a layer's noise is made alone, straight
into that layer's parameters, with scratch of one layer and never the whole ε: a network of any
size needs no table as large as itself. Offspring indices range over [0, 2⁶³), so no two
offspring of a run share their noise by accident, as slices of a table may overlap.

`CounterNoise` serves what the strategies and the workers ask of `NoiseTable`
(es_ray.optimizers.noise): `sample_indices`, `get`, `perturb`, `weighted_sum`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from es_ray.optimizers.noise import SUM_BLOCK, Perturbation, add_theta

INDEX_RANGE = 1 << 63  # offspring indices are drawn from [0, INDEX_RANGE)


def keyed_generator(seed: int, index: int, stream: int) -> np.random.Generator:
    """Stream `stream` of the key (seed, index): Philox-4×64 keyed by both, its counter starting
    at (0, stream, 0, 0). Its draws made a block at a time are the same bits as made at once."""
    key = np.array([int(seed) % (1 << 64), int(index) % (1 << 64)], dtype=np.uint64)
    counter = np.array([0, stream, 0, 0], dtype=np.uint64)
    return np.random.Generator(np.random.Philox(key=key, counter=counter))


def keyed_normal(seed: int, index: int, stream: int, out: np.ndarray) -> np.ndarray:
    """Fill `out` (float32) with N(0, 1) draws of stream `stream` of the key (seed, index)."""
    return keyed_generator(seed, index, stream).standard_normal(out.size, dtype=np.float32, out=out)


def counter_indices(rng: np.random.Generator, n: int) -> np.ndarray:
    """`n` offspring indices for noise from counters, from [0, INDEX_RANGE)."""
    return rng.integers(0, INDEX_RANGE, size=n, dtype=np.int64)


def layer_sizes(shapes: Sequence[tuple[int, ...]]) -> list[int]:
    """The flat size of each parameter array, in θ's order (a scalar is one entry)."""
    return [int(np.prod(s, dtype=np.int64)) for s in shapes]


class CounterNoise:
    """ε(index) for θ made of parameter arrays of `shapes`, keyed by `seed`."""

    table = None  # no table: workers and tools that ask for one see there is none

    def __init__(self, seed: int, shapes: Sequence[tuple[int, ...]]):
        self.seed = int(seed) % (1 << 64)
        sizes = layer_sizes(shapes)
        self.dim = int(sum(sizes))
        bounds = np.concatenate([[0], np.cumsum(sizes, dtype=np.int64)]).astype(np.int64)
        self.layers = [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]

    def sample_indices(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return counter_indices(rng, n)

    def layer(self, index: int, layer: int, out: np.ndarray) -> np.ndarray:
        """Write ε(index)'s layer `layer` (its flat entries) into `out` (float32, that size)."""
        return keyed_normal(self.seed, index, layer, out)

    def get(self, index: int) -> np.ndarray:
        """ε(index), all of it (a new array: for the strategies' few whole vectors)."""
        out = np.empty(self.dim, dtype=np.float32)
        for k, (a, b) in enumerate(self.layers):
            self.layer(index, k, out[a:b])
        return out

    def perturb(self, theta: np.ndarray, p: Perturbation, sigma: float, out: np.ndarray) -> np.ndarray:
        """Write θ + sign·σ·ε into `out`, one layer at a time: the same arithmetic per entry as
        the table's (ε·(sign·σ), then + θ), so a layer's scratch is `out`'s own slice."""
        if p.sign == 0:
            add_theta(out, theta, copy=True)
            return out
        scale = np.float32(p.sign * sigma)
        for k, (a, b) in enumerate(self.layers):
            part = self.layer(p.index, k, out[a:b])
            part *= scale
            add_theta(part, theta[a:b])
        return out

    def accumulate(self, indices, coeffs, visit) -> None:
        """`visit(lo, hi, z)` for blocks [lo, hi) covering [0, dim), z = Σ_k coeffs_k ·
        ε(indices_k)[lo:hi] summed in the terms' order: the same bits as `weighted_sum`'s, with
        two blocks of scratch a thread instead of a d-vector and a layer. Each term's layer is
        drawn from its own generator a block at a time (the same draws as at once). The layers
        are shared out over threads as in `weighted_sum`: `visit` is called from several
        threads, on disjoint blocks."""
        terms = [(int(i), np.float32(c)) for i, c in zip(indices, coeffs, strict=True)]

        def run(share: list[int]) -> None:
            widest = min(SUM_BLOCK, max((self.layers[k][1] - self.layers[k][0] for k in share), default=0))
            z, scratch = np.empty(widest, dtype=np.float32), np.empty(widest, dtype=np.float32)
            for k in share:
                a, b = self.layers[k]
                streams = [(keyed_generator(self.seed, i, k), c) for i, c in terms]
                for lo in range(a, b, SUM_BLOCK):
                    hi = min(lo + SUM_BLOCK, b)
                    block, eps = z[: hi - lo], scratch[: hi - lo]
                    block.fill(0)
                    for stream, c in streams:
                        stream.standard_normal(hi - lo, dtype=np.float32, out=eps)
                        eps *= c
                        block += eps
                    visit(lo, hi, block)

        self._over_threads(run)

    def weighted_sum(self, indices, coeffs, batch_size: int | None = None) -> np.ndarray:
        """Σ_k coeffs_k · ε(indices_k), layer by layer with one layer's scratch: one term after
        the other (batch_size None; the layers shared out over SUM_THREADS threads), or at most
        `batch_size` rows of a layer stacked per matrix product (OpenAI ES's λ/2)."""
        total = np.zeros(self.dim, dtype=np.float32)
        widest = max((b - a for a, b in self.layers), default=0)
        if batch_size is None:
            self._sum_layers(indices, coeffs, total)
            return total
        rows = np.empty((min(batch_size, len(indices)), widest), dtype=np.float32)
        for k, (a, b) in enumerate(self.layers):
            for start in range(0, len(indices), batch_size):
                idx = indices[start : start + batch_size]
                c = np.asarray(coeffs[start : start + batch_size]).astype(np.float32)
                block = rows[: len(idx), : b - a]
                for row, i in enumerate(idx):
                    self.layer(int(i), k, block[row])
                total[a:b] += c @ block
        return total

    def _sum_layers(self, indices, coeffs, total: np.ndarray) -> None:
        """total[layer] = Σ_k coeffs_k · ε(indices_k)[layer], each layer's terms in their order,
        the layers shared out over threads: making ε is most of the update's time, NumPy's
        generators let go of the GIL as they fill, and the update runs while the workers wait
        for θ_{t+1}, so their cores are free. A layer is summed by one thread in the same order
        as by one thread alone: the same bits with any number of threads."""
        terms = [(int(i), np.float32(c)) for i, c in zip(indices, coeffs, strict=True)]

        def run(share: list[int]) -> None:
            widest = max((self.layers[k][1] - self.layers[k][0] for k in share), default=0)
            scratch = np.empty(widest, dtype=np.float32)
            for k in share:
                a, b = self.layers[k]
                eps, part = scratch[: b - a], total[a:b]
                for i, c in terms:
                    part += c * self.layer(i, k, eps)

        self._over_threads(run)

    def _over_threads(self, run) -> None:
        """`run(share)` for shares of the layers, one a thread (SUM_THREADS of them, the widest
        layers first, each to the least loaded thread); one share where threads would not pay."""
        order = sorted(range(len(self.layers)), key=lambda k: self.layers[k][0] - self.layers[k][1])  # widest first
        threads = min(sum_threads(), len(order))
        if threads <= 1 or self.dim < SUM_THREADED_FROM:
            shares = [order]
        else:  # the widest layers first, each to the least loaded thread
            shares, loads = [[] for _ in range(threads)], [0] * threads
            for k in order:
                t = loads.index(min(loads))
                shares[t].append(k)
                loads[t] += self.layers[k][1] - self.layers[k][0]
        if len(shares) == 1:
            run(shares[0])
            return
        with ThreadPoolExecutor(len(shares), thread_name_prefix="es_ray-noise-sum") as pool:
            for done in [pool.submit(run, share) for share in shares]:
                done.result()


SUM_THREADED_FROM = 1 << 20  # a smaller θ's update is over before threads would pay


def sum_threads() -> int:
    """The threads of an update's sum: the CPUs this process may run on, at most 8 (each holds
    one layer's scratch)."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cpus = os.cpu_count() or 1
    return max(1, min(8, cpus))
