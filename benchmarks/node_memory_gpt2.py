"""A node's memory for GPT-2 small's shape (124M parameters, θ 475 MiB, random weights made here)
on every language-model path, less the same run with a tiny model, in θ's beside the ideal.

    python benchmarks/node_memory_gpt2.py [--paths driver node lockstep] [--json OUT]

Each path is configs/llm/countdown_qwen.yaml (OpenAI ES, plain step, counter noise) with 2
workers, 2 problems × 4 tokens an episode, 2 generations, a checkpoint each
(es_ray.bench.node_memory.language_model_run): full rank with θ on the driver (λ = 4), full
rank with θ on the node (λ = 4), rank-1 noise played 4 at a time with θ on the driver (λ = 8).
The ideal (es_ray.bench.node_memory.ideal_thetas) counts 2 workers' candidate buffers at full
rank, one shared buffer in lockstep, and the node dispatcher's θ with θ on the node. The
by-role figures are what 124M added to each role at the peak, in θ's.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

MIB = 2**20
PATHS = {  # name -> (θ's place, lockstep K, λ)
    "driver": ("driver", 1, 4),
    "node": ("node", 1, 4),
    "lockstep": ("driver", 4, 8),
}
GPT2_SMALL = dict(n_embd=768, n_layer=12, n_head=12, n_positions=1024, vocab_size=50257)


def main(argv=None) -> int:
    from es_ray.bench.node_memory import ideal_thetas, language_model_run
    from es_ray.policies.causal_lm import make_random_model

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--paths", nargs="+", default=list(PATHS), choices=list(PATHS))
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        models = {
            "big": make_random_model(f"{tmp}/gpt2", seed=0, **GPT2_SMALL),
            "tiny": make_random_model(f"{tmp}/tiny", seed=0),
        }
        theta_mib = sum(f.stat().st_size for f in Path(models["big"]).glob("*.safetensors")) / MIB
        for name in args.paths:
            theta, lockstep, lam = PATHS[name]
            runs = {
                size: language_model_run(model, Path(tmp) / f"{name}-{size}", theta, lockstep=lockstep, lam=lam)
                for size, model in models.items()
            }
            above = (runs["big"]["peak_mib"] - runs["tiny"]["peak_mib"]) / theta_mib
            ideal = ideal_thetas(1 if lockstep > 1 else 2, 0.0, node_dispatchers=1 if theta == "node" else 0)
            roles = set(runs["big"]["by_role_mib"]) | set(runs["tiny"]["by_role_mib"])
            added = {
                r: round((runs["big"]["by_role_mib"].get(r, 0) - runs["tiny"]["by_role_mib"].get(r, 0)) / theta_mib, 2)
                for r in sorted(roles)
            }
            row = {
                "path": name,
                "theta": theta,
                "lockstep": lockstep,
                "lam": lam,
                "theta_mib": theta_mib,
                "above_tiny_thetas": above,
                "ideal_thetas": ideal,
                "of_ideal": above / ideal,
                "added_by_role_thetas": {r: v for r, v in added.items() if abs(v) >= 0.05},
                "big": runs["big"],
                "tiny": runs["tiny"],
                "measured_at": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            }
            rows.append(row)
            print(
                json.dumps({k: v for k, v in row.items() if k not in ("big", "tiny")}),
                flush=True,
            )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
