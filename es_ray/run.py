"""`python -m es_ray.run`: train a policy with ES on Ray.

    python -m es_ray.run [--config FILE] [--set KEY=VALUE]... [--out DIR] [--address ADDR]
    python -m es_ray.run --resume RUN_DIR [--set stop.KEY=VALUE]... [--address ADDR]
    python -m es_ray.run --fork RUN_OR_CHECKPOINT_DIR [--set optimizer.KEY=VALUE]... --out NEW

Without --config it runs configs/default.yaml (the built-in defaults, a CartPole job).
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from es_ray.cli import ArgParser, fail
from es_ray.config import Config, ConfigError, load_config
from es_ray.registry import names_help
from es_ray.runs.rundir import new_run_dir

DEFAULT_CONFIG = Path("configs/default.yaml")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = ArgParser(
        prog="python -m es_ray.run",
        description="Train a policy with Evolution Strategies on Ray.",
        epilog=f"Registered names (es_ray/registry.py): {names_help()}.",
    )
    p.add_argument("--config", help="YAML config (default: configs/default.yaml, or built-in defaults)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    p.add_argument("--out", help="run directory (default: runs/<name>-<timestamp>)")
    p.add_argument("--address", help="Ray cluster to join: auto or HOST:PORT (default: start Ray locally)")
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


RESUME_KEYS = ("stop.", "workers.", "checkpoint.", "eval.num_cpus")


def resume_config(args: argparse.Namespace) -> Config:
    run = Path(args.resume)
    if not (run / "config.yaml").is_file():
        raise ConfigError("--resume", f"{str(run)!r} holds no config.yaml", "the directory of an es_ray run")
    for text in args.set:
        key = text.split("=", 1)[0].strip()
        if not key.startswith(RESUME_KEYS):
            raise ConfigError(
                key,
                "cannot change when resuming (θ would no longer match an uninterrupted run)",
                "stop.*, workers.*, checkpoint.*, eval.num_cpus",
            )
    return load_config(run / "config.yaml", args.set, saved=True)


def ckpt_config(path: Path) -> Config:
    from es_ray.runs import checkpoint as ckpt

    try:
        return ckpt.load(path).config
    except ckpt.CheckpointError as exc:
        raise ConfigError("--fork", str(exc), "a valid es_ray checkpoint") from None


def resolve_config(args: argparse.Namespace) -> Config:
    path = args.config
    if path is None and DEFAULT_CONFIG.is_file():
        path = DEFAULT_CONFIG
    notes: list[str] = []
    config = load_config(path, args.set, notes=notes)
    for line in notes:
        print(f"note: {line}")
    from es_ray.play.players import check_playable  # gymnasium's registry: only once the config is read

    check_playable(config)
    return config


def check_out_dir(out: str | None) -> None:
    if out is None:
        return
    p = Path(out)
    if p.exists() and (not p.is_dir() or any(p.iterdir())):
        raise ConfigError(
            "--out",
            f"{out!r} exists and is not an empty directory",
            "a new or empty directory (nothing there is overwritten)",
        )


def format_line(m: dict) -> str:
    line = (
        f"gen {m['generation']:4d} | frames {m['frames']:>11,d} | {m['gen_fps']:8,.0f} f/s | "
        f"train mean {m['train_mean']:9.2f} max {m['train_max']:9.2f} | eval {m['eval_return']:9.2f} | "
        f"σ {m['sigma']:.4g} | {m['time_s']:7.1f} s"
    )
    budget = m.get("budget")
    if budget and 0 < budget < 1 and not m["stop"]:
        line += f" | ETA {m['time_s'] * (1 - budget) / budget:6.0f} s"
    return line


class Interrupted(Exception):
    """SIGINT or SIGTERM arrived; `exit_code` is 130 or 143, `resume_line` what to tell the user."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.exit_code = 128 + signum
        self.resume_line = f"interrupted ({self}) before the run started: nothing to resume"


def raise_interrupted(signum, frame):
    # A second signal while the checkpoint is being written is ignored, so that it completes.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise Interrupted(signum)


def catch_signals() -> None:
    """SIGINT and SIGTERM raise `Interrupted` (after ray.init, which installs its own SIGTERM handler)."""
    signal.signal(signal.SIGINT, raise_interrupted)
    signal.signal(signal.SIGTERM, raise_interrupted)


