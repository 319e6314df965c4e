"""`python -m es_ray.tune`: Ray Tune sweeps where every trial is a full ES run.

    python -m es_ray.tune --config FILE --grid optimizer.mu=10,20,50 --grid optimizer.sigma=0.005,0.01
                          [--samples K] [--set KEY=VALUE]... [--scheduler asha] [--out DIR] [--address ADDR]
    python -m es_ray.tune --config FILE --samples 4 --scheduler pbt --perturb optimizer.sigma
                          [--perturb optimizer.lr] [--interval 4] [--quantile 0.25] [--out DIR]

Each trial reserves its driver and all its workers together (a PlacementGroupFactory:
an empty head bundle for the trial function and the driver, one CPU bundle per worker),
so trials never starve each other. Each trial writes an ordinary run directory under
`<out>/runs/<trial>`, reports eval_return and frames to Tune every generation, and hands
every es_ray checkpoint to Tune. Rerunning the same command with the same --out resumes an
interrupted sweep: unfinished trials continue from their newest checkpoint, exactly.

With `--scheduler pbt` (Ray Tune's PopulationBasedTraining, Jaderberg et al. 2017) the trials are
a population: every `--interval` generations the bottom `--quantile` copies a top trial's
checkpoint and perturbs the `--perturb` keys; the copy is an es_ray fork (es_ray.runs.fork), so the
trial continues in a new run directory `<trial>-fork<k>` whose run.json names its donor, and
`<out>/lineage.json` lists every run directory's chain of forks.

A sweep can also live in a file with a top-level `sweep:` section (see
configs/tune/paper_mu.yaml): `sweep.base` names the run config, `sweep.grid` maps keys to
lists, `sweep.samples` repeats the grid over seeds; other top-level keys override the base.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import shutil
import sys
from pathlib import Path

import yaml

from es_ray.cli import ArgParser, fail, read_runtime_env
from es_ray.config import Config, ConfigError, apply_overrides, build_config, load_config, to_dict
from es_ray.play.players import check_playable
from es_ray.registry import names_help

EXPERIMENT = "sweep"


def parse_grid(text: str) -> tuple[str, list]:
    if "=" not in text or not text.split("=", 1)[1].strip():
        raise ConfigError("--grid", f"{text!r} is not KEY=V1,V2,...", "--grid optimizer.mu=10,20,50")
    key, values = text.split("=", 1)
    return key.strip(), [yaml.safe_load(v) for v in values.split(",")]


def flatten(data: dict, prefix: str = "") -> list[str]:
    out = []
    for k, v in data.items():
        if isinstance(v, dict):
            out += flatten(v, f"{prefix}{k}.")
        else:
            out.append(f"{prefix}{k}={json.dumps(v)}")
    return out


def read_sweep(args) -> tuple[str | None, list[str], dict[str, list], int]:
    """(base config path, --set overrides, grid, samples) from the command line and sweep file."""
    base, sets, grid, samples = args.config, list(args.set), dict(parse_grid(g) for g in args.grid), args.samples
    if base and Path(base).is_file():
        try:
            data = yaml.safe_load(Path(base).read_text()) or {}
        except yaml.YAMLError:
            raise ConfigError("--config", f"cannot parse {base!r}", "valid YAML") from None
        if isinstance(data, dict) and "sweep" in data:
            spec = data.pop("sweep") or {}
            unknown = set(spec) - {"base", "grid", "samples"}
            if unknown:
                raise ConfigError(f"sweep.{sorted(unknown)[0]}", "unknown key", "base, grid, samples")
            base = spec.get("base")  # relative to the working directory, else to the sweep file
            if base and not Path(base).is_file():
                base = str(Path(args.config).parent / base)
            sets = flatten(data) + sets
            grid = {**{k: list(v) for k, v in (spec.get("grid") or {}).items()}, **grid}
            samples = args.samples if args.samples != 1 else int(spec.get("samples", 1))
    if samples < 1:
        raise ConfigError("--samples", f"{samples}", "an integer >= 1")
    if not grid and samples == 1:
        raise ConfigError("--grid", "nothing to sweep", "at least one --grid KEY=V1,V2 or --samples K > 1")
    return base, sets, grid, samples


def trial_config(base: str | None, sets: list[str], overrides: dict, notes: list[str] | None = None) -> Config:
    return load_config(base, sets + [f"{k}={json.dumps(v)}" for k, v in overrides.items()], notes=notes)


def resolved_base(base: str | None, sets: list[str]) -> dict:
    """The base config with the --set overrides, as the YAML's mapping, so that trials need no
    file (they run in other directories, maybe on other nodes)."""
    return to_dict(load_config(base, sets))


def trial_config_of(params: dict) -> Config:
    """A trial's config: the base mapping with the trial's values over it; a grid value that
    switches optimizer.name drops the base's keys the strategy does not take, as --set does."""
    overrides = [f"{k}={json.dumps(v)}" for k, v in params["overrides"].items()]
    # The sweep's saved base, maybe written by an older es_ray: read as a run's saved config is
    # (es_ray.config.upgrade_saved), so that its trials resume as they ran.
    if "base" not in params:  # a sweep started by es_ray 0.2.0 holds KEY=VALUE lines: its whole config
        data: dict = {}
        apply_overrides(data, params["sets"])
        return build_config(data, overrides, saved=True)
    return build_config(copy.deepcopy(params["base"]), overrides, saved=True)


