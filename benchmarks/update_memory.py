"""The memory a strategy's update holds at its peak (`ESOptimizer.apply` of one step plan), in
arrays of θ's size, with noise from counters.

    python benchmarks/update_memory.py [--dim 5000000] [--layers 10]

θ of --dim float32 entries in --layers equal parameter arrays (counters make ε one array at a
time, so the widest array sets their scratch); λ = 8. tracemalloc follows NumPy's allocations:
the peak over the call, less what was held before it, the returned step included. θ itself and
the strategy's state (Adam's moments) are held before and are not counted.
"""

from __future__ import annotations

import argparse
import sys
import tracemalloc
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

CASES = {
    "canonical (μ = 4)": ["optimizer.name=canonical", "optimizer.lam=8", "optimizer.mu=4"],
    "openai, adam": ["optimizer.name=openai", "optimizer.lam=8"],
    "openai, sgd": ["optimizer.name=openai", "optimizer.lam=8", "optimizer.step=sgd"],
    "openai, adam, batch_size 1": ["optimizer.name=openai", "optimizer.lam=8", "optimizer.batch_size=1"],
    "ars (b = 2)": ["optimizer.name=ars", "optimizer.lam=8", "optimizer.top=2"],
}


def peak_of_apply(sets: list[str], dim: int, layers: int) -> float:
    from es_ray.config import load_config
    from es_ray.optimizers import make_optimizer
    from es_ray.optimizers.counter_noise import CounterNoise

    cfg = load_config(None, sets).optimizer
    opt = make_optimizer(cfg, np.zeros(dim, np.float32), CounterNoise(0, [(dim // layers,)] * layers))
    offspring = opt.ask(np.random.default_rng(0))
    plan = opt.plan(offspring, np.arange(len(offspring), dtype=float), 0)
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    opt.apply(plan)
    peak = tracemalloc.get_traced_memory()[1] - before
    tracemalloc.stop()
    return peak / (4 * dim)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--dim", type=int, default=5_000_000)
    p.add_argument("--layers", type=int, default=10)
    args = p.parse_args(argv)
    for name, sets in CASES.items():
        print(f"{name}: {peak_of_apply(sets, args.dim - args.dim % args.layers, args.layers):.2f} θ-sized arrays")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
