"""The costs of the simulation (es_ray.bench.simulation) fitted to the scale harness's own
figures (es_ray.bench.scale --json), and the driver's serial work measured alone.

`fit`: the driver's CPU-seconds a generation against the requests it sent, a least-squares line
whose slope is the cost of a request and whose intercept is the driver's fixed work;
`fit_first_task`: from runs with timelines, a worker's first task of a generation, by when its
first episode began; `replay`: each measured configuration run again through the model.
"""

from __future__ import annotations

import json
import statistics
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from es_ray.bench.simulation import Costs, simulate_detail
from es_ray.runtime.dealing import IN_FLIGHT_PER_WORKER, dispatch_groups


def driver_work(dim: int, lam: int = 798, table: int = 20_000_000, repeats: int = 3) -> dict:
    """What the driver does once a generation at θ of `dim` parameters, measured here: per
    offspring, its seed, its message out and its score's back (pickled and unpickled); ray.put
    of θ_t (a local Ray of one CPU); each strategy's ask + tell for `lam` offspring (the paper's
    Canonical ES, μ = 50, and OpenAI ES); medians of `repeats`, seconds."""
    import ray
    from ray import cloudpickle

    from es_ray.config import load_config
    from es_ray.optimizers import make_optimizer
    from es_ray.optimizers.lowrank import noise_of_run
    from es_ray.optimizers.noise import Perturbation
    from es_ray.play.protocol import NodeBatch, NodeReport, Offspring, Score
    from es_ray.seeding import TRAIN_EPISODE, episode_seed

    times = []
    for _ in range(repeats):  # an offspring's seed and message, its score's message, as the driver makes them
        t = time.perf_counter()
        offspring = tuple(
            Offspring(k, Perturbation(10**8 + k, 1), episode_seed(0, TRAIN_EPISODE, 1, k)) for k in range(lam)
        )
        cloudpickle.loads(cloudpickle.dumps(NodeBatch(1, None, offspring)))
        scores = cloudpickle.loads(cloudpickle.dumps(NodeReport(tuple(Score(k, -1.0, 1, 1) for k in range(lam)))))
        _ = {s.id: s for s in scores.scores}
        times.append(time.perf_counter() - t)
    per_offspring = statistics.median(times) / lam
    noise_table = np.random.default_rng(0).standard_normal(table, dtype=np.float32)
    theta = np.zeros(dim, np.float32)
    out: dict = {"dim": dim, "lambda": lam, "per_offspring_s": per_offspring}
    for name, sets in {"canonical": ["optimizer.mu=50"], "openai": []}.items():
        cfg = load_config(None, [f"optimizer.name={name}", f"optimizer.lam={lam}", *sets]).optimizer
        opt = make_optimizer(cfg, theta.copy(), noise_of_run(noise_table, [(dim,)], cfg))
        rng, times = np.random.default_rng(1), []
        for _ in range(repeats):
            t = time.perf_counter()
            perturbations = opt.ask(rng)
            opt.tell(perturbations, rng.standard_normal(len(perturbations)))
            times.append(time.perf_counter() - t)
        out[f"update_{name}_s"] = statistics.median(times)
    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level="ERROR")  # a Ray of its own
    try:
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            ref = ray.put(theta)
            times.append(time.perf_counter() - t)
            del ref
        out["put_s"] = statistics.median(times)
        # A whole generation's serial part, as a run's driver does it (es_ray.runtime.training:
        # a step less its dealing, `deal_s`): at `dim` for each strategy, and its growth with λ
        # at a small θ (offspring, seeds, ranking; Canonical ES's update reads μ slices whatever λ)
        for name in ("canonical", "openai"):
            out[f"serial_{name}_s"] = serial_step_s(dim, lam, name, table)
        small = [serial_step_s(1000, n, "canonical", table) for n in (lam, 4 * lam)]
        out["serial_per_offspring_s"] = max((small[1] - small[0]) / (3 * lam), 0.0)
    finally:
        ray.shutdown()
    return out


