"""Part f: sep-CMA-ES and SNES against pycma (CMA_diagonal=True) and EvoTorch's SNES, function
evaluations to 1e-8 on the 20-D sphere and ellipsoid."""

from __future__ import annotations

import logging
import statistics

import numpy as np


def strategy_references(seeds: int, dim: int = 20, budget: int = 30_000) -> dict:
    """Function evaluations until the best offspring is below 1e-8, on `dim`-D sphere and
    ellipsoid (condition 1e6): es_ray's sep-CMA-ES against pycma (CMA_diagonal=True) and
    es_ray's SNES against EvoTorch's, same start (1), σ_0 (0.5) and λ (4 + ⌊3 ln d⌋)."""
    import cma
    import torch
    from evotorch import Problem
    from evotorch.algorithms import SNES as EvoTorchSNES

    from es_ray.optimizers import SNES, SepCMAES
    from es_ray.optimizers.noise import NoiseTable, make_table

    lam, weights = 4 + int(3 * np.log(dim)), 10 ** (6 * np.arange(dim) / (dim - 1))
    problems = {
        "sphere": lambda x: float(np.sum(np.asarray(x, np.float64) ** 2)),
        "ellipsoid": lambda x: float(np.sum(weights * np.asarray(x, np.float64) ** 2)),
    }
    noise = NoiseTable(make_table(2_000_000, 0), dim)

    def ours(make, f, seed):
        opt, rng, evals = make(), np.random.default_rng(seed), 0
        while evals < budget:
            offspring = opt.ask(rng)
            scores = [-f(opt.candidate(p)) for p in offspring]
            evals += lam
            opt.tell(offspring, scores)
            if -max(scores) < 1e-8:
                break
        return evals

    def pycma(f, seed):
        es = cma.CMAEvolutionStrategy(
            np.ones(dim),
            0.5,
            {
                "CMA_diagonal": True,
                "seed": seed + 1,
                "verbose": -9,
                "popsize": lam,
                "ftarget": 1e-8,
                "maxfevals": budget,
            },
        )
        while not es.stop():
            x = es.ask()
            es.tell(x, [f(v) for v in x])
        return es.result.evaluations

    def evotorch(f, seed):
        torch.manual_seed(seed)
        problem = Problem(
            "min",
            lambda x: torch.tensor(f(x.numpy())),
            solution_length=dim,
            initial_bounds=(-1, 1),
            dtype=torch.float64,
            vectorized=False,
        )
        searcher, evals = (
            EvoTorchSNES(problem, stdev_init=0.5, popsize=lam, center_init=torch.ones(dim, dtype=torch.float64)),
            0,
        )
        while evals < budget:
            searcher.step()
            evals += lam
            if float(searcher.status["pop_best_eval"]) < 1e-8:
                break
        return evals

    logging.getLogger("evotorch").setLevel(logging.WARNING)
    out = {}
    for name, f in problems.items():
        runs = {
            "sep_cma_es": [
                ours(lambda: SepCMAES(np.ones(dim, np.float32), noise, lam, 0.5), f, s) for s in range(seeds)
            ],
            "pycma_diagonal": [pycma(f, s) for s in range(seeds)],
            "snes": [ours(lambda: SNES(np.ones(dim, np.float32), noise, lam, 0.5), f, s) for s in range(seeds)],
            "evotorch_snes": [evotorch(f, s) for s in range(seeds)],
        }
        out[name] = {k: {"median": statistics.median(v), "runs": v} for k, v in runs.items()}
    return out
