"""Bytes on the wire a generation, with θ_t put by the driver and with θ held on the nodes
(`workers.theta: driver` against `node`), at θ of d parameters.

    python benchmarks/theta_wire.py --dims 1700000 124000000 [--generations 3] [--json OUT]

A `ray.cluster_utils.Cluster` of a head (no CPUs: the driver's) and two nodes of one worker
each, each node's object store room for θ three times; one es_ray run per (d, workers.theta), in
turn, of Canonical ES (λ = 4, μ = 2, counter noise: no table at any d) on candidates that sleep
10 ms (es_ray.bench.sleeping), so that only what es_ray and Ray send counts. Per generation
(after a warm-up) it reads the kernel's TCP counters (`ss`) of every process of the cluster
(raylets, GCS, the driver, dispatchers, workers: this process's children) and of the driver's
process alone, and reports the bytes sent: with `driver` each node fetches θ_t (4·d bytes) from
the driver's node every generation; with `node` what crosses is the step plan and the batches,
whatever d.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import psutil

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def cluster_pids() -> set[int]:
    return {p.pid for p in psutil.Process(os.getpid()).children(recursive=True)}


def measure(dim: int, theta: str, generations: int, out: Path) -> dict:
    import ray
    from ray.cluster_utils import Cluster

    from es_ray.api import train
    from es_ray.bench.scale import socket_bytes

    # cluster_utils' nodes default to 150 MiB object stores, too small for θ_t at d = 124M
    store = max(2**28, 3 * 4 * dim)
    head = {"num_cpus": 0, "include_dashboard": False, "object_store_memory": store}
    cluster = Cluster(initialize_head=True, head_node_args=head)
    for _ in range(2):
        cluster.add_node(num_cpus=1, object_store_memory=store)
    cluster.wait_for_nodes()
    overrides = {
        "seed": 0,
        "objective.function": "es_ray.bench.sleeping:sleep_episode",
        "objective.dim": dim,
        "objective.kwargs": {"median": 0.01, "sigma": 0.1},
        "optimizer.name": "canonical",
        "optimizer.lam": 4,
        "optimizer.mu": 2,
        "optimizer.sigma": 0.01,
        "noise.source": "counter",
        "workers.num": 2,
        "workers.theta": theta,
        "workers.dispatch": "per_node",
        "eval.episodes": 0,
        "checkpoint.every": None,
        "stop.generations": generations + 2,  # the first is the warm-up, the callbacks miss the last
        "stop.eval_return": None,
    }
    marks = []

    def observe(row):
        info = json.loads((out / "run.json").read_text())
        marks.append((time.perf_counter(), socket_bytes(cluster_pids()), socket_bytes(info["driver_pid"])))

    try:
        t0 = time.perf_counter()
        run = train(overrides=overrides, out=out, address=cluster.address, callbacks=[observe], echo=lambda _: None)
        run_s = time.perf_counter() - t0
        theta_norm = run.metrics[-1]["theta_norm"]
    finally:
        ray.shutdown()
        cluster.shutdown()
    gens = [
        {
            "wall_s": b[0] - a[0],
            "cluster_sent": b[1][0] - a[1][0],
            "driver_sent": b[2][0] - a[2][0],
            "driver_received": b[2][1] - a[2][1],
        }
        for a, b in zip(marks, marks[1:], strict=False)
    ]
    median = {k: statistics.median(g[k] for g in gens) for k in gens[0]}
    return {"dim": dim, "theta": theta, "generations": gens, "median": median, "run_s": run_s, "theta_norm": theta_norm}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--dims", type=int, nargs="+", default=[1_700_000, 124_000_000])
    p.add_argument("--generations", type=int, default=3, help="measured generations (besides a warm-up)")
    p.add_argument("--json", help="write the figures here")
    args = p.parse_args(argv)
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for dim in args.dims:
            for theta in ("driver", "node"):
                print(f"d = {dim:,}, workers.theta: {theta} …", flush=True)
                r = measure(dim, theta, args.generations, Path(tmp) / f"{dim}-{theta}")
                m = r["median"]
                print(
                    f"  a generation {m['wall_s']:.2f} s: the cluster sent {m['cluster_sent'] / 1e6:.2f} MB "
                    f"(θ is {4 * dim / 1e6:.1f} MB), the driver's process {m['driver_sent'] / 1e3:.1f} kB out, "
                    f"{m['driver_received'] / 1e3:.1f} kB in; final ‖θ‖ {r['theta_norm']:.6f}",
                    flush=True,
                )
                results.append(r)
                if args.json:
                    Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
