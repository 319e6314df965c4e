"""A GPT-2-small-sized language model (124M parameters, random weights, made here) trained by ES
on 2 workers with noise from counters: memory per worker, where a generation's time goes, bytes
on the wire, and θ bit-identical on 1 and 2 workers and after a resume.

    python benchmarks/large_model.py [--generations 3] [--json OUT] [--runs NAME ...] [--no-identity]

The model: GPT-2 small's shape (es_ray.policies.causal_lm.make_random_model: n_embd 768, 12
layers, 12 heads, 1,024 positions, 50,257 tokens of which a character tokenizer uses 96), on
Countdown (3 numbers, the default prompt of 170 characters, 1 problem an episode, 8 new tokens).
Canonical ES, λ = 4, μ = 2, σ = 0.001, `noise.source: counter` (no table). A
`ray.cluster_utils.Cluster` of a head (no CPUs) and two nodes of one worker each, each node's
object store 2 GiB; the driver
(es_ray.runtime.training.Training) runs in this process. Runs, in turn:

1. `workers.theta: node` (the node dispatchers hold θ and apply the driver's step plan), a
   warm-up and --generations measured: per generation the wall, each worker's time making θ + σε
   (noise) and playing (forward passes), the driver's update and the dispatchers', the bytes
   every process of the cluster sent (`ss`), and at the end each worker's memory (USS, PSS, RSS,
   peak RSS, and the most anonymous memory it held at any of the samples taken every 0.1 s from
   its start: `PeakSampler`), the dispatchers' and each node's (`node_memory`: the private
   memory of its raylet and the processes under it, plus the objects alive in its object store);
2. the same with `workers.theta: driver` (θ_t put by the driver, fetched by each node);
3. `workers.theta: node` with both workers on one node;
4. runs 1 and 3 with a 45k-parameter model: what a node holds besides the model, so that
   (node's memory in use − the same with the tiny model) / the model's bytes / its workers is
   what the model costs a worker's node, in models;
5. θ after 2 generations on 1 worker (driver), against run 1's after 2, and against 2 workers
   (node) stopped after 1 generation and resumed for the second.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import psutil

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

MIB = 2**20


def sha(theta: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(theta).tobytes()).hexdigest()[:16]


def memory(pid: int) -> dict:
    """USS, PSS and RSS now, and the peak RSS over the process's life (VmHWM: the shared pages it
    mapped, the node's θ_t among them, count in full)."""
    info = psutil.Process(pid).memory_full_info()
    status = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines() if ":" in line)
    peak = int(status["VmHWM"].split()[0]) * 1024
    return {"uss_mib": info.uss / MIB, "pss_mib": info.pss / MIB, "rss_mib": info.rss / MIB, "peak_rss_mib": peak / MIB}


def smaps(pid: int) -> dict[str, int]:
    """/proc/PID/smaps_rollup in bytes: Anonymous (the process's own heap and arrays), Pss_Shmem
    (its share of the shared memory it maps: the object store's pages), …"""
    out = {}
    for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines()[1:]:
        key, value, *_ = line.split()
        out[key.rstrip(":")] = int(value) * 1024
    return out