def serial_step_s(dim: int, lam: int, strategy: str, table: int, generations: int = 4) -> float:
    """The median serial part of a generation (its wall less `deal_s`) of a run on this
    process's Ray: 2 workers, candidates that sleep 0.1 ms, θ of `dim`, λ = `lam`."""
    import tempfile

    from es_ray.config import load_config
    from es_ray.runtime.training import Training

    sets = {
        "objective.function": "es_ray.bench.sleeping:sleep_episode",
        "objective.dim": dim,
        "objective.kwargs": {"median": 0.0001, "sigma": 0.1},
        "optimizer.name": strategy,
        "optimizer.lam": lam,
        "optimizer.sigma": 0.01,
        **({"optimizer.mu": 50} if strategy == "canonical" else {}),
        "workers.num": 2,
        "workers.dispatch": "direct",
        "eval.episodes": 0,
        "noise.size": table,
        "checkpoint.every": None,
        "stop.generations": generations + 10,
        "stop.eval_return": None,
    }
    with tempfile.TemporaryDirectory() as tmp:
        config = load_config(None, [f"{key}={json.dumps(value)}" for key, value in sets.items()])  # as --set takes them
        run = Training(config, str(Path(tmp) / "run"))
        try:
            run.start(None)
            run.step()  # the warm-up
            serial = []
            for _ in range(generations):
                t = time.perf_counter()
                row = run.step()
                serial.append(time.perf_counter() - t - row["deal_s"])
        finally:
            run.close()
    return statistics.median(serial)


IDLE_PROCESS_CPU = 0.007  # CPU-s a second an idle Ray actor process burns (its own threads), measured here


def on_harness_machine(costs: Costs, result: dict, cpus: int) -> Costs:
    """`costs` on the harness's one machine: the driver and every dispatcher share its `cpus`,
    and what the workers leave of them slows each CPU step (`harness_slowdown`)."""
    return replace(costs, sender_cpus=cpus, sender_slowdown=harness_slowdown(result, cpus))


def harness_slowdown(result: dict, cpus: int) -> float:
    """How much longer a CPU step takes on the harness's machine during `result`'s run: 1 over
    the share of its `cpus` that the workers leave (their CPU a second, as the harness measured
    it, or IDLE_PROCESS_CPU each where it did not), less the idle threads of the driver and
    the dispatchers."""
    median = result.get("median", {})
    if "workers_cpu_s" in median:
        workers = median["workers_cpu_s"] / median["wall_s"]
    else:
        workers = result["workers"] * IDLE_PROCESS_CPU
    load = workers + (1 + _groups(result)) * IDLE_PROCESS_CPU
    return 1.0 / max(1.0 - load / cpus, 0.1)