def train(
    config: Config,
    out: Path,
    address: str | None = None,
    echo=print,
    resume: bool = False,
    handle_signals: bool = False,
) -> dict:
    """Start or join Ray, run the driver until a stop condition, return the last metrics row.
    With `handle_signals`, SIGINT or SIGTERM checkpoints the last finished generation and
    raises `Interrupted` carrying the line that says how to resume."""
    import ray
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    from es_ray.runtime import resources
    from es_ray.runtime.driver import Driver, default_num_workers, generations
    from es_ray.runtime.pool import Members

    ray_connection = resources.connect_ray(address)
    if handle_signals:
        catch_signals()
    driver = None
    try:
        n = config.workers.num or default_num_workers(resources.eval_cpus(config))
        members = Members.training(config, n)  # what the driver's pool will hold
        members.check(ray_connection.joined, fixes=resources.run_fixes(config), echo=echo)
        # The driver runs beside this process, so the run directory is written on this machine.
        here = NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=False)
        driver = Driver.options(scheduling_strategy=here).remote(config, str(out.resolve()), resume)
        for m in generations(driver, lambda pending: echo(members.pending_line(pending))):
            if m.get("nothing_to_do"):  # a finished run resumed without a larger budget: one more would change θ
                stop = m["stop"]
                echo(f"nothing to do: the checkpoint already meets stop.{stop}; raise it with --set stop.{stop}=…")
                return {"stop": m["stop"]}
            for event in m["events"]:
                echo(f"note: {event}")
            echo(format_line(m))
            if m["stop"]:
                echo(f"stopped: {m['stop']} after {m['generation'] + 1} generations; run directory {out}")
                return m
    except Interrupted as stop:
        saved = ray.get(driver.save_interrupted.remote()) if driver is not None else None
        if saved is not None:
            generation, path = saved
            stop.resume_line = (
                f"interrupted ({stop}) in generation {generation}: checkpoint {Path(path).name} holds "
                f"the {generation} finished ones; continue with: python -m es_ray.run --resume {out}"
            )
        else:
            stop.resume_line = f"interrupted ({stop}) before the first generation: nothing to resume"
        raise
    finally:
        if driver is not None:
            ray.kill(driver)  # its workers go with it (it owns them)
        if ray_connection.connected:
            ray.shutdown()


def actor_error_reason(exc: Exception) -> str:
    """Why the driver actor died, in one line: Ray's message without its header and the actor's
    id fields (class_name, actor_id, pid, …, one per tab-indented line); the constructor's own
    exception, when it raised, is the last line."""
    lines = [line for line in str(exc).splitlines() if line.strip()]
    if "creation task" in str(exc):  # the constructor raised: its exception is the last line
        return lines[-1].strip()
    reasons = [line.strip() for line in lines if not line.startswith((" ", "\t"))]
    reasons = [line for line in reasons if not line.startswith("The actor died unexpectedly before finishing")]
    return " ".join(reasons) if reasons else str(exc)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        if args.resume:
            config, out = resume_config(args), Path(args.resume)
        elif args.fork:
            from es_ray.runs.fork import fork, forked_config, source_checkpoint

            check_out_dir(args.out)
            source = source_checkpoint(Path(args.fork))
            forked_config(ckpt_config(source), args.set)  # refuse a bad --set before anything is written
            config, out = fork(source, args.set, Path(args.out)), Path(args.out)
        else:
            config = resolve_config(args)
            check_out_dir(args.out)
            out = Path(args.out) if args.out else new_run_dir(config.name)
    except ConfigError as exc:
        return fail(exc)
    import ray

    catch_signals()  # until Ray starts; train() sets them again after ray.init
    try:
        train(config, out, args.address, resume=bool(args.resume or args.fork), handle_signals=True)
    except Interrupted as exc:
        print(exc.resume_line, file=sys.stderr)
        return exc.exit_code
    except ConfigError as exc:  # asked for more CPUs than this Ray has
        return fail(exc)
    except ray.exceptions.RayTaskError as exc:
        cause = exc.as_instanceof_cause()
        print(f"error: {cause.args[0] if cause.args else cause} (checkpoints in {out} are kept)", file=sys.stderr)
        return 1
    except ray.exceptions.RayActorError as exc:  # the driver could not start (its constructor raised)
        print(f"error: the run could not start: {actor_error_reason(exc)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