def with_worker_count(first: Config, sets: list[str], cpus: float | None = None) -> tuple[Config, list[str]]:
    """The trials' training workers counted once, as a run counts them (resources.num_workers,
    on the cluster or on `cpus`), and written into every trial's config: the trial's placement
    group and its Training then hold the same number."""
    if first.workers.num:
        return first, sets
    from es_ray.runtime import resources

    n = resources.num_workers(first, cpus)
    return dataclasses.replace(first, workers=dataclasses.replace(first.workers, num=n)), [*sets, f"workers.num={n}"]


def trial_cpus(config: Config) -> tuple[float, str]:
    """What one trial reserves: its training workers and evaluation worker, in words too."""
    from es_ray.runtime import resources

    needed, what = resources.training_cpus(config, config.workers.num)
    return needed, f"{what}, per trial"


def trial_resources(config: Config):
    from ray.tune import PlacementGroupFactory

    bundles = [{}] + [{"CPU": 1}] * config.workers.num
    if config.eval.episodes and config.eval.num_cpus > 0:
        bundles.append({"CPU": config.eval.num_cpus})
    return PlacementGroupFactory(bundles)


def run_trial(params: dict) -> None:
    """One Tune trial: a run (es_ray.runtime.launch.run_training) inside the trial's placement group,
    to its stop condition; a driver that dies restarts from the newest checkpoint, as for `run`."""
    from ray import tune

    from es_ray.runs import checkpoint as ckpt
    from es_ray.runs.fork import fork
    from es_ray.runs.rundir import RunDir
    from es_ray.runtime.launch import run_training

    config = trial_config_of(params)
    runs_root = Path(params["runs_root"])
    run_dir = current_run_dir(runs_root, tune.get_context().get_trial_name())
    resume = ckpt.latest_valid(run_dir, warn=lambda _: None) is not None
    restored = tune.get_checkpoint()
    if restored is not None:
        with restored.as_directory() as d:
            if resume and not is_own_checkpoint(run_dir, Path(d)):
                # PBT's exploit: another trial's checkpoint under this trial's (explored) config
                run_dir = next_run_dir(run_dir)
                source = donor_checkpoint(runs_root, Path(d))
                config = fork(source, [f"{k}={json.dumps(v)}" for k, v in flatten_overrides(config)], run_dir)
            elif not resume:  # the local run dir is gone: start from Tune's copy
                target = run_dir / "checkpoints" / _checkpoint_name(Path(d))
                target.parent.mkdir(parents=True, exist_ok=True)
                shutil.copytree(d, target, dirs_exist_ok=True)
        resume = True
    report = TrialReport(run_dir)
    last = run_training(config, run_dir, echo=trial_echo, resume=resume, on_row=report, in_trial=True)
    if "generation" not in last:
        # restored at its stop condition (PBT exploits at the last step too): report where it
        # stands, so that the trial's result is not empty
        rows = RunDir(run_dir).read_metrics()
        if rows:
            tune.report({k: rows[-1].get(k) for k in TrialReport.KEYS})


def trial_echo(line: str) -> None:
    """A trial's lines: the notes (a driver restarted, a warning) go to its log, the rows do not."""
    if line.startswith(("note:", "warning:")):
        print(line, flush=True)


