"""`python -m es_ray.evaluate`: the paper's evaluation protocol for a trained θ.

    python -m es_ray.evaluate RUN_DIR_OR_CHECKPOINT [--episodes 30] [--seed S] [--max-steps 25000]
                              [--out FILE.json] [--video DIR] [--video-episodes 1] [--address ADDR]

30 episodes with up to 30 random no-ops at reset and the full 25,000-step cap, played in
parallel by Ray workers. Writes a JSON with one return and one length per episode, their
mean and std, and the checkpoint used. `--video` also records episodes in colour as MP4.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from es_ray.cli import ArgParser, fail
from es_ray.config import ConfigError
from es_ray.errors import RunError
from es_ray.play.baselines import eval_config, evaluate_random, record_video  # noqa: F401 (the command's names)
from es_ray.runs.checkpoint import MANIFEST
from es_ray.runs.policy_source import load_source
from es_ray.runtime.evaluation import evaluate_parallel  # noqa: F401


def parse_args(argv, prog: str = "es-ray evaluate"):
    p = ArgParser(prog=prog, description="Evaluate a trained policy (paper protocol).")
    p.add_argument("source", help="run directory or checkpoints/gen_<N> directory (or its URI: s3://…)")
    p.add_argument("--episodes", type=int, default=30)
    p.add_argument("--seed", type=int, default=0, help="seed of the evaluation episodes (no-op starts)")
    p.add_argument(
        "--max-steps",
        type=int,
        default=None,
        help="episode cap in agent steps (default: 25,000 on Atari as in the paper, else the run's cap)",
    )
    p.add_argument("--out", help="JSON file (default: <run dir>/evaluation[_gen_<N>][_random]_seed<S>.json)")
    p.add_argument("--video", metavar="DIR", help="record episodes as colour MP4 files in DIR")
    p.add_argument("--video-episodes", type=int, default=1, help="how many of the episodes to record")
    p.add_argument(
        "--random",
        action="store_true",
        help="play uniformly random actions instead of θ (the baseline of the paper's tables)",
    )
    p.add_argument("--workers", type=int, default=None, help="Ray workers (default: one per CPU)")
    p.add_argument("--address", help="Ray cluster to join (default: start Ray locally)")
    args = p.parse_args(argv)
    for name, low in (("episodes", 1), ("max_steps", 1), ("video_episodes", 0)):
        if getattr(args, name) is not None and getattr(args, name) < low:
            raise ConfigError(f"--{name.replace('_', '-')}", f"{getattr(args, name)}", f"an integer >= {low}")
    if args.workers is not None and args.workers < 1:
        raise ConfigError("--workers", f"{args.workers}", "an integer >= 1")
    return args


def summarise(result: dict) -> str:
    r = result["returns"]
    return (
        f"{result['env']}: {len(r)} episodes of {result['source']}\n"
        f"return {result['mean']:.2f} ± {result['std']:.2f} (min {min(r):g}, max {max(r):g}), "
        f"mean length {np.mean(result['lengths']):.0f} steps"
    )


def main(argv=None, prog: str = "es-ray evaluate") -> int:
    from es_ray.api import evaluate

    try:
        args = parse_args(argv, prog)
        if args.random and args.video:
            raise ConfigError("--video", "not available with --random", "--video for a trained θ")
        from es_ray.runs.storage import local_source

        # a URI's run is pulled into its local copy (es_ray.runs.storage) and read there
        local = local_source(args.source, "source", warn=lambda m: print(m, file=sys.stderr))
        source = load_source(local, warn=lambda m: print(m, file=sys.stderr))
        result = evaluate(
            local,
            args.episodes,
            seed=args.seed,
            max_steps=args.max_steps,
            workers=args.workers,
            address=args.address,
            random=args.random,
            echo=lambda line: None,  # load_source above has said it once
        )
    except ConfigError as exc:  # also more --workers than this Ray has CPUs
        return fail(exc)
    except RunError as exc:  # the evaluation could not go on: an environment that kept raising, nodes that disagree
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if args.video:
        config = eval_config(source.config, args.max_steps)
        Path(args.video).mkdir(parents=True, exist_ok=True)
        for k in range(min(args.video_episodes, args.episodes)):
            path = Path(args.video) / f"episode_{k:02d}.mp4"
            ret, steps = record_video(config, source.theta, source.policy_state, args.seed, k, path)
            result["videos"].append({"episode": k, "path": str(path), "return": ret, "steps": steps})
    src = local
    if (src / MANIFEST).is_file():  # a checkpoint: write beside the run's files, not into the checkpoint
        folder, prefix = src.parent.parent, f"evaluation_{src.name}"
    else:
        folder, prefix = src, "evaluation"
    out = Path(args.out) if args.out else folder / f"{prefix}{'_random' if args.random else ''}_seed{args.seed}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(summarise(result))
    print(f"wrote {out}")
    if not args.out:
        _upload_beside(args.source, folder, out)
    return 0


def _upload_beside(source: str, folder: Path, out: Path) -> None:
    """An evaluation of a run at a URI goes there too, beside the run's files."""
    from es_ray.runs.storage import is_uri, open_remote, split_checkpoint

    if not is_uri(source):
        return
    run_uri = split_checkpoint(source)[0]
    open_remote(run_uri, "source").upload(out, out.name)
    print(f"wrote {run_uri}/{out.name}")


if __name__ == "__main__":
    sys.exit(main())
