"""The default command's end-to-end time, this checkout against an earlier commit, in turns.

    python benchmarks/startup_before_after.py --before 498b485 [--pairs 5] [--set KEY=VALUE ...]

The earlier commit is checked out into a temporary git worktree and run with PYTHONPATH pointing
at it (same interpreter and packages); each pair runs the old and the new command one after the
other, alternating which goes first, on a machine with nothing else running. Prints each run's
first-generation and exit times (seconds after the command started), the medians, and the
ratio of the medians; also checks that both ended on the same θ.
"""

from __future__ import annotations

import argparse
import hashlib
import statistics
import sys
from pathlib import Path

from before_after import in_turns, versions

from es_ray.bench.startup import one_start


def timed_run(cwd: Path, env: dict, sets: list[str], out: Path) -> dict:
    start = one_start("configs/default.yaml", sets, out, cwd=cwd, env=env)
    theta = hashlib.sha256((out / "theta.npy").read_bytes()).hexdigest()[:16]
    return {"first_generation": start["first_generation"], "exit": start["exit"], "theta": theta}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--before", required=True, help="the earlier commit")
    p.add_argument("--pairs", type=int, default=5)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args(argv)
    runs: dict = {"before": [], "now": []}
    with versions(args.before) as (envs, tmp):
        for k in range(args.pairs):
            for name in in_turns(k):
                cwd, env = envs[name]
                r = timed_run(cwd, env, args.set, tmp / f"{name}{k}")
                runs[name].append(r)
                first, end = r["first_generation"], r["exit"]
                print(f"pair {k} {name:6s}: first generation {first:.2f} s, exit {end:.2f} s, θ {r['theta']}")
    med = {n: {m: statistics.median(r[m] for r in rs) for m in ("first_generation", "exit")} for n, rs in runs.items()}
    for name in ("before", "now"):
        print(
            f"median {name:6s}: first generation {med[name]['first_generation']:.2f} s, exit {med[name]['exit']:.2f} s"
        )
    for m in ("first_generation", "exit"):
        print(f"{m.replace('_', ' ')}: now / before = {med['now'][m] / med['before'][m]:.2f}")
    thetas = {r["theta"] for rs in runs.values() for r in rs}
    print("θ identical in every run" if len(thetas) == 1 else f"θ differs: {sorted(thetas)}")
    return 0 if len(thetas) == 1 else 1


if __name__ == "__main__":
    sys.exit(main())
