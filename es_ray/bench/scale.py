"""`python -m es_ray.bench.scale`: what a generation costs es_ray and Ray on many workers.

    python -m es_ray.bench.scale --workers 8 16 32 64 128 [--generations 4] [--per-node 16]
                                 [--median 0.5 --sigma 0.5 | --recorded FILE.json] [--lam N] [--json OUT]

For each W: a `ray.cluster_utils.Cluster` of ⌈W / per-node⌉ nodes with logical CPUs (and a head
with none), then one ordinary es_ray run on it (`es_ray.train`: the real Worker, pool, chunking,
noise table and failure handling) whose candidates sleep (es_ray.bench.sleeping), λ = 2W unless
--lam is given. Per measured generation (the first is the warm-up, not counted):

- wall: the generation as the caller sees it, row to row;
- zero-cost makespan: the same durations dealt by the same policy with no framework cost;
- bound: max(Σ durations / W, the longest);
- framework efficiency = zero-cost makespan / wall; scheduling efficiency = bound / zero-cost;
- the driver's CPU-seconds, the requests (chunks) it sent, the bytes of its messages;
- a worker's memory (USS), once.

On one machine every node's raylet shares the same cores, which a real cluster would not:
`--per-node` lets the same W run on one node or on many, to tell the two apart. The run's
noise table is small (its size does not change the dispatch). Reads no torch.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil

from es_ray.bench.sleeping import episode_duration, oracle_bound, zero_cost_makespan
from es_ray.seeding import TRAIN_EPISODE, episode_seed

OBJECTIVE = "es_ray.bench.sleeping:sleep_episode"


def measure(workers: int, lam: int, generations: int, per_node: int, spec: dict, dim: int, out: Path) -> dict:
    """One run of `lam` sleeping candidates a generation on `workers` workers; its figures."""
    import ray
    from ray import cloudpickle
    from ray.cluster_utils import Cluster

    from es_ray.api import train
    from es_ray.optimizers.noise import Perturbation
    from es_ray.play.protocol import Offspring, Score, Task, TaskResult
    from es_ray.runtime.pool import IN_FLIGHT_PER_WORKER, chunk_sizes

    nodes = math.ceil(workers / per_node)
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0, "include_dashboard": False})
    for k in range(nodes):
        cluster.add_node(num_cpus=min(per_node, workers - k * per_node))
    cluster.wait_for_nodes()
    seed = 0
    overrides = {
        "seed": seed,
        "objective.function": OBJECTIVE,
        "objective.dim": dim,
        "objective.kwargs": spec,
        "optimizer.name": "canonical",
        "optimizer.lam": lam,
        "optimizer.mu": max(1, lam // 4),
        "optimizer.sigma": 0.1,
        "workers.num": workers,
        "eval.episodes": 0,
        "noise.size": 1_000_000,
        "checkpoint.every": None,
        "stop.generations": generations + 2,  # the callbacks see every row but the last; the first is the warm-up
        "stop.eval_return": None,
    }
    marks: list[dict] = []
    memory: list[float] = []

    def observe(row):
        info = json.loads((out / "run.json").read_text())
        driver = psutil.Process(info["driver_pid"])
        cpu = driver.cpu_times()
        marks.append({"t": time.perf_counter(), "driver_cpu": cpu.user + cpu.system, "generation": row["generation"]})
        if not memory:
            for w in info["workers"][:8]:
                try:
                    memory.append(psutil.Process(w["pid"]).memory_full_info().uss / 2**20)
                except psutil.Error:
                    pass

    t0 = time.perf_counter()
    try:
        train(overrides=overrides, out=out, address=cluster.address, callbacks=[observe], echo=lambda _: None)
    finally:
        ray.shutdown()
        cluster.shutdown()
    chunks = chunk_sizes(lam, workers, None)
    # the messages' sizes, as pickled for Ray: one task per chunk out, one result per chunk back
    task = Task(1, None, tuple(Offspring(k, Perturbation(10**8, 1), 2**31) for k in range(max(chunks))))
    result = TaskResult(1, 0, tuple(Score(k, -1.0, 1, 1) for k in range(max(chunks))))
    per_offspring_out = len(cloudpickle.dumps(task)) / max(chunks)
    per_offspring_back = len(cloudpickle.dumps(result)) / max(chunks)
    gens = []
    for before, after in zip(marks, marks[1:], strict=False):
        g = after["generation"]
        durations = np.array([episode_duration(episode_seed(seed, TRAIN_EPISODE, g, k), **spec) for k in range(lam)])
        wall = after["t"] - before["t"]
        zero = zero_cost_makespan(durations, chunks, workers, IN_FLIGHT_PER_WORKER)
        bound = oracle_bound(durations, workers)
        gens.append(
            {
                "generation": g,
                "wall_s": wall,
                "zero_cost_makespan_s": zero,
                "bound_s": bound,
                "framework_efficiency": zero / wall,
                "scheduling_efficiency": bound / zero,
                "driver_cpu_s": after["driver_cpu"] - before["driver_cpu"],
            }
        )
    med = {k: statistics.median(g[k] for g in gens) for k in gens[0] if k != "generation"} if gens else {}
    return {
        "workers": workers,
        "lambda": lam,
        "nodes": nodes,
        "per_node": per_node,
        "distribution": spec,
        "generations": gens,
        "median": med,
        "requests_per_generation": len(chunks),
        "driver_bytes_out_per_generation": per_offspring_out * lam + dim * 4,  # the tasks, and θ put once
        "driver_bytes_back_per_generation": per_offspring_back * lam,
        "worker_uss_mib": statistics.median(memory) if memory else None,
        "run_s": time.perf_counter() - t0,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m es_ray.bench.scale", description=__doc__.split("\n\n")[0])
    p.add_argument("--workers", type=int, nargs="+", default=[8, 16, 32, 64])
    p.add_argument("--generations", type=int, default=4, help="measured generations (besides a warm-up)")
    p.add_argument("--per-node", type=int, default=16, help="logical CPUs (workers) per node")
    p.add_argument("--lam", type=int, help="candidates per generation (default: 2 per worker, as the paper)")
    p.add_argument("--median", type=float, default=0.5, help="lognormal episode time: its median, s")
    p.add_argument("--sigma", type=float, default=0.5, help="lognormal episode time: σ of its log")
    p.add_argument("--recorded", help='episode times recorded from real runs: a JSON file {"seconds": [...]}')
    p.add_argument("--dim", type=int, default=1000, help="parameters of θ (what is put each generation)")
    p.add_argument("--json", help="write every figure here")
    args = p.parse_args(argv)
    spec = (
        {"recorded": str(Path(args.recorded).resolve())}
        if args.recorded
        else {"median": args.median, "sigma": args.sigma}
    )
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for w in args.workers:
            lam = args.lam or 2 * w
            print(f"W = {w}, λ = {lam}: starting {math.ceil(w / args.per_node)} nodes …", flush=True)
            r = measure(w, lam, args.generations, args.per_node, spec, args.dim, Path(tmp) / f"w{w}")
            m = r["median"]
            uss = r["worker_uss_mib"] or float("nan")
            print(
                f"W = {w:4d}, λ = {lam:4d}, {r['nodes']} nodes: wall {m['wall_s']:.2f} s, "
                f"zero-cost {m['zero_cost_makespan_s']:.2f} s, bound {m['bound_s']:.2f} s; "
                f"framework efficiency {m['framework_efficiency']:.2f}, scheduling {m['scheduling_efficiency']:.2f}; "
                f"driver {m['driver_cpu_s']:.2f} CPU-s a generation, {r['requests_per_generation']} requests; "
                f"worker USS {uss:.0f} MiB",
                flush=True,
            )
            results.append(r)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
