"""`python -m es_ray.run`: train a policy with ES on Ray.

    python -m es_ray.run [--config FILE] [--set KEY=VALUE]... [--out DIR_OR_URI] [--address ADDR]
    python -m es_ray.run --resume RUN_DIR_OR_URI [--set stop.KEY=VALUE]... [--address ADDR]
    python -m es_ray.run --fork RUN_OR_CHECKPOINT_DIR [--set optimizer.KEY=VALUE]... --out NEW

Without --config it runs configs/default.yaml (the built-in defaults, a CartPole job). A run
directory may be a URI (s3://bucket/prefix, gs://…): the run writes a local copy and uploads it
there as it goes (es_ray.runs.storage).
"""

from __future__ import annotations

import argparse
import sys

from es_ray.api import prepare_run
from es_ray.cli import ArgParser, fail, read_runtime_env
from es_ray.config import ConfigError
from es_ray.errors import RunError
from es_ray.registry import names_help
from es_ray.runs.rundir import DiskWriteError
from es_ray.runtime.launch import Interrupted, actor_error_reason, catch_signals, on_disk_line, run_training

__all__ = ["main", "actor_error_reason", "Interrupted"]


def parse_args(argv: list[str] | None, prog: str = "es-ray train") -> argparse.Namespace:
    p = ArgParser(
        prog=prog,
        description="Train a policy with Evolution Strategies on Ray.",
        epilog=f"Registered names (es_ray/registry.py): {names_help()}.",
    )
    p.add_argument("--config", help="YAML config (default: configs/default.yaml, or built-in defaults)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    p.add_argument("--out", help="run directory or URI, e.g. s3://bucket/prefix (default: runs/<name>-<timestamp>)")
    p.add_argument("--address", help="Ray cluster to join: auto or HOST:PORT (default: start Ray locally)")
    p.add_argument(
        "--runtime-env",
        metavar="FILE",
        help="YAML or JSON file: Ray's runtime_env for the job (working_dir, py_modules, pip), as ray.runtime_env",
    )
    p.add_argument("--resume", metavar="RUN_DIR", help="continue a run from its newest valid checkpoint")
    p.add_argument(
        "--fork",
        metavar="RUN_OR_CHECKPOINT_DIR",
        help="start a new run (--out) from a run's newest checkpoint, or from a checkpoint, with --set changes",
    )
    args = p.parse_args(argv)
    if args.resume and (args.config or args.out):
        p.error("--resume takes the config and directory of the run; drop --config/--out")
    if args.fork and (args.config or args.resume):
        p.error("--fork takes the config of the checkpoint it starts from; drop --config/--resume")
    if args.fork and not args.out:
        p.error("--fork needs --out NEW, the new run's directory")
    return args


def main(argv: list[str] | None = None, prog: str = "es-ray train") -> int:
    args = parse_args(argv, prog)
    catch_signals()  # from here a Ctrl-C is one line and 130; run_training sets them again after ray.init
    try:
        runtime_env = read_runtime_env(args.runtime_env) if args.runtime_env else None
        run = prepare_run(
            args.config, overrides=args.set, out=args.out, resume=args.resume, fork=args.fork, runtime_env=runtime_env
        )
        import ray
    except ConfigError as exc:
        return fail(exc)
    except Interrupted as exc:
        print(f"interrupted ({exc}) before the run started: nothing to resume", file=sys.stderr)
        return exc.exit_code
    try:
        resume = run.from_checkpoint
        run_training(run.config, run.run_dir, args.address, resume=resume, handle_signals=True, **run.where())
    except Interrupted as exc:  # its line from the checkpoint it asked for, or (Ray starting or ending) the disk
        shown = run.storage.uri if run.storage is not None else run.run_dir
        print(exc.resume_line or on_disk_line(run.run_dir, f"interrupted ({exc})", shown), file=sys.stderr)
        return exc.exit_code
    except ConfigError as exc:  # asked for more CPUs than this Ray has
        return fail(exc)
    except RunError as exc:  # the run had to stop: a full disk, an environment that keeps raising, …
        shown = run.storage.uri if run.storage is not None else run.run_dir
        kept = "" if isinstance(exc, DiskWriteError) else f" (checkpoints in {shown} are kept)"  # it says which
        print(f"error: {exc}{kept}", file=sys.stderr)
        return 1
    except ray.exceptions.RayActorError as exc:  # the driver could not start (its constructor raised)
        print(f"error: the run could not start: {actor_error_reason(exc)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