def node_memory() -> list[dict]:
    """Each node's memory, from its raylet (which runs the node's object store) and every process
    under it (its workers, its dispatcher, Ray's agents and idle workers):

    - private: their anonymous memory (heaps and arrays, no shared pages);
    - store_used: the bytes of the objects alive in the node's object store (Ray's own count);
    - in_use: the two together, what es_ray and Ray hold on the node;
    - store_touched: the store's pages mapped by these processes (PSS of shared memory): the
      store keeps pages it once used for the next objects, so this is its high-water mark;
    - pss: their PSS."""
    import ray
    from ray._private.internal_api import node_stats

    by_port = {n["NodeManagerPort"]: n for n in ray.nodes() if n["Alive"]}
    nodes = []
    for proc in psutil.process_iter(["cmdline"]):
        cmd = proc.info["cmdline"] or []
        if not cmd or os.path.basename(cmd[0]) != "raylet":
            continue
        listening = {c.laddr.port for c in proc.net_connections("tcp") if c.status == psutil.CONN_LISTEN}
        node = next((by_port[port] for port in listening if port in by_port), None)
        if node is None:  # a raylet of another Ray on this machine
            continue
        store = node_stats(node["NodeManagerAddress"], node["NodeManagerPort"], include_memory_info=False).store_stats
        private = touched = pss = count = 0
        for member in [proc, *proc.children(recursive=True)]:
            try:
                rollup = smaps(member.pid)
            except (FileNotFoundError, ProcessLookupError):
                continue
            private, touched, pss, count = (
                private + rollup["Anonymous"],
                touched + rollup["Pss_Shmem"],
                pss + rollup["Pss"],
                count + 1,
            )
        used = store.object_store_bytes_used + store.object_store_bytes_fallback
        nodes.append(
            {
                "raylet": proc.pid,
                "processes": count,
                "private_mib": private / MIB,
                "store_used_mib": used / MIB,
                "in_use_mib": (private + used) / MIB,
                "store_touched_mib": touched / MIB,
                "pss_mib": pss / MIB,
            }
        )
    return sorted(nodes, key=lambda n: -n["in_use_mib"])


def dispatcher_pids() -> list[int]:
    pids = []
    for proc in psutil.process_iter(["cmdline"]):
        if any("NodeDispatcher" in part for part in proc.info["cmdline"] or ()):
            pids.append(proc.pid)
    return pids


def config(model: Path, theta: str, workers: int, generations: int, checkpoints: bool = False):
    from es_ray.config import load_config

    sets = {
        "seed": 0,
        "llm.model": str(model),
        "llm.problems": 1,
        "llm.max_new_tokens": 8,
        "optimizer.name": "canonical",
        "optimizer.lam": 4,
        "optimizer.mu": 2,
        "optimizer.sigma": 0.001,
        "noise.source": "counter",
        "workers.num": workers,
        "workers.theta": theta,
        "workers.dispatch": "per_node",
        "eval.episodes": 0,
        "checkpoint.every": 1 if checkpoints else None,
        "stop.generations": generations,
        "stop.eval_return": None,
    }
    return load_config(None, [f"{k}={json.dumps(v)}" for k, v in sets.items()])


STORE_BYTES = 2 * 2**30  # each node's object store: room for θ_t three times


def cluster_of(nodes: int, workers_per_node: int = 1):
    """cluster_utils' nodes default to 150 MiB object stores, which cannot hold a 475 MiB θ_t (Ray
    then writes it to a file outside the store and spills): each node here has STORE_BYTES."""
    from ray.cluster_utils import Cluster

    head = {"num_cpus": 0, "include_dashboard": False, "object_store_memory": STORE_BYTES}
    cluster = Cluster(initialize_head=True, head_node_args=head)
    for _ in range(nodes):
        cluster.add_node(num_cpus=workers_per_node, object_store_memory=STORE_BYTES)
    cluster.wait_for_nodes()
    return cluster


class PeakSampler:
    """Every `every_s`, each process under this one (the cluster's raylets and their workers): the
    most anonymous memory (smaps' `Anonymous`: its own heap and arrays, no shared or file pages)
    each pid held at any sample, from the workers' start (loading the model) to the end."""

    def __init__(self, every_s: float = 0.1):
        self.every_s, self.peaks, self.stop = every_s, {}, threading.Event()
        self.thread = threading.Thread(target=self._sample, daemon=True)

    def _sample(self) -> None:
        me = psutil.Process(os.getpid())
        while not self.stop.wait(self.every_s):
            for proc in me.children(recursive=True):
                try:
                    anonymous = smaps(proc.pid)["Anonymous"]
                except (FileNotFoundError, ProcessLookupError, KeyError):
                    continue
                self.peaks[proc.pid] = max(self.peaks.get(proc.pid, 0), anonymous)

    def start(self) -> PeakSampler:
        self.thread.start()
        return self

    def close(self) -> None:
        self.stop.set()
        self.thread.join()

    def peak_mib(self, pid: int) -> float:
        return self.peaks.get(pid, 0) / MIB


