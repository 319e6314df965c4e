"""How fast ε can be had, one core: a slice of the shared table against generators keyed by
(seed, offspring index), for θ of the Nature network's 1.7M parameters (medians of 9).

    python benchmarks/noise_speed.py [--dim 1700000]

- slice_copy: np.copyto of a table slice (what a worker reads with noise.source: table);
- philox_normal: NumPy's Generator(Philox(key)).standard_normal, float32 (noise.source: counter);
- sfc_normal: the same with SFC64 seeded by [seed, index] (not counter-based: no layer offsets);
- torch_randn: torch.randn with a CPU Generator seeded per offspring (MT19937, vectorised
  Box–Muller whose bits follow ATen's CPU capability).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np


def timed(f, n: int = 9) -> float:
    times = []
    for _ in range(n):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--dim", type=int, default=1_700_000)
    d = p.parse_args().dim
    import torch

    torch.set_num_threads(1)
    table = np.random.default_rng(0).standard_normal(max(30_000_000, 2 * d), dtype=np.float32)
    out, out_t, k = np.empty(d, np.float32), torch.empty(d), [0]

    def slice_copy():
        k[0] = (k[0] + 7919) % (table.size - d)
        np.copyto(out, table[k[0] : k[0] + d])

    def philox_normal():
        k[0] += 1
        np.random.Generator(np.random.Philox(key=[7, k[0]])).standard_normal(d, dtype=np.float32, out=out)

    def sfc_normal():
        k[0] += 1
        np.random.Generator(np.random.SFC64([7, k[0]])).standard_normal(d, dtype=np.float32, out=out)

    def torch_randn():
        k[0] += 1
        torch.randn(d, generator=torch.Generator().manual_seed(k[0]), out=out_t)

    for f in (slice_copy, philox_normal, sfc_normal, torch_randn) * 2:  # each twice, in turn
        s = timed(f)
        print(f"{f.__name__:14s} {1000 * s:7.2f} ms  {4 * d / s / 1e9:6.2f} GB/s of float32", flush=True)


if __name__ == "__main__":
    main()