class TrialReport:
    """`on_row` of a trial's run (es_ray.runtime.launch.run_training): each generation's metrics to
    Tune, with the run's newest checkpoint when there is a new one; a generation that a restarted
    driver plays again is not reported twice, so Tune's iterations stay the generations."""

    KEYS = ("generation", "frames", "eval_return", "train_mean", "train_max", "sigma", "time_s")

    def __init__(self, run_dir: Path):
        self.run_dir, self.reported, self.last_eval, self.generation = run_dir, None, None, -1

    def __call__(self, row: dict) -> None:
        from ray import tune

        from es_ray.runs import checkpoint as ckpt

        if row["generation"] <= self.generation:
            return
        self.generation = row["generation"]
        metrics = {k: row[k] for k in self.KEYS}
        # With eval.every > 1 the generations between evaluations carry the last measured return,
        # so that Tune's schedulers never compare a trial by a NaN.
        if math.isnan(metrics["eval_return"]) and self.last_eval is not None:
            metrics["eval_return"] = self.last_eval
        self.last_eval = metrics["eval_return"] if not math.isnan(metrics["eval_return"]) else self.last_eval
        newest = ckpt.list_checkpoints(self.run_dir)
        if newest and newest[-1] != self.reported:
            self.reported = newest[-1]
            tune.report(metrics, checkpoint=tune.Checkpoint.from_directory(str(self.reported)))
        else:
            tune.report(metrics)


def current_run_dir(runs_root: Path, trial: str) -> Path:
    """A trial's run directory: `<trial>`, then `<trial>-fork<k>` after its k-th PBT exploit."""
    forks = sorted(runs_root.glob(f"{trial}-fork*"), key=lambda p: int(p.name.rsplit("-fork", 1)[1]))
    return forks[-1] if forks else runs_root / trial


def next_run_dir(run_dir: Path) -> Path:
    base, _, k = run_dir.name.partition("-fork")
    return run_dir.parent / f"{base}-fork{int(k or 0) + 1}"


def _theta_bytes(checkpoint: Path) -> bytes:
    import numpy as np

    return np.load(checkpoint / "theta.npy", allow_pickle=False).tobytes()


def _checkpoint_name(restored: Path) -> str:
    """The es_ray name (gen_<N>) of a checkpoint that Tune copied under a name of its own."""
    return f"gen_{json.loads((restored / 'state.json').read_text())['generation']:06d}"


def is_own_checkpoint(run_dir: Path, restored: Path) -> bool:
    """Whether Tune's checkpoint is a copy of one of this run's (a restart, not an exploit)."""
    mine = run_dir / "checkpoints" / _checkpoint_name(restored)
    return mine.is_dir() and _theta_bytes(mine) == _theta_bytes(restored)


def donor_checkpoint(runs_root: Path, restored: Path) -> Path:
    """The run directory's checkpoint that Tune's copy came from, so that the fork's lineage and
    metrics name the donor run; Tune's copy itself where no run here holds it (another node)."""
    for candidate in sorted(runs_root.glob(f"*/checkpoints/{_checkpoint_name(restored)}")):
        if _theta_bytes(candidate) == _theta_bytes(restored):
            return candidate
    return restored


def flatten_overrides(config: Config) -> list[tuple[str, object]]:
    """The keys a fork may set, with the trial's values (its explored hyperparameters among them)."""
    from es_ray.runs.fork import FORK_KEYS

    return [
        (k, json.loads(v))
        for k, v in (line.split("=", 1) for line in flatten(to_dict(config)))
        if k.startswith(FORK_KEYS) and k != "optimizer.name"
    ]


