"""`python -m es_ray.bench.scale`: what a generation costs es_ray and Ray on many workers.

    python -m es_ray.bench.scale --workers 8 16 32 64 128 [--generations 4] [--per-node 16]
                                 [--median 0.5 --sigma 0.5 | --recorded FILE.json] [--lam N]
                                 [--dispatch direct per_node] [--timeline] [--json OUT]

For each W: a `ray.cluster_utils.Cluster` of ⌈W / per-node⌉ nodes with logical CPUs (and a head
with none), then one ordinary es_ray run on it (`es_ray.train`: the real Worker, pool, chunking,
noise table and failure handling) whose candidates sleep (es_ray.bench.sleeping), λ = 2W unless
--lam is given, once for each `workers.dispatch` of --dispatch, in turn. Per measured generation
(the first is the warm-up, not counted):

- wall: the generation as the caller sees it, from the end of one row's callback (the harness's
  own, `observe_s`) to the next row;
- zero-cost makespan: the same durations dealt by the same policy with no framework cost
  (es_ray.bench.model with every cost zero);
- bound: max(Σ durations / W, the longest);
- framework efficiency = zero-cost makespan / wall; scheduling efficiency = bound / zero-cost;
- serial: the wall less the run's own `deal_s` (first offspring sent to last score in), that is
  the driver's work between two dealings (θ_t's put, the update, logging) and the caller's;
- the CPU-seconds of the driver, of the node dispatchers and of the workers (all of them), the
  requests the driver sent and those that reached workers (the run's metrics rows count them);
- the bytes the driver's process sent and received over TCP, from the kernel's counters of its
  connections (`ss`), and beside them the bytes its messages should take (each request's
  offspring, times a real message's pickled size per offspring, and θ_t put once);
- a worker's memory (USS), once.

On one machine every node's raylet shares the same cores, which a real cluster would not:
`--per-node` lets the same W run on one node or on many, to tell the two apart. The run's
noise table is small (its size does not change the dispatch). Reads no torch.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import math
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil

from es_ray.bench import sleeping
from es_ray.bench.sleeping import oracle_bound
from es_ray.seeding import TRAIN_EPISODE, episode_seed

OBJECTIVE = "es_ray.bench.sleeping:sleep_episode"


def generation_durations(result: dict, generation: int) -> np.ndarray:
    """The episode durations of a measured run's generation, in offspring order."""
    return sleeping.generation_durations(result["seed"], generation, result["lambda"], result["distribution"])


def _dispatcher_cpu() -> float:
    """CPU-seconds of every node dispatcher and relay process on this machine (their titles name them)."""
    total = 0.0
    for proc in psutil.process_iter(["cmdline"]):
        try:
            if any("NodeDispatcher" in part or "ray::Relay" in part for part in proc.info["cmdline"] or ()):
                cpu = proc.cpu_times()
                total += cpu.user + cpu.system
        except psutil.Error:
            pass
    return total


def _workers_cpu(pids: list[int]) -> float:
    """CPU-seconds of these worker processes (those still alive)."""
    total = 0.0
    for pid in pids:
        try:
            cpu = psutil.Process(pid).cpu_times()
            total += cpu.user + cpu.system
        except psutil.Error:
            pass
    return total


def socket_bytes(pid: int | set[int]) -> tuple[int, int] | None:
    """(bytes sent, bytes received) over the TCP connections process `pid` (or any of a set of
    pids) holds now, from the kernel's own counters (`ss -tinp`: tcp_info's bytes_sent and
    bytes_received): every Ray RPC of that process, counted on the wire. None where `ss` cannot
    be run."""
    import re
    import subprocess

    try:
        out = subprocess.run(["ss", "-tinpH"], capture_output=True, text=True, timeout=30, check=True).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    pids = {pid} if isinstance(pid, int) else set(pid)
    sent = received = 0
    mine = False
    for line in out.splitlines():
        if not line[:1].isspace():  # a connection's line; its tcp_info follows, indented
            mine = any(int(p) in pids for p in re.findall(r"pid=(\d+),", line))
            continue
        if mine:
            for field in line.split():
                if field.startswith("bytes_sent:"):
                    sent += int(field.split(":")[1])
                elif field.startswith("bytes_received:"):
                    received += int(field.split(":")[1])
    return sent, received