def measured_run(model: Path, theta: str, generations: int, out: Path, nodes: int = 2) -> dict:
    """2 workers on `nodes` nodes (2: one each; 1: both on one)."""
    import ray

    from es_ray.bench.scale import socket_bytes
    from es_ray.runtime.training import Training

    cluster = cluster_of(nodes, 2 // nodes)
    ray.init(address=cluster.address, include_dashboard=False, logging_level="ERROR")
    sampler = PeakSampler().start()
    try:
        run = Training(config(model, theta, 2, generations + 1), str(out))
        run.start(None)
        driver_update = []
        apply = run.opt.apply

        def timed_apply(plan):  # the driver's own update, timed
            t0 = time.perf_counter()
            step = apply(plan)
            driver_update.append(time.perf_counter() - t0)
            return step

        run.opt.apply = timed_apply
        pids = {p.pid for p in psutil.Process(os.getpid()).children(recursive=True)} | {os.getpid()}
        gens, hashes = [], []
        for g in range(generations + 1):
            before = socket_bytes(pids)
            t0 = time.perf_counter()
            row = run.step()
            wall = time.perf_counter() - t0
            after = socket_bytes(pids)
            timings = ray.get([m.take_timings.remote() for m in run.pool.members])
            node_update = [ray.get(ref).apply_s for ref in run.pool.held.values()]
            hashes.append(sha(run.opt.theta))
            gens.append(
                {
                    "generation": row["generation"],
                    "wall_s": wall,
                    "noise_s": [t["perturb"] for t in timings],  # θ + σε into the model, counters
                    "forward_s": [t["play"] for t in timings],  # the greedy completions
                    "driver_update_s": driver_update[-1] if driver_update else None,
                    "node_update_s": node_update,  # the dispatchers' (theta: node), from the next sync
                    "cluster_sent_bytes": after[0] - before[0] if before and after else None,
                }
            )
            print(f"  generation {g}: {json.dumps(gens[-1])}", flush=True)
        time.sleep(3.0)  # Ray deletes the objects no one holds a little after their last reference goes
        workers = [{**memory(i.pid), "peak_anonymous_mib": sampler.peak_mib(i.pid)} for i in run.pool.infos]
        dispatchers = [{**memory(pid), "peak_anonymous_mib": sampler.peak_mib(pid)} for pid in dispatcher_pids()]
        driver = memory(os.getpid())
        per_node = node_memory()
        run.close()
    finally:
        sampler.close()
        ray.shutdown()
        cluster.shutdown()
    return {
        "theta": theta,
        "nodes": nodes,
        "num_params": int(run.opt.theta.size),
        "generations": gens,
        "theta_sha256": hashes,
        "workers_memory": workers,
        "dispatchers_memory": dispatchers,
        "driver_memory": driver,
        "nodes_memory": per_node,  # the head's raylet (the driver is not under it) comes last
    }


def identity_runs(model: Path, out: Path) -> dict:
    """θ after 2 generations: 1 worker whose driver puts θ_t; 2 workers whose node holds θ,
    stopped after 1 and resumed."""
    import ray

    from es_ray.runtime.training import Training

    hashes = {}
    cluster = cluster_of(2)
    ray.init(address=cluster.address, include_dashboard=False, logging_level="ERROR")
    try:
        for name, theta, workers in (("one_worker_driver", "driver", 1), ("two_workers_node_resumed", "node", 2)):
            path = out / name
            first = Training(config(model, theta, workers, 2 if workers == 1 else 1, checkpoints=True), str(path))
            first.start(None)
            while not first.step()["stop"]:
                pass
            first.close()
            if workers == 2:  # the second generation from the checkpoint
                resumed = Training(config(model, theta, workers, 2, checkpoints=True), str(path), resume=True)
                resumed.start(None)
                resumed.step()
                hashes[name] = sha(resumed.opt.theta)
                resumed.close()
            else:
                hashes[name] = sha(first.opt.theta)
    finally:
        ray.shutdown()
        cluster.shutdown()
    return hashes


RUNS = {  # name: (workers.theta, nodes for the 2 workers, model)
    "node": ("node", 2, "gpt2-small"),
    "driver": ("driver", 2, "gpt2-small"),
    "node_one_node": ("node", 1, "gpt2-small"),
    "tiny_node": ("node", 2, "tiny"),  # the same processes with a 45k-parameter model: the fixed part
    "tiny_node_one_node": ("node", 1, "tiny"),
}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--generations", type=int, default=3, help="measured generations (besides a warm-up)")
    p.add_argument("--json", help="write the figures here")
    p.add_argument("--runs", nargs="+", choices=RUNS, default=list(RUNS), help="which runs (default: all)")
    p.add_argument("--no-identity", action="store_true", help="skip the θ comparison runs")
    args = p.parse_args(argv)
    from es_ray.policies.causal_lm import make_random_model

    out: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        model = make_random_model(
            Path(tmp) / "gpt2-small", seed=0, n_embd=768, n_layer=12, n_head=12, n_positions=1024, vocab_size=50257
        )
        models = {"gpt2-small": model, "tiny": make_random_model(Path(tmp) / "tiny", seed=0)}
        for name in args.runs:
            theta, nodes, model_name = RUNS[name]
            path = models[model_name]
            print(f"{name}: workers.theta {theta}, 2 workers on {nodes} node(s), {path.name} …", flush=True)
            out[name] = measured_run(path, theta, args.generations, Path(tmp) / f"run-{name}", nodes)
            r = out[name]
            gens = r["generations"][1:]
            print(
                f"  {r['num_params']:,} parameters ({4 * r['num_params'] / MIB:.0f} MiB); a generation "
                f"{statistics.median(g['wall_s'] for g in gens):.1f} s; cluster sent "
                f"{statistics.median(g['cluster_sent_bytes'] for g in gens) / 1e6:.2f} MB a generation; "
                f"workers' USS {[round(m['uss_mib']) for m in r['workers_memory']]} MiB, "
                f"PSS {[round(m['pss_mib']) for m in r['workers_memory']]} MiB, peak anonymous "
                f"{[round(m['peak_anonymous_mib']) for m in r['workers_memory']]} MiB; dispatchers' USS "
                f"{[round(m['uss_mib']) for m in r['dispatchers_memory']]} MiB, peak anonymous "
                f"{[round(m['peak_anonymous_mib']) for m in r['dispatchers_memory']]} MiB; nodes in use "
                f"{[round(n['in_use_mib']) for n in r['nodes_memory']]} MiB (the store "
                f"{[round(n['store_used_mib']) for n in r['nodes_memory']]})",
                flush=True,
            )
        for name in ("node", "node_one_node"):  # what the model adds to a worker's node, in models
            if name not in out or f"tiny_{name}" not in out:
                continue
            big, small = out[name], out[f"tiny_{name}"]
            model_mib = 4 * (big["num_params"] - small["num_params"]) / MIB
            per_worker_node = 2 // big["nodes"]
            added = [
                (b["in_use_mib"] - s["in_use_mib"]) / model_mib / per_worker_node
                for b, s in zip(big["nodes_memory"], small["nodes_memory"], strict=True)
            ][: big["nodes"]]  # the worker nodes (the head, with no workers, comes last)
            out[f"models_per_worker_{name}"] = added
            print(f"  {name}: the model adds {[round(a, 2) for a in added]} models per worker to its node", flush=True)
        if not args.no_identity:
            print("θ on 1 and 2 workers and after a resume …", flush=True)
            out["identity"] = identity_runs(model, Path(tmp))
            if "node" in out:
                out["identity"]["two_workers_node"] = out["node"]["theta_sha256"][1]
            print(f"  θ after 2 generations: {out['identity']}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
