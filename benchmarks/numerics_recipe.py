"""What `cluster/numerics.env` (every library's kernels capped at AVX2, MKL in its AVX2
reproducibility mode) costs, measured in turns with the machine's own kernels: each turn a fresh
process (the variables choose kernels as a library loads).

    python benchmarks/numerics_recipe.py [--pairs 3] [--steps 2000]

Per turn: Pong frames/s through the training path of one worker (es_ray.bench.plain_limit, fast
path, one thread), the Nature network's forward at batch 1, its 10-slot lockstep forward
(r = 1), and a Humanoid-sized numpy MLP (376 → 256 → 256 → 17) forward per second; then the
numeric fingerprint's parts (es_ray.play.numerics), so that the table says whether the bits
changed too. Prints one JSON line per turn and the medians.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "cluster" / "numerics.env"

TURN = r"""
import json, sys, time
import numpy as np, torch, gymnasium as gym
torch.set_num_threads(1)
from es_ray.bench.plain_limit import plain_limit
from es_ray.config import load_config
from es_ray.envs.make import make_env
from es_ray.optimizers.lowrank import LowRankLayout
from es_ray.play.numerics import fingerprint
from es_ray.play.rollout import build_policy
from es_ray.policies.mlp import MLPPolicy

def per_s(f, seconds=2.0):
    f()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        f(); n += 1
    return n / (time.perf_counter() - t0)

out = {"pong_frames_per_s": plain_limit(STEPS, fast=True)["frames_per_s"]}
rng = np.random.default_rng(0)
config = load_config(None, ["env.id=ALE/Pong-v5", "policy.name=nature"])
env = make_env(config.env)
nature = build_policy(config, env)
nature.set_state(nature.probe_state(rng)); nature.set_flat(nature.init_theta(rng)); nature.refresh()
frame = rng.integers(0, 256, (4, 84, 84), dtype=np.uint8)
out["nature_forwards_per_s"] = per_s(lambda: nature.outputs(frame))
layout = LowRankLayout(nature.param_shapes(), 1)
net = nature.lockstep(10, layout); net.set_theta(nature.get_flat())
for k in range(10):
    net.load(k, 0.05, rng.standard_normal(layout.noise_dim).astype(np.float32))
x = torch.from_numpy(rng.integers(0, 256, (10, 4, 84, 84)).astype(np.float32))
x = x.contiguous(memory_format=torch.channels_last)
out["lockstep10_forwards_per_s"] = per_s(lambda: net.forward(x))
mlp = MLPPolicy(376, gym.spaces.Box(-0.4, 0.4, (17,)), [256, 256], obs_norm=False)
mlp.set_flat(mlp.init_theta(rng))
obs = rng.standard_normal(376).astype(np.float32)
out["mlp_forwards_per_s"] = per_s(lambda: mlp.outputs(obs))
out["fingerprint"] = dict(fingerprint(nature, env.observation_space, (4, 1)).parts)
print(json.dumps(out))
"""


def recipe_variables() -> dict[str, str]:
    """The NAME=VALUE lines of cluster/numerics.env (comments and blank lines skipped)."""
    out = {}
    for line in RECIPE.read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            name, value = line.split("=", 1)
            out[name] = value.strip('"')
    return out


# An AVX2-only node, emulated on this one: every library held below AVX-512 by its own variable.
AVX2_NODE = {
    "ONEDNN_MAX_CPU_ISA": "AVX2",
    "ATEN_CPU_CAPABILITY": "avx2",
    "MKL_ENABLE_INSTRUCTIONS": "AVX2",
    "OPENBLAS_CORETYPE": "Haswell",
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR AVX512F AVX512CD AVX512_SKX AVX512_CLX AVX512_CNL",
}


def turn(recipe: bool, steps: int, node: dict | None = None) -> dict:
    env = {**os.environ, **(node or {}), **(recipe_variables() if recipe else {})}
    code = TURN.replace("STEPS", str(steps))
    done = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--pairs", type=int, default=3)
    p.add_argument("--steps", type=int, default=2000, help="Pong agent steps per turn")
    args = p.parse_args()
    runs = {False: [], True: []}
    for i in range(args.pairs):
        for recipe in (False, True) if i % 2 == 0 else (True, False):  # in turns: ABBA…
            result = turn(recipe, args.steps)
            runs[recipe].append(result)
            print(json.dumps({"recipe": recipe, **result}), flush=True)
    for key in ("pong_frames_per_s", "nature_forwards_per_s", "lockstep10_forwards_per_s", "mlp_forwards_per_s"):
        native = statistics.median(r[key] for r in runs[False])
        capped = statistics.median(r[key] for r in runs[True])
        print(f"{key}: native {native:,.0f}, recipe {capped:,.0f} ({capped / native:.2f}×)")
    for recipe in (False, True):
        prints = {json.dumps(r["fingerprint"], sort_keys=True) for r in runs[recipe]}
        print(f"fingerprints {'recipe' if recipe else 'native'}: {sorted(prints)}")
        node = turn(recipe, 100, AVX2_NODE)["fingerprint"]
        which = "recipe" if recipe else "native"
        print(f"fingerprint {which} on an emulated AVX2 node: {json.dumps(node, sort_keys=True)}")


if __name__ == "__main__":
    main()