def _round_trip_s(address: str) -> float:
    """The median round trip of an empty actor call from this process to a worker-like actor."""
    import ray

    @ray.remote(num_cpus=1)
    class Echo:
        def echo(self, x):
            return x

    echo = Echo.remote()
    ray.get(echo.echo.remote(0))
    times = []
    for _ in range(200):
        t = time.perf_counter()
        ray.get(echo.echo.remote(0))
        times.append(time.perf_counter() - t)
    ray.kill(echo)
    return statistics.median(times)


def message_sizes() -> dict:
    """Pickled bytes per offspring of each message, as Ray sends them (cloudpickle), from real
    messages of 100 offspring holding ObjectRefs: a task out, a node batch out, a result back."""
    import ray
    from ray import cloudpickle

    from es_ray.optimizers.noise import Perturbation
    from es_ray.play.protocol import NodeBatch, NodeReport, Offspring, Score, Task, TaskResult

    ref = ray.put(0)
    offspring = tuple(Offspring(k, Perturbation(10**8 + k, 1), 2**31 + k) for k in range(100))
    scores = tuple(Score(k, -1.5 * k, 1000 + k, 4000 + k) for k in range(100))
    return {
        "task": len(cloudpickle.dumps(Task(1, ref, offspring, ref))) / 100,
        "node_batch": len(cloudpickle.dumps(NodeBatch(1, ref, offspring, ref))) / 100,
        "result": len(cloudpickle.dumps(TaskResult(1, 0, scores))) / 100,
        "node_report": len(cloudpickle.dumps(NodeReport(scores))) / 100,
    }


def node_of_pid(pid: int, cluster) -> str | None:
    """The id of the `cluster_utils` node whose raylet is an ancestor of process `pid`."""
    raylets = {}
    for node in [cluster.head_node, *cluster.worker_nodes]:
        for p in node.all_processes.get("raylet", []):
            raylets[p.process.pid] = node.node_id
    proc = psutil.Process(pid)
    while proc is not None:
        if proc.pid in raylets:
            return raylets[proc.pid]
        proc = proc.parent()
    return None


FAULT_DELAY_S = 0.3  # into a generation, when a fault strikes


FAULT_STALL_S = 5.0  # workers.stall_s of a run with faults


def inject_faults(generation: int, info: dict, cluster, done: list[str]) -> None:
    """In a thread, FAULT_DELAY_S into `generation`: in generation 2 kill a tenth of the
    workers (SIGKILL, every tenth), in generation 3 stop one (SIGSTOP: alive to Ray, silent:
    its dealer restarts it after workers.stall_s), in generation 4 remove one node that does
    not hold the driver; `done` gets what was done."""
    import signal
    import threading

    def strike():
        time.sleep(FAULT_DELAY_S)
        if generation == 2:
            pids = [w["pid"] for w in info["workers"]][::10]
            for pid in pids:
                os.kill(pid, signal.SIGKILL)
            done.append(f"generation 2: killed {len(pids)} of {len(info['workers'])} workers")
        elif generation == 3:
            pid = info["workers"][-1]["pid"]
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGSTOP)
                done.append(f"generation 3: stopped worker pid {pid} (SIGSTOP)")
        elif generation == 4:
            driver_node = node_of_pid(info["driver_pid"], cluster)
            doomed = next(n for n in cluster.worker_nodes if n.node_id != driver_node)
            held = sum(w["node_id"] == doomed.node_id for w in info["workers"])
            cluster.remove_node(doomed)
            done.append(f"generation 4: removed a node holding {held} workers")

    if generation in (2, 3, 4):
        threading.Thread(target=strike, daemon=True).start()


