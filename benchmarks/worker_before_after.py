"""What one worker costs to start and how fast it plays, this checkout against an earlier commit.

    python benchmarks/worker_before_after.py --before fc7f697 [--pairs 3] [--steps 20000]
                                             [--config configs/cartpole.yaml] [--set KEY=VALUE ...]

Each run is a fresh Python process doing what a worker does, without Ray: import es_ray, build
the config's `Evaluator` (environment and policy), then play episodes of θ₀ until `--steps`
agent steps. It prints the CPU seconds until the evaluator was ready, the episode steps per
second, and whether torch was loaded. The earlier commit is checked out into a temporary git
worktree and run with PYTHONPATH pointing at it (same interpreter and packages); each pair
runs old and new one after the other, alternating which goes first.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

from before_after import in_turns, versions

ROOT = Path(__file__).resolve().parents[1]

ONE_WORKER = """
import json, sys, time
t0 = time.process_time()
import numpy as np
from es_ray.config import load_config
from es_ray.play.rollout import Evaluator, run_episode
config = load_config(sys.argv[1], json.loads(sys.argv[3]))
evaluator = Evaluator(config, None)
policy = evaluator.policy
if policy.state_names:
    evaluator.set_state(policy.initial_state(evaluator.env, np.random.default_rng(0)))
ready = time.process_time() - t0
policy.set_flat(policy.init_theta(np.random.default_rng(0)))
steps, seed, t = 0, 0, time.perf_counter()
while steps < int(sys.argv[2]):
    steps, seed = steps + run_episode(evaluator.env, policy, seed)[1], seed + 1
rate = steps / (time.perf_counter() - t)
print(json.dumps({"ready_cpu_s": ready, "steps_per_s": rate, "torch": "torch" in sys.modules}))
"""


def one_worker(cwd: Path, env: dict, config: str, steps: int, sets: list[str]) -> dict:
    cmd = [sys.executable, "-c", ONE_WORKER, str(ROOT / config), str(steps), json.dumps(sets)]
    out = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--before", required=True, help="the earlier commit")
    p.add_argument("--pairs", type=int, default=3)
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--config", default="configs/cartpole.yaml")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args(argv)
    runs: dict = {"before": [], "now": []}
    with versions(args.before) as (envs, _):
        for k in range(args.pairs):
            for name in in_turns(k):
                cwd, env = envs[name]
                r = one_worker(cwd, env, args.config, args.steps, args.set)
                runs[name].append(r)
                print(
                    f"pair {k} {name:6s}: ready after {r['ready_cpu_s']:.2f} CPU-s, "
                    f"{r['steps_per_s']:.0f} steps/s, torch loaded: {r['torch']}"
                )
    for name in ("before", "now"):
        ready = statistics.median(r["ready_cpu_s"] for r in runs[name])
        rate = statistics.median(r["steps_per_s"] for r in runs[name])
        print(f"median {name:6s}: ready after {ready:.2f} CPU-s, {rate:.0f} steps/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
