"""A model of one generation: a discrete-event simulation of es_ray's dealing, fed with costs.

    python -m es_ray.bench.model --fit scale.json [scale2.json …] [--predict 400 1440 8192]
                                 [--recorded es_ray/bench/data/pong_early.json] [--dim 1700000]

It replays a generation's episode durations through the same dealing as the pool
(es_ray.runtime.dealing: `direct`, the driver sending every chunk, or `per_node`, node
dispatchers taking batches), with what each step costs (`Costs`): the CPU its sender spends on
each request and on each answer, a message's one-way latency, a worker's own cost per task, the
fetch of θ_t by each node, and what the driver does once a generation (put θ_t, update, log).
The driver and each dispatcher are serial: a request waits until its sender is free. With every
cost zero it is the zero-cost makespan of `es_ray.bench.scale`.

`--fit` takes the costs from the harness's own figures (es_ray.bench.scale --json): the driver's
CPU-seconds a generation against the requests it sent, a least-squares line whose slope is the
cost of a request and whose intercept is the driver's fixed work; from runs with timelines
(--timeline) a worker's first task of a generation, by when its first episode began; it then
replays each measured configuration and prints the model's wall time beside the measured one. `--predict` runs the
fitted model at larger W (λ = 2W and λ = 798, Atari's θ of `--dim` parameters fetched once a
node over `--gbit` Gbit/s, serially: every node asks the driver's node at once).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
from collections.abc import Sequence
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from es_ray.bench.fitting import driver_work, fit, fit_first_task, measured_timeline, on_harness_machine, replay
from es_ray.bench.simulation import DISPATCHERS_PER_RELAY, Costs, simulate, simulate_detail

NATURE_PARAMS = 1_700_000  # the paper's Nature network (es_ray.policies.nature: 1.69M)
DATA = Path(__file__).parent / "data"
OSDI_2018_PER_DOUBLING = 1.6  # Moritz et al. 2018 (Ray), §5.3.1: ES speed-up per doubling of cores


def predict(
    workers: int,
    lam: int,
    mode: str,
    costs: Costs,
    spec: dict,
    per_node: int,
    generations: int = 5,
    in_flight: int | None = None,
    relay: int | None = None,
) -> dict:
    """The fitted model at `workers`: wall, zero-cost makespan, bound, both efficiencies, the
    driver's busy fraction; medians over `generations` draws of `spec`'s durations. Each worker
    holds `in_flight` chunks at once (None: as the pool decides, `steady_in_flight`)."""
    from es_ray.bench.sleeping import episode_duration, oracle_bound

    rows = []
    for gen in range(generations):
        d = np.array([episode_duration(10**6 * gen + k, **spec) for k in range(lam)])
        run = simulate_detail(d, workers, per_node, mode, None, costs, np.random.default_rng(gen), in_flight, relay)
        zero = simulate_detail(d, workers, per_node, mode, None, Costs(), None, run.in_flight, relay).wall_s
        rows.append((run.wall_s, zero, oracle_bound(d, workers), run.driver_busy_s / run.wall_s, run.driver_requests))
    wall, zero, bound, busy, requests = (statistics.median(r[i] for r in rows) for i in range(5))
    return {
        "workers": workers,
        "lambda": lam,
        "dispatch": mode,
        "wall_s": wall,
        "zero_cost_makespan_s": zero,
        "bound_s": bound,
        "framework_efficiency": zero / wall,
        "scheduling_efficiency": bound / zero,
        "driver_busy_fraction": busy,
        "driver_requests": requests,
        "in_flight": run.in_flight,
        "relay": relay,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m es_ray.bench.model", description=__doc__.split("\n\n")[0])
    p.add_argument("--fit", nargs="+", required=True, help="harness results (es_ray.bench.scale --json)")
    p.add_argument("--predict", type=int, nargs="*", default=[400, 1440, 8192], help="W to predict")
    p.add_argument(
        "--recorded",
        nargs="+",
        default=[str(DATA / "pong_early.json"), str(DATA / "qbert_early.json"), str(DATA / "pong_late_scripted.json")],
        help="episode times for the predictions",
    )
    p.add_argument("--dim", type=int, default=NATURE_PARAMS, help="θ's parameters in the predictions")
    p.add_argument("--gbit", type=float, default=25.0, help="network bandwidth, Gbit/s, for θ's fetch")
    p.add_argument("--per-node", type=int, default=72, help="workers a node in the predictions")
    p.add_argument(
        "--in-flight",
        type=int,
        choices=[1, 2],
        help="chunks a worker holds at once in the predictions (default: as the pool decides; 2: the dealing "
        "before greedy, every worker two chunks from the start)",
    )
    p.add_argument(
        "--per-relay",
        type=int,
        default=DISPATCHERS_PER_RELAY,
        help="node dispatchers each relay deals to, in the relayed predictions",
    )
    p.add_argument("--draws", type=int, default=5, help="generations drawn for each prediction (medians)")
    p.add_argument(
        "--modes",
        nargs="+",
        default=["direct", "per_node", "relayed"],
        choices=["direct", "per_node", "relayed"],
        help="predicted dealings",
    )
    p.add_argument("--no-saturation", action="store_true", help="skip the search for the W that saturates the driver")
    p.add_argument(
        "--strategy", default="canonical", choices=["canonical", "openai"], help="whose update the driver makes"
    )
    p.add_argument(
        "--driver-work",
        help="the driver's own work as an earlier --json recorded it (its driver_work), instead of measuring it now",
    )
    p.add_argument("--json", help="write the fit, the replays and the predictions here")
    p.add_argument("--plot", help="draw framework efficiency against W here (a .png)")
    args = p.parse_args(argv)
    results = [r for f in args.fit for r in json.loads(Path(f).read_text()) if not r.get("faults")]
    cpus = results[0].get("machine_cpus") or os.cpu_count()
    if args.driver_work:
        work = json.loads(Path(args.driver_work).read_text())["driver_work"]
        if work["dim"] != args.dim:
            p.error(f"--driver-work: {args.driver_work} measured d = {work['dim']}, not --dim {args.dim}")
        print(f"the driver's own work, as {args.driver_work} recorded it: {work}")
    else:
        work = driver_work(args.dim)
        print(f"the driver's own work, measured: {work}")
    costs = fit(results)
    if not costs.per_offspring_s:  # results without the driver's serial time: the measured one
        costs = replace(costs, per_offspring_s=work["per_offspring_s"])
    timed = [r for r in results if measured_timeline(r)]
    if timed:  # the workers' first task of a generation, from when their first episodes began
        costs = replace(costs, first_task_s=fit_first_task(timed, costs, cpus))
    print(f"fitted from {len(results)} runs ({len(timed)} with timelines): {costs}")
    out = {"costs": asdict(costs), "replays": [], "predictions": [], "saturation": []}
    for r in results:  # on the harness's machine: the driver and dispatchers share its CPUs
        modelled, wall = replay(r, on_harness_machine(costs, r, cpus)), r["median"]["wall_s"]
        model = modelled["wall_s"]
        row = {k: r[k] for k in ("workers", "lambda", "nodes", "dispatch_mode", "distribution")}
        seen = measured_timeline(r)
        out["replays"].append(
            {
                **row,
                "generations": len(r["generations"]),
                "measured_s": wall,
                "model_s": model,
                "error": model / wall - 1,
                "model_timeline": modelled["timeline"],
                "measured_timeline": seen,
            }
        )
        print(
            f"  W = {r['workers']:4d} λ = {r['lambda']:4d} {r['nodes']} nodes {r['dispatch_mode']:8s}: "
            f"measured {wall:.2f} s, model {model:.2f} s ({100 * (model / wall - 1):+.0f} %)"
        )
        for name, t in (("measured", seen), ("model", modelled["timeline"])) if seen else ():
            print(
                f"      {name:8s}: first episode after {t['first_start_median_s']:.3f} s (median worker), "
                f"{t['first_start_max_s']:.3f} s (last); idle between {t['idle_between_s']:.2f} worker-s; "
                f"tail {t['tail_s']:.3f} s"
            )
    # At Atari's θ: each node fetches 4·d bytes, and the driver puts θ_t and updates it at d
    out["driver_work"] = work
    # the driver's serial work as measured alone at d (a cluster's driver has its CPU to itself),
    # and its return of the row to the caller
    per_offspring = work["serial_per_offspring_s"]
    serial = work[f"serial_{args.strategy}_s"] - per_offspring * work["lambda"] + 2 * costs.latency_s
    atari = replace(costs, fetch_s=4 * args.dim / (args.gbit * 1e9 / 8), fixed_s=serial, per_offspring_s=per_offspring)
    out["prediction_costs"] = asdict(atari)
    for recorded in args.recorded:
        for w in args.predict:
            for lam in (2 * w, 798):
                for mode in args.modes:
                    row = predict(
                        w,
                        lam,
                        mode,
                        atari,
                        {"recorded": recorded},
                        args.per_node,
                        args.draws,
                        args.in_flight,
                        args.per_relay if mode == "relayed" else None,
                    )
                    out["predictions"].append(
                        {**row, "recorded": Path(recorded).name, "per_node": args.per_node, "strategy": args.strategy}
                    )
                    print(
                        f"  {Path(recorded).stem}: W = {w:5d} λ = {lam:5d} {mode:8s}: wall {row['wall_s']:.2f} s, "
                        f"framework efficiency {row['framework_efficiency']:.3f}, "
                        f"scheduling {row['scheduling_efficiency']:.2f}, "
                        f"driver busy {100 * row['driver_busy_fraction']:.1f} %"
                    )
    for recorded in [] if args.no_saturation else args.recorded:
        for mode in args.modes:
            w = saturation(mode, atari, {"recorded": recorded}, args.per_node)
            out["saturation"].append({"recorded": Path(recorded).name, "dispatch": mode, "workers": w})
            print(f"  {Path(recorded).stem} {mode:8s}: the driver saturates at W = {w} (λ = 2W)")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    if args.plot:
        plot(out, results, args.plot)
    return 0


def saturation(mode: str, costs: Costs, spec: dict, per_node: int, largest: int = 2**17) -> int | None:
    """The smallest W (a power of two from 64, λ = 2W) at which the driver is busy for as long
    as the episodes take (its busy time ≥ the zero-cost makespan): past it the driver, not the
    workers, sets the pace. None: not up to `largest`."""
    from es_ray.bench.sleeping import episode_duration

    w = 64
    while w <= largest:
        d = np.array([episode_duration(k, **spec) for k in range(2 * w)])
        run = simulate_detail(d, w, per_node, mode, None, costs)
        if run.driver_busy_s >= simulate(d, w, per_node, mode, None, Costs(), run.in_flight):
            return w
        w *= 2
    return None


def osdi_2018_efficiency(workers: float, base: int = 256) -> float:
    """Ray's ES in Moritz et al. 2018 (§5.3.1) as an efficiency against the ideal: about 1.6×
    per doubling of cores instead of 2×, counted from `base` cores (the smallest of its figure)."""
    return (OSDI_2018_PER_DOUBLING / 2) ** max(np.log2(workers / base), 0.0)


def plot(out: dict, results: Sequence[dict], path: str) -> None:
    """Framework efficiency against W (log axis): the harness's points, the model's predictions
    (λ = 2W, each recorded distribution), the ideal and the OSDI 2018 curve."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(10.5, 4.5))
    span = [8, max([p["workers"] for p in out["predictions"]] + [r["workers"] for r in results])]
    ax.plot(span, [1, 1], color="black", lw=1, label="ideal")
    xs = np.geomspace(256, span[1], 20)
    ax.plot(
        xs, [osdi_2018_efficiency(x) for x in xs], color="grey", ls=":", label="Ray ES, OSDI 2018 (1.6× a doubling)"
    )
    style = {
        "direct": ("tab:red", "o", "driver deals"),
        "per_node": ("tab:blue", "s", "node dispatchers"),
        "relayed": ("tab:green", "^", "relays over node dispatchers"),
    }
    for mode, (color, marker, name) in style.items():
        measured = sorted(
            (r["workers"], r["median"]["framework_efficiency"])
            for r in results
            if r["dispatch_mode"] == mode and r["lambda"] == 2 * r["workers"]
        )
        if measured:
            ax.plot(
                *zip(*measured, strict=True),
                marker=marker,
                color=color,
                ls="none",
                label=f"{name}: measured here (λ = 2W)",
            )
        for recorded, ls in zip(sorted({p["recorded"] for p in out["predictions"]}), ("-", "--", "-."), strict=False):
            pred = sorted(
                (p["workers"], p["framework_efficiency"])
                for p in out["predictions"]
                if p["dispatch"] == mode and p["recorded"] == recorded and p["lambda"] == 2 * p["workers"]
            )
            if pred:
                ax.plot(
                    *zip(*pred, strict=True), color=color, ls=ls, label=f"{name}: model, {Path(recorded).stem} (λ = 2W)"
                )
    ax.set_xscale("log", base=2)
    ax.set_xlabel("workers W")
    ax.set_ylabel("framework efficiency (zero-cost makespan / wall)")
    ax.set_ylim(0, 1.05)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # beside: the points reach every corner
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    raise SystemExit(main())
