"""The scale harness (es_ray.bench.scale) on this checkout and an earlier commit, in turns.

    python benchmarks/scale_before_after.py --before 3231422 [--workers 64 128]
        [--dispatch direct per_node relayed] [--pairs 1] [--late-pong 64] [--out results.json]

Each pair runs the harness once with each version, alternating which goes first, for every W
(λ = 2W, median 0.5 s, σ 0.5, 16 workers a node, each dispatch mode in turn on the same W), and
with `--late-pong` the late-Pong stand-in (es_ray/bench/data/pong_late_scripted.json) at that W
dealt directly. Prints each run's median generation wall time, greedy list scheduling's time for
the same durations and their ratio (greedy / wall: 1 is greedy's); a machine with nothing else
running, as every timed figure here.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

from before_after import in_turns, versions

LATE_PONG = "es_ray/bench/data/pong_late_scripted.json"


def harness(cwd: Path, env: dict, out: Path, args: list[str]) -> list[dict]:
    cmd = [sys.executable, "-m", "es_ray.bench.scale", *args, "--json", str(out)]
    subprocess.run(cmd, cwd=cwd, env=env, check=True, stdout=subprocess.DEVNULL, timeout=3600)
    return json.loads(out.read_text())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--before", required=True)
    p.add_argument("--workers", type=int, nargs="+", default=[64, 128])
    p.add_argument("--dispatch", nargs="+", default=["direct", "per_node", "relayed"])
    p.add_argument("--pairs", type=int, default=1)
    p.add_argument("--late-pong", type=int, default=64, help="W of the late-Pong tail (0: none)")
    p.add_argument("--out", type=Path)
    args = p.parse_args(argv)
    rows: list[dict] = []
    with versions(args.before) as (envs, tmp):
        for pair in range(args.pairs):
            for name in in_turns(pair):
                cwd, env = envs[name]
                runs = [
                    (f"W={w}", ["--workers", str(w), "--dispatch", *args.dispatch, "--per-relay", "2"])
                    for w in args.workers
                ]
                if args.late_pong:
                    pong = ["--workers", str(args.late_pong), "--dispatch", "direct", "--recorded", LATE_PONG]
                    runs.append(("late pong", pong))
                for label, extra in runs:
                    for r in harness(cwd, env, tmp / f"{name}-{pair}-{len(rows)}.json", extra):
                        m = r["median"]
                        row = {
                            "version": name,
                            "pair": pair,
                            "run": label,
                            "workers": r["workers"],
                            "dispatch": r["dispatch_mode"],
                            "wall_s": m["wall_s"],
                            "greedy_s": m["greedy_s"],
                            "of_greedy": m["greedy_s"] / m["wall_s"],
                        }
                        rows.append(row)
                        print(json.dumps(row), flush=True)
    print(f"{'run':>10} {'dispatch':>9} {'before':>20} {'now':>20}")
    for key in sorted({(r["run"], r["dispatch"]) for r in rows}):
        cells = []
        for name in ("before", "now"):
            mine = [r for r in rows if (r["run"], r["dispatch"]) == key and r["version"] == name]
            wall = statistics.median(r["wall_s"] for r in mine)
            share = statistics.median(r["of_greedy"] for r in mine)
            cells.append(f"{wall:6.2f} s ({share:.3f})")
        print(f"{key[0]:>10} {key[1]:>9} {cells[0]:>20} {cells[1]:>20}")
    if args.out:
        args.out.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
