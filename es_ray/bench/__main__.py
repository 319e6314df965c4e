"""`python -m es_ray.bench`: see the package docstring for the parts."""

from __future__ import annotations

import json
import logging
import os
import sys
import tempfile
from pathlib import Path

from es_ray.bench import PARTS
from es_ray.bench.atari_reset import reset_comparison
from es_ray.bench.atari_step import atari_steps
from es_ray.bench.common import (
    PAPER_LAMBDA,
    cpu_line,
)
from es_ray.bench.dealing import scheduling
from es_ray.bench.driver_cost import dispatch_cost, optimizer_updates
from es_ray.bench.generations import es_generations
from es_ray.bench.lockstep import lockstep_comparison
from es_ray.bench.memory import memory
from es_ray.bench.mujoco import mujoco_speed
from es_ray.bench.plain_limit import plain_limit
from es_ray.bench.references import strategy_references
from es_ray.bench.startup import startup_timeline
from es_ray.cli import ArgParser


def main(argv=None, prog: str = "python -m es_ray.bench") -> int:
    p = ArgParser(prog=prog, description="Benchmark es_ray on this machine.")
    p.add_argument("--quick", action="store_true", help="small sizes: a smoke test, not the targets")
    p.add_argument("--json", help="also write the results to this JSON file")
    p.add_argument(
        "--parts",
        default=PARTS,
        help=f"which parts to run, as letters (default {PARTS}); b brings a and d with it, as it is compared with a",
    )
    args = p.parse_args(argv)
    unknown = sorted(set(args.parts) - set(PARTS))
    if unknown or not args.parts:
        p.error(
            f"--parts {args.parts!r}: unknown part(s) {', '.join(unknown) or 'none given'}; allowed: letters of {PARTS}"
        )
    parts = set(args.parts) | ({"a", "b", "d"} if set(args.parts) & {"b", "d"} else set())
    quick = args.quick
    cores = os.cpu_count() or 1
    results: dict = {"quick": quick, "cpus": cores, "machine": os.uname().machine}

    def show(key, text):
        print(f"{key}: {text}", flush=True)

    if "s" in parts:
        quick_sets = ["noise.size=10000000", "stop.generations=1"] if quick else []
        s = startup_timeline(sets=quick_sets, repeats=1 if quick else 5)
        results["s_startup"] = s
        show(
            "s. the default command's start (seconds after it started, median of "
            f"{s['repeats']}{', quick: a 40 MB table' if quick else ''})",
            ", ".join(f"{k.replace('_', ' ')} {v:.2f}" for k, v in s["median_s"].items()),
        )

    if "f" in parts:
        f = strategy_references(seeds=1 if quick else 5)
        results["f_strategy_references"] = f
        show(
            "f. evaluations to 1e-8, 20-D (median)",
            "; ".join(
                f"{problem}: " + ", ".join(f"{k} {v['median']:,}" for k, v in runs.items())
                for problem, runs in f.items()
            ),
        )

    if "e" in parts:
        e = atari_steps(300 if quick else 3000, rounds=1 if quick else 5)
        results["e_atari_step"] = e
        show(
            "e. Atari step alone (Pong, ms per agent step, median of rounds)",
            ", ".join(f"{k.replace('_', ' ')} {v['ms_per_step']:.3f}" for k, v in e.items()),
        )

    if "a" in parts:
        a_plain = plain_limit(300 if quick else 3000, fast=False)
        a_fast = plain_limit(300 if quick else 3000, fast=True)
        results["a_plain_limit"] = {"library_path": a_plain, "fast_path": a_fast}
        show(
            "a. plain limit (1 process, 1 thread, Pong, Nature+VBN)",
            f"{a_plain['frames_per_s']:,.0f} frames/s with gymnasium wrappers + torch modules; "
            f"{a_fast['frames_per_s']:,.0f} frames/s with es_ray's fast paths",
        )

    if "k" in parts:
        k = scheduling(workers=(64,) if quick else (64, 128, 400, 1440), draws=3 if quick else 9)
        results["k_dealing"] = k
        for r in k:
            show(
                f"k. {r['recorded']} W = {r['workers']} λ = {r['lambda']} {r['dispatch']}",
                f"scheduling efficiency {r['scheduling_efficiency']:.3f} ({r['in_flight']} in flight a worker); "
                f"two in flight from the start {r['two_in_flight']:.3f}; greedy list scheduling {r['greedy_list']:.3f}",
            )

    if "l" in parts:
        from es_ray.bench.language import language_models

        results["l_language_models"] = lm_rows = language_models(quick, cores)
        for r in lm_rows:
            full, table, low, base = r["full_rank"], r["full_rank_table"], r["lowrank_lockstep"], r["plain"]
            show(
                f"l. GPT-2 shape {r['size']} ({r['weights_mib']:.0f} MiB), λ = {r['lambda']} × "
                f"{r['problems']} problems × {r['max_new_tokens']} tokens",
                f"plain batched generate {base['tokens_per_s']:.0f} tokens/s; ES full rank {full['tokens_per_s']:.0f} "
                f"({r['full_rank_over_plain']:.2f} of plain), with the table {table['tokens_per_s']:.0f} "
                f"({r['full_rank_table_over_plain']:.2f}), its ceiling {r['full_rank_ceiling']['tokens_per_s']:.0f} "
                f"({r['ceiling_over_plain']:.2f}); low-rank lockstep K = {low['lockstep']} "
                f"{low['tokens_per_s']:.0f} ({r['lowrank_over_plain']:.2f}); worker peak PSS "
                f"{max(full['worker_peak_pss_mib']):.0f} / {max(table['worker_peak_pss_mib']):.0f} / "
                f"{max(low['worker_peak_pss_mib']):.0f} MiB",
            )

    if "m" in parts:
        from es_ray.bench.node_memory import node_memory

        results["m_node_memory"] = m = node_memory(quick)
        for r in m:
            roles = ", ".join(f"{k} {v:.0f}" for k, v in list(r["large_by_role_mib"].items())[:4])
            show(
                f"m. objective d = {r['dim']:,} ({r['theta_mib']:.0f} MiB), {r['workers']} worker(s), "
                f"θ on the {r['theta']}, {r['noise']} noise",
                f"node peak {r['large_peak_mib']:.0f} MiB against {r['small_peak_mib']:.0f} MiB at d = 1,000: "
                f"+{r['above_small_thetas']:.2f} θ, ideal {r['ideal_thetas']:g} θ ({r['of_ideal']:.2f} of it); "
                f"at the peak (MiB): {roles}",
            )

    if not parts & {"b", "g", "h", "c", "r"}:
        return _write(results, args.json)
    import ray

    ray.init(address="local", num_cpus=cores, include_dashboard=False, logging_level=logging.WARNING)  # a new Ray
    try:
        with tempfile.TemporaryDirectory() as tmp:
            if "b" in parts:
                noise_size = 25_000_000 if quick else 250_000_000
                b, driver = es_generations(
                    cores,
                    lam=2 * cores if quick else 8 * cores,
                    cap=200 if quick else 1000,
                    generations=2 if quick else 4,
                    noise_size=noise_size,
                    run_dir=f"{tmp}/b",
                )
                # a again right after b: this machine's speed drifts by tens of per cent over
                # minutes, so b is compared with the mean of the a measured on either side of it.
                a_after = plain_limit(300 if quick else 3000, fast=True)
                results["a_plain_limit"]["fast_path_after_b"] = a_after
                a_fast_mean = (a_fast["frames_per_s"] + a_after["frames_per_s"]) / 2
                b["ratio_to_plain_library_path"] = b["frames_per_s_per_core"] / a_plain["frames_per_s"]
                b["ratio_to_plain_fast_path"] = b["frames_per_s_per_core"] / a_fast_mean
                results["b_es_ray"] = b
                share = b["worker_time"]["share"]
                show(
                    "b. es_ray ES generations on Pong",
                    f"{b['frames_per_s_per_core']:,.0f} training frames/s per core "
                    f"({cores} workers); b/a = {b['ratio_to_plain_library_path']:.2f} (library path), "
                    f"{b['ratio_to_plain_fast_path']:.2f} (fast path, a = {a_fast['frames_per_s']:,.0f} before and "
                    f"{a_after['frames_per_s']:,.0f} after b); worker time: "
                    + ", ".join(f"{k} {v:.1%}" for k, v in share.items())
                    + (f"; machine CPU: {cpu_line(b['machine_cpu'])}" if "machine_cpu" in b else ""),
                )
                d = memory(driver, noise_size * 4)
                results["d_memory"] = d
                show(
                    "d. memory",
                    f"noise table {d['noise_table_mib']:.0f} MiB, {d['workers']} workers: worker RSS "
                    f"{d['worker_rss_mib']} MiB, private (USS) {d['worker_uss_mib']} MiB; node total (PSS) "
                    f"{d['node_pss_mib']} MiB vs {d['node_pss_if_each_worker_copied_the_table_mib']} MiB if each "
                    f"worker copied the table; {d['object_store']}",
                )
                ray.get(driver.shutdown.remote())
                ray.kill(driver)
                del driver
            if "g" in parts:
                g = mujoco_speed(cores, quick, f"{tmp}/g")
                results["g_mujoco"] = g
                show(
                    "g. HalfCheetah, linear policy + observation normalisation",
                    f"{g['rounds']} round{'s' if g['rounds'] > 1 else ''} in turns; plain loop alone "
                    + " / ".join(f"{v:,.0f}" for v in g["plain_steps_per_s"])
                    + f" steps/s, {cores} side by side "
                    + " / ".join(f"{v:,.0f}" for v in g["plain_side_by_side_steps_per_s"])
                    + f" each; es_ray PGPE (λ = {g['lambda']}) on {cores} workers "
                    + " / ".join(f"{v:,.0f}" for v in g["steps_per_s_per_core_by_round"])
                    + " steps/s per core, on 1 worker "
                    + " / ".join(f"{v:,.0f}" for v in g["one_worker"]["steps_per_s_by_round"])
                    + f"; median ratio {g['ratio_to_plain']:.2f} to the loop alone, "
                    f"{g['ratio_to_plain_side_by_side']:.2f} to the loops side by side, on 1 worker "
                    f"{g['one_worker']['ratio_to_plain']:.2f} to the loop alone; worker time ({cores} workers, "
                    "last round): "
                    + ", ".join(f"{k} {v:.1%}" for k, v in g["share"].items())
                    + (
                        f"; machine CPU ({cores} workers, median of rounds): {cpu_line(g['machine_cpu_median'])}"
                        if "machine_cpu_median" in g
                        else ""
                    ),
                )
            if "h" in parts:
                h = lockstep_comparison(cores, quick, f"{tmp}/h")
                results["h_lockstep"] = h
                split = h["lowrank_lockstep"]["lockstep_split"]
                show(
                    "h. low-rank lockstep (Pong, r = 1)",
                    f"plain loop {h['plain_library_path_frames_per_s'][0]:,.0f} / "
                    f"{h['plain_library_path_frames_per_s'][1]:,.0f} frames/s (library path, before / after); "
                    f"full rank {h['full_rank']['frames_per_s_per_core']:,.0f}, low-rank lockstep (K = {h['slots']}) "
                    f"{h['lowrank_lockstep']['frames_per_s_per_core']:,.0f} training frames/s per core "
                    f"(λ = {h['lambda']}, evaluation every 5th generation): lockstep / full rank "
                    f"{h['lowrank_over_full_rank']:.2f}, full rank / plain loop {h['full_rank_over_plain']:.2f}; "
                    f"a lockstep step: forward ms per {h['slots']} slots "
                    + ", ".join(f"{k} {v:.2f}" for k, v in split["ms_per_agent_step"].items())
                    + f"; emulator {split['ms_per_slot_step_emulator']:.2f} ms per slot-step; per episode, "
                    f"entering its slot {split['ms_per_episode']['entering']:.0f} ms, of which reset "
                    f"{split['ms_per_episode']['reset']:.0f} ms and VBN statistics "
                    f"{split['ms_per_episode']['vbn_statistics']:.0f} ms; slots busy {split['slot_occupancy']:.0%}; "
                    "share of the wall "
                    + ", ".join(f"{k} {v:.0%}" for k, v in split["share"].items())
                    + "".join(
                        f"; machine CPU, {name.replace('_', ' ')}: {cpu_line(h[name]['machine_cpu'])}"
                        for name in ("full_rank", "lowrank_lockstep")
                        if "machine_cpu" in h[name]
                    ),
                )
            if "r" in parts:
                r = reset_comparison(cores, quick, f"{tmp}/r")
                results["r_atari_reset"] = r
                show(
                    "r. Atari resets, reload vs snapshot (training frames/s per core, median of "
                    f"{r['rounds']} round{'s' if r['rounds'] > 1 else ''} in turns)",
                    "; ".join(
                        f"{game} {r[game]['median']['reload']:,.0f} → {r[game]['median']['snapshot']:,.0f} "
                        f"({r[game]['snapshot_over_reload']:.2f}×; by round: reload "
                        + " / ".join(f"{v:,.0f}" for v in r[game]["frames_per_s_per_core"]["reload"])
                        + ", snapshot "
                        + " / ".join(f"{v:,.0f}" for v in r[game]["frames_per_s_per_core"]["snapshot"])
                        + ")"
                        for game in ("Pong", "Breakout")
                    ),
                )
            if "c" in parts:
                u = optimizer_updates(20_000_000 if quick else 250_000_000, repeats=1 if quick else 3)
                c = dispatch_cost(cores, 2_000 if quick else 10_000, f"{tmp}/c")
                results["c_driver"] = {"update": u, "dispatch": c}
                updates = ", ".join(
                    f"{n} {u[n + '_update_s']:.3f} s "
                    f"({u[n + '_search_state_bytes'] / 2**20:.1f} MiB put per generation)"
                    for n in u["strategies"]
                )
                show(
                    "c. driver",
                    f"update at d={u['dim']:,}, λ={PAPER_LAMBDA}: {updates}; dispatch+collect "
                    f"{c['per_offspring_us']:.0f} µs per offspring (null env, λ={c['lambda']:,})",
                )
    finally:
        ray.shutdown()
    return _write(results, args.json)


def _write(results: dict, path: str | None) -> int:
    if path:
        Path(path).write_text(json.dumps(results, indent=2) + "\n")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
