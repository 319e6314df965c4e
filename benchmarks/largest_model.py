"""The largest models one node fine-tunes: Qwen2.5's shapes with random weights made here.

    python benchmarks/largest_model.py [--sizes 0.5B 1.5B] [--models DIR] [--json OUT]

0.5B (494M parameters, θ 1.84 GiB) full rank with θ on the node, as configs/llm/countdown_qwen.yaml
has it, and 1.5B (1,544M, θ 5.75 GiB) with rank-1 noise played 4 at a time (lockstep), θ on
the driver; each with 2 workers on this machine, λ = 4 (8 for lockstep), 2 problems × 4 tokens an
episode, 2 generations, a checkpoint each (es_ray.bench.node_memory.language_model_run). Prints
and records each run's node memory at its peak (every process's USS plus the object store), in
GiB and in θ's beside the ideal, by role, and the tokens/s. The models are made once in
`--models` (float32 safetensors, not committed).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

GIB = 2**30
RUNS = {  # size -> (θ's place, lockstep K, λ)
    "0.5B": ("node", 1, 4),
    "1.5B": ("driver", 4, 8),
}


def main(argv=None) -> int:
    from es_ray.bench.node_memory import ideal_thetas, language_model_run
    from es_ray.policies.causal_lm import make_random_qwen2

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", nargs="+", default=list(RUNS), choices=list(RUNS))
    p.add_argument("--models", type=Path, default=Path(tempfile.gettempdir()) / "es_ray_qwen_random")
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    rows = []
    for size in args.sizes:
        model = args.models / size
        if not (model / "config.json").exists():
            t0 = time.time()
            make_random_qwen2(model, size)
            print(f"made the {size} model in {time.time() - t0:.0f} s", flush=True)
        theta, lockstep, lam = RUNS[size]
        params = sum(f.stat().st_size for f in model.glob("*.safetensors")) / 4  # float32
        with tempfile.TemporaryDirectory() as tmp:
            r = language_model_run(model, Path(tmp) / "run", theta, lockstep=lockstep, lam=lam)
        theta_gib = params * 4 / GIB
        ideal = ideal_thetas(1 if lockstep > 1 else 2, 0.0, node_dispatchers=1 if theta == "node" else 0)
        row = {
            "size": size,
            "parameters": int(params),
            "theta_gib": theta_gib,
            "theta": theta,
            "lockstep": lockstep,
            "lam": lam,
            "peak_gib": r["peak_mib"] / 1024,
            "peak_thetas": r["peak_mib"] / 1024 / theta_gib,
            "ideal_thetas": ideal,
            "by_role_gib": {k: round(v / 1024, 2) for k, v in r["by_role_mib"].items()},
            "tokens_per_s": r["tokens_per_s"],
            "run_s": r["run_s"],
            "measured_at": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