def results_table(grid_keys: list[str], results) -> str:
    head = ["trial"] + grid_keys + ["generations", "frames", "last eval", "best eval", "status"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in sorted(results, key=lambda r: r.path):
        over = r.config["overrides"]
        df = r.metrics_dataframe
        best = df["eval_return"].max() if df is not None and "eval_return" in df else math.nan
        m = r.metrics or {}
        status = "error" if r.error else "done"
        trial = "_".join(Path(r.path).name.split("_")[:4])  # run_trial_<id>_<n>: its run directory's name
        cells = [trial] + [str(over.get(k)) for k in grid_keys]
        cells += [
            str(int(m.get("generation", -1)) + 1),
            f"{int(m.get('frames', 0)):,}",
            f"{m.get('eval_return', math.nan):.2f}",
            f"{best:.2f}",
            status,
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def config_value(config: Config, key: str):
    section, _, name = key.partition(".")
    return to_dict(config)[section][name]


def pbt_mutations(args, first: Config, grid: dict) -> dict:
    """PBT's explore space, {key: a log-uniform range around its value}; {} without pbt."""
    from ray import tune

    if args.scheduler != "pbt":
        if args.perturb:
            raise ConfigError("--perturb", "given without --scheduler pbt", "--scheduler pbt --perturb KEY")
        return {}
    if not args.perturb:
        raise ConfigError("--perturb", "pbt has nothing to explore", "--perturb optimizer.sigma (and more)")
    if args.interval < 1 or not 0 < args.quantile <= 0.5:
        raise ConfigError("--interval/--quantile", f"{args.interval}, {args.quantile}", "an integer >= 1, (0, 0.5]")
    population = math.prod(len(v) for v in grid.values()) if grid else 1
    if population < 2 or int(population * args.quantile) < 1:
        raise ConfigError(
            "--quantile",
            f"{args.quantile} of {population} trials is no trial: nothing would be exploited",
            "more trials (--samples, --grid) or a larger --quantile",
        )
    mutations = {}
    params = to_dict(first)["optimizer"]
    for key in args.perturb:
        name = key.removeprefix("optimizer.")
        value = params.get(name) if key.startswith("optimizer.") else None
        if isinstance(value, bool) or not isinstance(value, int | float) or value <= 0:
            raise ConfigError(
                "--perturb", f"{key!r} is not a positive number of the strategy", "optimizer.sigma, optimizer.lr, …"
            )
        mutations[key] = tune.loguniform(value / 4, value * 4)
    return mutations


def write_lineage(out: Path) -> Path:
    """`<out>/lineage.json`: every run directory of the sweep with the forks that led to it."""
    runs = {}
    for info in sorted((out / "runs").glob("*/run.json")):
        data = json.loads(info.read_text())
        runs[info.parent.name] = data.get("lineage", [])
    path = out / "lineage.json"
    path.write_text(json.dumps(runs, indent=2) + "\n")
    return path


def parse_args(argv, prog: str = "es-ray tune"):
    p = ArgParser(
        prog=prog,
        description="Ray Tune sweep of full ES runs.",
        epilog=f"Registered names (es_ray/registry.py): {names_help()}.",
    )
    p.add_argument("--config", help="run config, or a sweep file with a top-level 'sweep:' section")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2", help="grid-search a key")
    p.add_argument("--samples", type=int, default=1, help="repeat the grid over this many seeds")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override for every trial")
    p.add_argument("--scheduler", choices=["fifo", "asha", "pbt"], default="fifo")
    p.add_argument(
        "--perturb",
        action="append",
        default=[],
        metavar="KEY",
        help="pbt: a numeric optimizer key that explore perturbs (×0.8 or ×1.2, or resampled)",
    )
    p.add_argument("--interval", type=int, default=4, help="pbt: generations between exploit/explore steps")
    p.add_argument("--quantile", type=float, default=0.25, help="pbt: the bottom fraction that copies the top one")
    p.add_argument("--out", default="runs/tune", help="sweep directory (rerun with the same --out to resume)")
    p.add_argument("--address", help="Ray cluster to join (default: start Ray locally)")
    p.add_argument(
        "--runtime-env",
        metavar="FILE",
        help="YAML or JSON file: Ray's runtime_env for the sweep (working_dir, py_modules, pip), as ray.runtime_env",
    )
    return p.parse_args(argv)


def fit_sweep(args, base, sets: list[str], grid: dict, mutations: dict, first: Config, out: Path):
    """The Tuner (a new sweep, or the interrupted one in `out` resumed) run to its end, on the Ray
    of this process; its ResultGrid."""
    from ray import tune
    from ray.tune.schedulers import ASHAScheduler, PopulationBasedTraining

    from es_ray.runtime import resources

    needed, _ = trial_cpus(first)
    watcher = resources.PendingWatch(needed, "each trial")
    try:
        trainable = tune.with_resources(run_trial, trial_resources(first))
        experiment = out / "tune" / EXPERIMENT
        if tune.Tuner.can_restore(str(experiment)):
            print(f"resuming the sweep in {experiment}")
            return tune.Tuner.restore(
                str(experiment), trainable=trainable, resume_unfinished=True, resume_errored=True
            ).fit()
        scheduler = None
        if args.scheduler == "pbt":
            scheduler = PopulationBasedTraining(
                time_attr="training_iteration",
                perturbation_interval=args.interval,
                quantile_fraction=args.quantile,
                hyperparam_mutations={"overrides": mutations},
                synch=True,  # all trials reach each step together: a small population is compared whole
            )
        if args.scheduler == "asha":
            scheduler = ASHAScheduler(
                time_attr="training_iteration",
                max_t=first.stop.generations or 10**6,
                grace_period=max(1, (first.stop.generations or 20) // 10),
            )
        overrides = {k: tune.grid_search(v) for k, v in grid.items()}
        for key in mutations:  # a perturbed key not in the grid starts at the base config's value
            overrides.setdefault(key, config_value(first, key))
        param_space = {"base": resolved_base(base, sets), "runs_root": str(out / "runs"), "overrides": overrides}
        return tune.Tuner(
            trainable,
            param_space=param_space,
            tune_config=tune.TuneConfig(metric="eval_return", mode="max", scheduler=scheduler),
            run_config=tune.RunConfig(
                name=EXPERIMENT,
                storage_path=str(out / "tune"),
                verbose=0,
                # PBT's exploit may read a checkpoint a little older than the newest
                checkpoint_config=tune.CheckpointConfig(num_to_keep=4 if mutations else 2),
            ),
        ).fit()
    finally:
        watcher.stop()


def main(argv=None, prog: str = "es-ray tune") -> int:
    args = parse_args(argv, prog)
    try:
        base, sets, grid, samples = read_sweep(args)
        if args.runtime_env:  # as ray.runtime_env in the base config (applied first: the plug-ins' paths)
            sets = [f"ray.runtime_env={json.dumps(read_runtime_env(args.runtime_env))}", *sets]
        notes: list[str] = []
        if samples > 1:
            if "seed" in grid:
                raise ConfigError("--samples", "given together with a seed grid", "one of --samples or --grid seed=…")
            seed0 = trial_config(base, sets, {}, notes).seed
            grid["seed"] = list(range(seed0, seed0 + samples))
        configs = [
            trial_config(base, sets, {k: v[0] if k != key else value for k, v in grid.items()}, notes)
            for key, values in grid.items()
            for value in values
        ]  # every grid value must be valid
        first = configs[0]
        check_playable(first)
        for line in dict.fromkeys(notes):  # once each, in order
            print(f"note: {line}")
        if first.eval.episodes < 1:
            raise ConfigError("eval.episodes", "is 0 but Tune ranks trials by eval_return", "an integer >= 1")
        mutations = pbt_mutations(args, first, grid)
        if mutations:  # PBT exploits through checkpoints: one at every exploit/explore step
            sets = [*sets, f"checkpoint.every={args.interval}"]
        from es_ray.runs.storage import is_uri

        if is_uri(args.out):
            raise ConfigError(
                "--out",
                f"{args.out!r}: a sweep directory on object storage is not supported",
                "a local directory (a run of its own takes --out s3://…: es-ray train)",
            )
    except ConfigError as exc:
        return fail(exc)

    from es_ray.runtime import resources

    out = Path(args.out).resolve()
    try:
        if resources.starts_ray_here(args.address):  # refused before Ray starts
            cpus = resources.local_cpus()
            first, sets = with_worker_count(first, sets, cpus)
            needed, what = trial_cpus(first)
            resources.check_cpus(needed, what, joined=False, fixes=resources.run_fixes(first, cpus), have=cpus)
        with resources.ray_session(args.address, first.ray.runtime_env) as ray_connection:
            first, sets = with_worker_count(first, sets)  # as Training counts them, once for every trial
            needed, what = trial_cpus(first)
            resources.check_cpus(needed, what, joined=ray_connection.joined, fixes=resources.run_fixes(first))
            results = fit_sweep(args, base, sets, grid, mutations, first, out)
    except ConfigError as exc:  # too big for this Ray; a cluster that refuses this job (its token), …
        return fail(exc)
    keys = sorted({k for r in results for k in r.config["overrides"]})
    table = results_table(keys, results)
    print(table)
    (out / "results.md").write_text(table + "\n")
    lineage = write_lineage(out)
    print(f"wrote {out / 'results.md'} and {lineage}")
    try:
        best = results.get_best_result(metric="eval_return", mode="max", scope="all")
    except RuntimeError:
        print("error: no trial reported eval_return", file=sys.stderr)
        return 1
    df = best.metrics_dataframe
    best_return = df["eval_return"].max() if df is not None and "eval_return" in df else math.nan
    print(
        f"best trial: {Path(best.path).name} with {best.config['overrides']} "
        f"(eval_return {best_return:.2f}); run directories under {out / 'runs'}"
    )
    return 0 if not results.errors else 1


if __name__ == "__main__":
    sys.exit(main())