def measure(
    workers: int,
    lam: int,
    generations: int,
    per_node: int,
    spec: dict,
    dim: int,
    out: Path,
    dispatch: str = "direct",
    faults: bool = False,
    timeline: bool = False,
    per_relay: int = 16,
    theta: str = "driver",
) -> dict:
    """One run of `lam` sleeping candidates a generation on `workers` workers, dealt by
    `dispatch` (workers.dispatch; `per_relay`: workers.dispatchers_per_relay); its figures.
    With `faults`, workers and a node are lost in the middle of generations (`inject_faults`).
    With `timeline`, every episode's start and end are recorded (sleeping.sleep_episode) and each
    generation gets their `timeline_summary`."""
    import ray
    from ray.cluster_utils import Cluster

    from es_ray.api import train
    from es_ray.bench.simulation import Costs, simulate, simulate_detail
    from es_ray.runtime.pool import dispatch_mode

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
        "objective.kwargs": {**spec, "timeline": str(out.parent / f"{out.name}-timeline")} if timeline else spec,
        "optimizer.name": "canonical",
        "optimizer.lam": lam,
        "optimizer.mu": max(1, lam // 4),
        "optimizer.sigma": 0.1,
        "workers.num": workers,
        "workers.dispatch": dispatch,
        **({"workers.dispatchers_per_relay": per_relay} if dispatch in ("relayed", "auto") else {}),
        "workers.theta": theta,
        **({"workers.stall_s": FAULT_STALL_S} if faults else {}),  # the stopped worker is found in seconds
        "eval.episodes": 0,
        "noise.size": 1_000_000,
        "checkpoint.every": None,
        "stop.generations": generations + 2,  # the callbacks see every row but the last; the first is the warm-up
        "stop.eval_return": None,
    }
    marks: list[dict] = []
    memory: list[float] = []
    events: list[str] = []
    struck: list[str] = []

    def observe(row):
        now, clock = time.perf_counter(), time.time()  # the row is in: the generation ended
        info = json.loads((out / "run.json").read_text())
        events.extend(row.get("events", ()))
        if faults:
            inject_faults(row["generation"] + 1, info, cluster, struck)
        driver = psutil.Process(info["driver_pid"])
        cpu = driver.cpu_times()
        wire = socket_bytes(info["driver_pid"])
        marks.append(
            {
                "t": now,
                "clock": clock,
                "driver_cpu": cpu.user + cpu.system,
                "dispatcher_cpu": _dispatcher_cpu(),
                "workers_cpu": _workers_cpu([w["pid"] for w in info["workers"]]),
                "wire": wire,
                "generation": row["generation"],
                "requests": row["requests"],
                "worker_requests": row["worker_requests"],
                "in_flight": row.get("in_flight", 2),
                "deal_s": row.get("deal_s"),
            }
        )
        if not memory:
            for w in info["workers"][:8]:
                try:
                    memory.append(psutil.Process(w["pid"]).memory_full_info().uss / 2**20)
                except psutil.Error:
                    pass
        marks[-1]["t_end"] = time.perf_counter()  # the next generation starts once this returns
        marks[-1]["clock_end"] = time.time()

    if timeline:
        (out.parent / f"{out.name}-timeline").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    try:
        ray.init(address=cluster.address, include_dashboard=False, logging_level="ERROR")
        round_trip, sizes = _round_trip_s(cluster.address), message_sizes()
        ray.shutdown()  # the run joins the cluster itself
        run = train(overrides=overrides, out=out, address=cluster.address, callbacks=[observe], echo=lambda _: None)
        rows, theta = run.metrics, run.theta
    finally:
        ray.shutdown()
        cluster.shutdown()
    mode = dispatch_mode(dispatch, workers)
    result = {
        "workers": workers,
        "lambda": lam,
        "nodes": nodes,
        "per_node": per_node,
        "dispatch": dispatch,
        "dispatch_mode": mode,
        "per_relay": per_relay if mode == "relayed" else None,
        "chunk_size": None,
        "seed": seed,
        "distribution": spec,
        "dim": dim,
        "machine_cpus": os.cpu_count(),
        "round_trip_s": round_trip,
        "message_bytes_per_offspring": sizes,
        "faults": struck,
        "events": events,
        "episodes_per_generation": [r["episodes"] for r in rows],
        "theta_sha256": hashlib.sha256(np.ascontiguousarray(theta).tobytes()).hexdigest(),
    }
    gens = []
    episodes = sleeping.read_timeline(out.parent / f"{out.name}-timeline") if timeline else {}
    for before, after in zip(marks, marks[1:], strict=False):
        g = after["generation"]
        durations = generation_durations(result, g)
        wall = after["t"] - before["t_end"]  # this callback's own time is no part of a generation
        zero = simulate_detail(
            durations,
            workers,
            per_node,
            "direct" if mode == "direct" else "per_node",
            None,
            Costs(),
            None,
            after["in_flight"],
            per_relay if mode == "relayed" else None,
        ).wall_s
        bound = oracle_bound(durations, workers)
        # greedy list scheduling of single candidates (whoever is free first takes the next): the
        # makespan that es_ray's dealing should reach with no framework cost
        greedy = simulate(durations, workers, workers, "direct", 1, Costs(), 1)
        out_bytes = sizes["task" if mode == "direct" else "node_batch"] * lam + dim * 4  # the offspring, θ put once
        back_bytes = sizes["result" if mode == "direct" else "node_report"] * lam
        wire = {}
        if before["wire"] and after["wire"]:  # connections opened or closed between the two are not counted
            wire = {
                "driver_wire_sent": after["wire"][0] - before["wire"][0],
                "driver_wire_received": after["wire"][1] - before["wire"][1],
            }
        gens.append(
            {
                "generation": g,
                "wall_s": wall,
                "zero_cost_makespan_s": zero,
                "bound_s": bound,
                "greedy_s": greedy,
                "of_greedy": greedy / wall,
                "framework_efficiency": zero / wall,
                "scheduling_efficiency": bound / zero,
                "observe_s": before["t_end"] - before["t"],
                "driver_cpu_s": after["driver_cpu"] - before["driver_cpu"],
                "dispatcher_cpu_s": after["dispatcher_cpu"] - before["dispatcher_cpu"],
                "driver_requests": after["requests"],
                "worker_requests": after["worker_requests"],
                "in_flight": after["in_flight"],
                "workers_cpu_s": after["workers_cpu"] - before["workers_cpu"],
                "serial_s": wall - after["deal_s"],  # the driver's own work and the caller's, between dealings
                "driver_bytes_out": out_bytes,
                "driver_bytes_back": back_bytes,
                **wire,
            }
        )
        if timeline:
            seeds = [episode_seed(seed, TRAIN_EPISODE, g, k) for k in range(lam)]
            gens[-1]["timeline"] = sleeping.timeline_summary(episodes, seeds, before["clock_end"], after["clock"])
    med = medians(gens)
    return {
        **result,
        "generations": gens,
        "median": med,
        "worker_uss_mib": statistics.median(memory) if memory else None,
        "run_s": time.perf_counter() - t0,
    }


