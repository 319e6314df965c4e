"""Object-store soak: does a long run hold Ray's object store steady?

    python benchmarks/object_store_soak.py cartpole --generations 3000
    python benchmarks/object_store_soak.py ga_nature --generations 100

Runs es_ray.train on a local Ray and samples Ray's own accounting of the object store (the
raylet's store statistics, what `ray memory --stats-only` prints) every 50 ms in a thread
beside the run. It reports the peak and the level at the end, against the bound a run must keep:
the noise table (put once), the policy state and at most two generations' search states (the
one being played and the previous one, which a worker holds until its next task) plus 1 MiB
of small objects (tasks' results, actor handles). Exit status 1 when the peak passes the bound.
Writes one JSON with every figure (--out). Not part of the test suite: it takes minutes.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
import time
from pathlib import Path

import ray

import es_ray

MIB = 1024 * 1024
CASES = {
    # CartPole: a small θ, thousands of generations (the paper's runs reach ~2,000 at 400 CPUs)
    "cartpole": [
        "workers.num=2",
        "eval.num_cpus=0",
        "noise.size=10000000",
        "stop.eval_return=null",
        "checkpoint.every=100",
        "optimizer.lam=10",
        "optimizer.mu=5",
        "env.max_episode_steps=50",
    ],
    # The Deep GA on the Nature network: 20 parents × 1.7M weights = 128.7 MiB put every generation
    "ga_nature": [
        "env.id=ALE/Pong-v5",
        "policy.name=nature",
        "optimizer.name=ga",
        "optimizer.lam=24",
        "optimizer.truncation=20",
        "optimizer.sigma=0.002",
        "optimizer.validate=1",
        "optimizer.validation_episodes=1",
        "workers.num=2",
        "eval.num_cpus=0",
        "eval.every=10",
        "eval.episodes=1",
        "noise.size=10000000",
        "env.max_episode_steps=10",
        "stop.eval_return=null",
        "stop.time_s=null",
        "stop.frames=null",
        "checkpoint.every=50",
        "policy.reference_prob=0.5",  # the VBN reference batch from 256 random steps, not 12,800
    ],
}


def store_bytes() -> int:
    """Bytes in this node's object store now, as the raylet accounts them."""
    from ray._private.internal_api import get_memory_info_reply, get_state_from_address

    state = get_state_from_address(ray.get_runtime_context().gcs_address)
    return int(get_memory_info_reply(state).store_stats.object_store_bytes_used)


class Sampler(threading.Thread):
    def __init__(self, every_s: float = 0.05):
        super().__init__(daemon=True)
        self.every_s, self.samples, self.done = every_s, [], threading.Event()

    def run(self) -> None:
        while not self.done.is_set():
            self.samples.append((time.time(), store_bytes()))
            self.done.wait(self.every_s)


def search_state_bytes(run: es_ray.Run) -> int:
    """One generation's search state: θ (and a scale) for most strategies, T parents for the GA."""
    d = run.theta.size
    o = run.config.optimizer
    return (o.params.truncation if o.name == "ga" else 2) * d * 4  # 2: θ and a per-coordinate scale at most


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("case", choices=sorted(CASES))
    p.add_argument("--generations", type=int, default=None)
    p.add_argument("--out", default=None, help="JSON file (default: runs/soak_<case>.json)")
    args = p.parse_args(argv)
    generations = args.generations or (3000 if args.case == "cartpole" else 100)
    sets = [*CASES[args.case], f"stop.generations={generations}"]
    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level=logging.WARNING)
    sampler = Sampler()
    try:
        baseline = store_bytes()
        sampler.start()
        t0 = time.time()
        rows = []
        run = es_ray.train(
            overrides=sets,
            out=Path("runs") / f"soak_{args.case}_{int(t0)}",
            echo=lambda _: None,
            callbacks=[lambda row: rows.append((time.time(), row["generation"])) and None],
        )
        wall = time.time() - t0
        sampler.done.set()
        sampler.join()
        time.sleep(1.0)
        end = store_bytes()  # after the run: what it left behind
    finally:
        sampler.done.set()
        ray.shutdown()
    values = [b for _, b in sampler.samples]
    noise = run.config.noise.size * 4
    state = sum(v.nbytes for v in run.policy_state.values())
    search = search_state_bytes(run)
    bound = noise + state + 2 * search + MIB
    late = [b for t, b in sampler.samples if t > t0 + wall / 2]
    result = {
        "case": args.case,
        "generations": generations,
        "wall_s": round(wall, 1),
        "samples": len(values),
        "baseline_mib": round(baseline / MIB, 2),
        "peak_mib": round(max(values) / MIB, 2),
        "peak_in_second_half_mib": round(max(late) / MIB, 2) if late else None,
        "median_mib": round(sorted(values)[len(values) // 2] / MIB, 2),
        "during_last_generation_mib": round(values[-1] / MIB, 2),
        "after_the_run_mib": round(end / MIB, 2),
        "noise_table_mib": round(noise / MIB, 2),
        "policy_state_mib": round(state / MIB, 2),
        "search_state_mib": round(search / MIB, 2),
        "bound_mib": round(bound / MIB, 2),
        "within_bound": max(values) <= bound,
        "config": sets,
    }
    out = Path(args.out or f"runs/soak_{args.case}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    return 0 if result["within_bound"] else 1


if __name__ == "__main__":
    sys.exit(main())
