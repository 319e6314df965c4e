"""Training frames/s per core on Pong with the Nature network, noise from the table against
noise from counters (noise.source), the two in turns, one worker per core.

    python benchmarks/counter_vs_table.py [--rounds 3] [--generations 3] [--lam 16] [--cap 1000]

Each round trains a fresh run of each source for --generations generations after a warm-up
(es_ray.bench.generations.es_generations: λ, μ = λ/16, episodes capped at --cap steps, no
evaluation worker) and records its median frames/s per core and the workers' time split
(where perturbing, the making of ε with counters, shows). Prints the median of the rounds for
each source and their ratio.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import statistics
import tempfile


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--generations", type=int, default=3)
    p.add_argument("--lam", type=int, default=16)
    p.add_argument("--cap", type=int, default=1000)
    p.add_argument("--json", help="write every round here")
    args = p.parse_args()
    import ray

    from es_ray.bench.generations import es_generations

    cores = os.cpu_count() or 1
    ray.init(address="local", num_cpus=cores, include_dashboard=False, logging_level=logging.WARNING)
    rounds: dict[str, list[dict]] = {"table": [], "counter": []}
    try:
        for k in range(args.rounds):
            for source in rounds:
                with tempfile.TemporaryDirectory() as tmp:
                    result, driver = es_generations(
                        cores,
                        args.lam,
                        args.cap,
                        args.generations,
                        25_000_000,
                        f"{tmp}/run",
                        (f"noise.source={source}",),
                    )
                    ray.get(driver.shutdown.remote())
                    ray.kill(driver)
                rounds[source].append(result)
                print(
                    f"round {k} {source:7s}: {result['frames_per_s_per_core']:.0f} frames/s per core; "
                    f"worker time {result['worker_time']}",
                    flush=True,
                )
    finally:
        ray.shutdown()
    median = {s: statistics.median(r["frames_per_s_per_core"] for r in rs) for s, rs in rounds.items()}
    print(
        f"median frames/s per core: table {median['table']:.0f}, counter {median['counter']:.0f}, "
        f"counter / table {median['counter'] / median['table']:.3f}"
    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "rounds": rounds, "median": median}, f, indent=1)


if __name__ == "__main__":
    main()