def _groups(result: dict) -> int:
    """The node dispatchers a harness run had (none when the driver dealt)."""
    if result["dispatch_mode"] == "direct":
        return 0
    return len(dispatch_groups([(w, str(w // result["per_node"])) for w in range(result["workers"])]))


def fit(results: Sequence[dict], sender_cpus: int | None = None) -> Costs:
    """Costs from harness results (es_ray.bench.scale --json), by least squares on the medians:
    the driver's CPU-seconds a generation = fixed + a · its requests + b · the generation's wall
    (each request's CPU split evenly between sending it and taking its answer; b is what Ray's
    own threads in the driver's process burn a second, beside its main thread, so no step
    waits for it); the dispatchers' CPU-seconds, less their idle CPU (IDLE_PROCESS_CPU each a
    second), = a_node · the requests to workers. Half the harness's measured round trip is the
    latency. The driver's serial work (what a generation takes besides its dealing, the
    harness's `serial_s`, less this machine's slowdown: `harness_slowdown`) = fixed + per
    offspring · λ, by least squares too; the workers' CPU-seconds, less their idle CPU, = task ·
    the requests to workers + idle · W · wall (both fitted; task at least 0). Results without
    `serial_s` (older harness files) leave the fixed work at the CPU line's intercept and the
    per-offspring cost at 0 (`driver_work` measures it). `sender_cpus`: as `Costs` (the
    harness's machine, when replaying it)."""
    x = np.array([[1.0, r["median"]["driver_requests"], r["median"]["wall_s"]] for r in results])
    y = np.array([r["median"]["driver_cpu_s"] for r in results])
    fixed, per_request, background = np.linalg.lstsq(x, y, rcond=None)[0]
    node = [r for r in results if r["dispatch_mode"] != "direct"]
    node_request = None
    if node:
        xs = np.array([r["median"]["worker_requests"] for r in node])
        ys = np.array(
            [r["median"]["dispatcher_cpu_s"] - IDLE_PROCESS_CPU * _groups(r) * r["median"]["wall_s"] for r in node]
        )
        node_request = float(xs @ ys / (xs @ xs))
    latency = statistics.median(r.get("round_trip_s", 0.0) for r in results) / 2
    per_offspring, task = 0.0, 0.0
    if all("serial_s" in r["median"] for r in results):
        # as measured, slowed by the machine's other processes; the fit is of the work itself
        x = np.array([[1.0, r["lambda"]] for r in results])
        y = np.array([r["median"]["serial_s"] / harness_slowdown(r, r.get("machine_cpus") or 2) for r in results])
        fixed, per_offspring = np.linalg.lstsq(x, y, rcond=None)[0]
    if all("workers_cpu_s" in r["median"] for r in results):
        # the workers' CPU = their own threads' (idle · W · wall) + task · their requests
        x = np.array([[r["workers"] * r["median"]["wall_s"], r["median"]["worker_requests"]] for r in results])
        y = np.array([r["median"]["workers_cpu_s"] for r in results])
        task = max(float(np.linalg.lstsq(x, y, rcond=None)[0][1]), 0.0)
    return Costs(
        task_s=task,
        per_offspring_s=max(float(per_offspring), 0.0),
        send_s=float(per_request) / 2,
        receive_s=float(per_request) / 2,
        latency_s=latency,
        fixed_s=max(float(fixed), 0.0),
        driver_background=max(float(background), 0.0),
        node_send_s=None if node_request is None else node_request / 2,
        node_receive_s=None if node_request is None else node_request / 2,
        sender_cpus=sender_cpus,
    )


REPLICAS = 8  # jittered replays of each generation (`replay`)


def replay(result: dict, costs: Costs, replicas: int = REPLICAS) -> dict:
    """The model of one harness result, on its own durations: each measured generation replayed
    `replicas` times with jittered latencies (`_Generation.latency`; seeded by generation and
    replica), since which worker gets the next chunk when two finish together changes a
    generation with long episodes by a third. The median wall time (`wall_s`) and the median of
    each `timeline` figure over all replays."""
    from es_ray.bench.sleeping import generation_durations

    runs = []
    for g in result["generations"]:
        durations = generation_durations(result["seed"], g["generation"], result["lambda"], result["distribution"])
        for k in range(replicas):
            runs.append(
                simulate_detail(
                    durations,
                    result["workers"],
                    result["per_node"],
                    "direct" if result.get("dispatch_mode", "direct") == "direct" else "per_node",
                    result.get("chunk_size"),
                    costs,
                    np.random.default_rng([g["generation"], k]),
                    g.get("in_flight", IN_FLIGHT_PER_WORKER),  # as the run dealt it (older results: always 2)
                    result.get("per_relay"),
                )
            )
    timeline = {key: statistics.median(r.timeline[key] for r in runs) for key in runs[0].timeline}
    return {"wall_s": statistics.median(r.wall_s for r in runs), "timeline": timeline}


def fit_first_task(results: Sequence[dict], costs: Costs, cpus: int, largest: float = 0.02) -> float:
    """A worker's CPU on its first task of a generation (`Costs.first_task_s`), from harness
    results with timelines (`es_ray.bench.scale --timeline`): the value, in steps of 0.25 ms up
    to `largest`, at which the model's median wait of a worker for its first episode is closest
    to the measured one (least squares over the results, replayed on the harness's machine)."""
    measured = np.array([measured_timeline(r)["first_start_median_s"] for r in results])

    def error(first: float) -> float:
        c = replace(costs, first_task_s=first)
        model = [
            replay(r, on_harness_machine(c, r, cpus), replicas=2)["timeline"]["first_start_median_s"] for r in results
        ]
        return float(np.sum((np.array(model) - measured) ** 2))

    grid = np.arange(0.0, largest + 1e-12, 0.00025)
    return float(min(grid, key=error))


def measured_timeline(result: dict) -> dict | None:
    """The median of each timeline figure over a harness result's generations (with --timeline)."""
    rows = [g["timeline"] for g in result["generations"] if g.get("timeline")]
    return {key: statistics.median(r[key] for r in rows) for key in rows[0]} if rows else None
