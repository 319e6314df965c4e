"""Part k of `python -m es_ray.bench`: what es_ray's dealing costs in itself, with no framework
cost at all — the scheduling efficiency (the bound max(Σ/W, the longest) over the zero-cost
makespan) of the one dealer (es_ray.runtime.dealing, driven by es_ray.bench.model with every
cost zero), for each recorded episode-time distribution, W and λ, dealt directly and through
node dispatchers; beside it the same draws dealt with two chunks in flight a worker from the
start (the dealing before greedy) and by greedy list scheduling of single candidates. Medians
over `draws` generations (each a fresh draw of λ episode times). No Ray."""

from __future__ import annotations

import statistics

import numpy as np

from es_ray.bench.model import DATA
from es_ray.bench.simulation import Costs, simulate
from es_ray.bench.sleeping import episode_duration, oracle_bound

RECORDED = ("pong_late_scripted", "pong_early", "qbert_early", "halfcheetah_early")
# The chunks a worker holds at once as the pool decides on a cluster (es_ray.runtime.dealing.Pace):
# HalfCheetah's 33 ms episodes are under 20 round trips of a few ms, the Atari ones are not.
IN_FLIGHT = {"halfcheetah_early": 2}


def scheduling(
    workers=(64, 128, 400, 1440), draws: int = 9, per_node: int = 72, recorded=RECORDED, lams=None
) -> list[dict]:
    rows = []
    for name in recorded:
        spec = {"recorded": str(DATA / f"{name}.json")}
        for w in workers:
            for lam in lams or (2 * w, 798):
                for mode in ("direct", "per_node"):
                    now, before, greedy = [], [], []
                    for gen in range(draws):
                        d = np.array([episode_duration(10**6 * gen + k, **spec) for k in range(lam)])
                        bound = oracle_bound(d, w)
                        now.append(bound / simulate(d, w, per_node, mode, None, Costs(), IN_FLIGHT.get(name, 1)))
                        before.append(bound / simulate(d, w, per_node, mode, None, Costs(), 2))
                        greedy.append(bound / simulate(d, w, w, "direct", 1, Costs(), 1))
                    rows.append(
                        {
                            "recorded": name,
                            "workers": w,
                            "lambda": lam,
                            "dispatch": mode,
                            "in_flight": IN_FLIGHT.get(name, 1),
                            "scheduling_efficiency": statistics.median(now),
                            "two_in_flight": statistics.median(before),
                            "greedy_list": statistics.median(greedy),
                            "draws": draws,
                        }
                    )
    return rows
