"""Where the seconds go before generation 0 (issue 25, part 2: measure first).

    python benchmarks/startup_breakdown.py [--config configs/default.yaml] [--repeats 3]

Each repeat runs, in a fresh interpreter, the steps `python -m es_ray.run` takes one after the
other, timed with perf_counter: importing es_ray's command and API, reading and checking the
config, `ray.init`, then the driver's own work done here in-process (so that each part can be
timed): the probe environment and policy (θ₀, the VBN reference batch where there is one), the
noise table made and put, the worker actors started and attached, and the first generation.
Prints one line per repeat and the median of each part; a measurement, not a test.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys

ONE_RUN = r"""
import json, sys, time
t0 = time.perf_counter()
marks = {}
def mark(name):
    marks[name] = time.perf_counter() - t0 - sum(marks.values())

import es_ray.api
import es_ray.runtime.launch
mark("import")
config, out = es_ray.api.prepare(sys.argv[1], overrides=sys.argv[3:], out=sys.argv[2], echo=lambda _: None)
mark("config")
import ray
ray.init(address="local", include_dashboard=False, logging_level=40)
mark("ray_init")
from es_ray.play.players import run_policy
from es_ray.runtime.noise_table import place_noise_table
from es_ray.seeding import REFERENCE, stream
run_policy(config, stream(config.seed, REFERENCE))
mark("policy_and_reference")
place_noise_table(config)
mark("noise_table")
from es_ray.runtime.training import Training
training = Training(config, str(out))  # makes the policy and the noise table again: this part repeats them
t_init = time.perf_counter()
training.start(None)
mark("training_init_and_workers")
marks["workers"] = time.perf_counter() - t_init
marks["training_init_and_workers"] -= marks["workers"]
training.step()
mark("first_generation")
training.close()
ray.shutdown()
print(json.dumps(marks))
"""


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default="configs/default.yaml")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = p.parse_args(argv)
    runs = []
    for k in range(args.repeats):
        out = f"/tmp/es_ray_startup_{k}_{id(runs)}"
        proc = subprocess.run(
            [sys.executable, "-c", ONE_RUN, args.config, out, *args.set], capture_output=True, text=True, timeout=600
        )
        if proc.returncode != 0:
            print(proc.stderr[-3000:], file=sys.stderr)
            return 1
        marks = json.loads(proc.stdout.strip().splitlines()[-1])
        runs.append(marks)
        print(" | ".join(f"{name} {seconds:.2f} s" for name, seconds in marks.items()))
    medians = {name: statistics.median(r[name] for r in runs) for name in runs[0]}
    print("median: " + " | ".join(f"{name} {seconds:.2f} s" for name, seconds in medians.items()))
    print(f"median total: {sum(medians.values()):.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