def medians(gens: list[dict]) -> dict:
    """The median over generations of each number a generation's row holds (not its index, not
    its timeline, a mapping of its own)."""
    numbers = [k for k in gens[0] if k != "generation" and not isinstance(gens[0][k], dict | None)] if gens else []
    return {k: statistics.median(g[k] for g in gens) for k in numbers}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m es_ray.bench.scale", description=__doc__.split("\n\n")[0])
    p.add_argument("--workers", type=int, nargs="+", default=[8, 16, 32, 64])
    p.add_argument("--generations", type=int, default=4, help="measured generations (besides a warm-up)")
    p.add_argument("--per-node", type=int, default=16, help="logical CPUs (workers) per node")
    p.add_argument("--lam", type=int, help="candidates per generation (default: 2 per worker, as the paper)")
    p.add_argument("--median", type=float, default=0.5, help="lognormal episode time: its median, s")
    p.add_argument("--sigma", type=float, default=0.5, help="lognormal episode time: σ of its log")
    p.add_argument("--recorded", help='episode times recorded from real runs: a JSON file {"seconds": [...]}')
    p.add_argument(
        "--time-scale", type=float, default=1.0, help="the --recorded times times this (a faster run, same shape)"
    )
    p.add_argument("--dim", type=int, default=1000, help="parameters of θ (what is put each generation)")
    p.add_argument(
        "--dispatch",
        nargs="+",
        default=["auto"],
        choices=["auto", "direct", "per_node", "relayed"],
        help="workers.dispatch of each run (several: each W once with each, in turn)",
    )
    p.add_argument(
        "--per-relay", type=int, default=16, help="with --dispatch relayed: node dispatchers each relay deals to"
    )
    p.add_argument(
        "--faults",
        action="store_true",
        help="then the same run with a tenth of the workers killed (generation 2) and a node removed (4)",
    )
    p.add_argument(
        "--timeline",
        action="store_true",
        help="record every episode's start and end, and say per generation where the time went",
    )
    p.add_argument("--theta", default="driver", choices=["driver", "node"], help="workers.theta of each run")
    p.add_argument("--json", help="write every figure here")
    args = p.parse_args(argv)
    scaled = {"time_scale": args.time_scale} if args.time_scale != 1 else {}
    spec = (
        {"recorded": str(Path(args.recorded).resolve()), **scaled}
        if args.recorded
        else {"median": args.median, "sigma": args.sigma}
    )
    results = []
    with tempfile.TemporaryDirectory() as tmp:

        def run(w: int, lam: int, dispatch: str, tag: str, generations: int, faults=False, timeline=False) -> dict:
            out = Path(tmp) / f"w{w}-{dispatch}{tag}"
            return measure(
                w,
                lam,
                generations,
                args.per_node,
                spec,
                args.dim,
                out,
                dispatch,
                faults,
                timeline,
                args.per_relay,
                args.theta,
            )

        for w in args.workers:
            for dispatch in args.dispatch:  # the ways of dealing in turn, on the same W
                lam = args.lam or 2 * w
                print(
                    f"W = {w}, λ = {lam}, dispatch {dispatch}: starting {math.ceil(w / args.per_node)} nodes …",
                    flush=True,
                )
                r = run(w, lam, dispatch, "", args.generations, timeline=args.timeline)
                m = r["median"]
                uss = r["worker_uss_mib"] or float("nan")
                print(
                    f"W = {w:4d}, λ = {lam:4d}, {r['nodes']} nodes, {r['dispatch_mode']}: wall {m['wall_s']:.2f} s, "
                    f"zero-cost {m['zero_cost_makespan_s']:.2f} s, greedy {m['greedy_s']:.2f} s "
                    f"(wall {m['wall_s'] / m['greedy_s'] - 1:+.0%} of it), bound {m['bound_s']:.2f} s; "
                    f"framework efficiency {m['framework_efficiency']:.2f}, "
                    f"scheduling {m['scheduling_efficiency']:.2f}; "
                    f"driver {m['driver_cpu_s']:.2f} CPU-s a generation, {m['driver_requests']:.0f} requests "
                    f"({m['worker_requests']:.0f} to workers), dispatchers {m['dispatcher_cpu_s']:.2f} CPU-s, "
                    f"workers {m['workers_cpu_s']:.2f} CPU-s; serial {1000 * m['serial_s']:.0f} ms; "
                    f"driver's TCP {m.get('driver_wire_sent', float('nan')) / 1e3:.0f} kB out, "
                    f"{m.get('driver_wire_received', float('nan')) / 1e3:.0f} kB in; worker USS {uss:.0f} MiB",
                    flush=True,
                )
                for g in r["generations"] if args.timeline else ():
                    t = g["timeline"]
                    if t:
                        print(
                            f"  generation {g['generation']}: wall {g['wall_s']:.2f} s; first episode after "
                            f"{t['first_start_median_s']:.3f} s (median worker), "
                            f"{t['first_start_max_s']:.3f} s (last); "
                            f"idle between episodes {t['idle_between_s']:.2f} worker-s; tail {t['tail_s']:.3f} s",
                            flush=True,
                        )
                results.append(r)
                if args.faults:
                    print(f"W = {w}, dispatch {dispatch}: the same run with faults …", flush=True)
                    gens = max(args.generations, 4)  # generation 4 loses a node
                    f = run(w, lam, dispatch, "-f", gens, faults=True)
                    clean = r if gens == args.generations else run(w, lam, dispatch, "-c", gens)
                    f["theta_equals_fault_free"] = f["theta_sha256"] == clean["theta_sha256"]
                    f["every_generation_in_full"] = all(n == lam for n in f["episodes_per_generation"])
                    f["stopped_worker_found"] = any("no heartbeat" in e for e in f["events"])
                    walls = ", ".join(f"{g['wall_s']:.2f}" for g in f["generations"])
                    print(
                        f"  faults: {'; '.join(f['faults'])}; "
                        f"every generation in full: {f['every_generation_in_full']}; "
                        f"stopped worker found: {f['stopped_worker_found']}; "
                        f"θ equals the fault-free run's: {f['theta_equals_fault_free']}; walls {walls} s",
                        flush=True,
                    )
                    results.append(f)
                if args.json:  # after each run, so that a long sweep stopped midway keeps what it measured
                    Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
