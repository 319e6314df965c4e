"""es_ray from Python: train, evaluate, and use a trained policy, as the commands do.

    import es_ray

    run = es_ray.train("configs/cartpole.yaml", overrides=["stop.generations=20"])
    run.theta, run.metrics[-1]["eval_return"], run.stop
    result = es_ray.evaluate(run, episodes=30)          # the paper's protocol, on Ray workers
    policy = es_ray.load_policy(run)                    # act(observation) outside es_ray

Each `python -m es_ray.run` and `python -m es_ray.evaluate` is a thin layer over `train` and
`evaluate`. Bad input raises `es_ray.ConfigError` (the commands print it as their `error:`
line) before Ray starts.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from es_ray.config import Config, ConfigError, build_config, load_config, to_dict
from es_ray.play.kinds import kind_of
from es_ray.registry import plugin_search_path, runtime_env_paths
from es_ray.runs.policy_source import PolicySource, load_source
from es_ray.runs.rundir import RunDir, new_run_dir
from es_ray.runs.storage import RemoteDir, is_uri

if TYPE_CHECKING:  # es_ray.runtime imports Ray, which `import es_ray.api` does not
    from es_ray.runtime.kept import KeptActors

__all__ = ["Run", "TrainedPolicy", "train", "evaluate", "load_policy", "DEFAULT_CONFIG"]

DEFAULT_CONFIG = Path("configs/default.yaml")
# what a resume may change
RESUME_KEYS = ("stop.", "workers.", "checkpoint.", "eval.num_cpus", "run.", "ray.", "tracking.")


@dataclass(frozen=True)
class Run:
    """A run directory and what it holds. `stop` is why the run stopped when this process ran
    it (a budget's name: generations, frames, time_s, eval_return; or callback), else None."""

    path: Path
    config: Config
    stop: str | None = None
    uri: str | None = None  # where the run directory lives when it is on object storage (`path`: its local copy)

    @classmethod
    def open(cls, path: str | Path) -> Run:
        """The run in a local directory, or at a URI (pulled into its local copy first)."""
        from es_ray.runs.storage import local_copy

        uri = str(path) if is_uri(str(path)) else None
        p = local_copy(path, "run")
        if not (p / "config.yaml").is_file():
            raise ConfigError("run", f"{str(p)!r} holds no config.yaml", "the directory of an es_ray run")
        return cls(p, load_config(p / "config.yaml", saved=True), uri=uri)

    @property
    def theta(self) -> np.ndarray:
        """The final θ (theta.npy), or that of the newest valid checkpoint."""
        return self._source().theta

    @property
    def policy_state(self) -> dict[str, np.ndarray]:
        """What the policy needs besides θ (es_ray.policies.state), for the same θ."""
        return self._source().policy_state

    @property
    def metrics(self) -> list[dict]:
        """One row per committed generation, as metrics.jsonl holds them."""
        return RunDir(self.path).read_metrics()

    def _source(self) -> PolicySource:
        return load_source(self.path, warn=lambda line: None)


def _as_overrides(overrides: Iterable[str] | Mapping[str, object]) -> list[str]:
    """`KEY=VALUE` strings as --set takes them; a mapping {key: value} becomes the same (each
    value written as JSON, which YAML reads back as it was)."""
    if isinstance(overrides, Mapping):
        return [f"{key}={json.dumps(value)}" for key, value in overrides.items()]
    if isinstance(overrides, str):
        raise ConfigError("overrides", f"a single string {overrides!r}", "a list of KEY=VALUE strings, or a mapping")
    return list(overrides)


def resolve_config(
    config: str | Path | Mapping | Config | None, overrides: list[str], echo: Callable[[str], None] = print
) -> Config:
    """A path (None: configs/default.yaml if there, else the built-in defaults), a mapping in
    the YAML's shape, or a Config; then the overrides. Its `note:` lines go to `echo`."""
    notes: list[str] = []
    if isinstance(config, Config):
        config = to_dict(config)
    if isinstance(config, Mapping):
        result = build_config(copy.deepcopy(dict(config)), overrides, notes=notes)
    else:
        if config is None and DEFAULT_CONFIG.is_file():
            config = DEFAULT_CONFIG
        result = load_config(config, overrides, notes=notes)
    for line in notes:
        echo(f"note: {line}")
    return result


def resume_config(run: Path, overrides: list[str]) -> Config:
    if not (run / "config.yaml").is_file():
        raise ConfigError("--resume", f"{str(run)!r} holds no config.yaml", "the directory of an es_ray run")
    for text in overrides:
        key = text.split("=", 1)[0].strip()
        if not key.startswith(RESUME_KEYS):
            raise ConfigError(
                key,
                "cannot change when resuming (θ would no longer match an uninterrupted run)",
                "stop.*, workers.*, checkpoint.*, eval.num_cpus, run.*, ray.*, tracking.*",
            )
    return load_config(run / "config.yaml", overrides, saved=True)


def check_resumable(run: Path) -> bool:
    """Before any actor starts: whether the run has a valid checkpoint to resume from (True), or
    none was written yet (False: a run stopped while it started begins again from generation 0,
    on the same θ). Checkpoints that are all damaged are one ConfigError naming each and why."""
    from es_ray.runs import checkpoint as ckpt

    skipped: list[str] = []
    if ckpt.latest_valid(run, warn=skipped.append) is not None:
        return True  # the driver skips the damaged ones again, and says so
    if not skipped:
        return False
    why = "; ".join(line.removeprefix("warning: skipping corrupt checkpoint: ") for line in skipped)
    raise ConfigError(
        "--resume",
        f"{str(run)!r} has no valid checkpoint" + (f" ({why})" if why else " (none was written)"),
        "a run with a valid checkpoint; or start again from its config: --config RUN/config.yaml --out NEW",
    )


def check_out_dir(out: Path | None) -> None:
    """A new or empty directory; one that holds only config.yaml (a run refused before it
    started, that wrote its config first) counts as empty, its config replaced."""
    if out is not None and out.exists() and (not out.is_dir() or {p.name for p in out.iterdir()} - {"config.yaml"}):
        raise ConfigError(
            "--out",
            f"{str(out)!r} exists and is not an empty directory",
            "a new or empty directory (nothing there is overwritten)",
        )


@dataclass(frozen=True)
class Prepared:
    """What `prepare_run` found: the config, the local run directory the run writes (for a
    URI, its staging copy), and the URI's directory it is mirrored to, with the checkpoints
    pulled from there (es_ray.runs.storage)."""

    config: Config
    run_dir: Path
    storage: RemoteDir | None = None
    pulled: Mapping[str, str] | None = None
    from_checkpoint: bool = False  # the run goes on from a checkpoint of its directory (a resume or a fork)

    def where(self) -> dict:
        """run_training's keywords for where the run directory lives."""
        return {"storage": self.storage, "pulled": self.pulled}


def _new_remote_run(out: str) -> RemoteDir:
    """A URI to start a run at: checked, and empty."""
    from es_ray.runs.storage import open_remote

    remote = open_remote(out, "--out")
    if remote.files():
        raise ConfigError("--out", f"{out!r} is not empty", "a new or empty prefix (nothing there is overwritten)")
    return remote


def prepare_run(
    config=None,
    *,
    overrides: Iterable[str] | Mapping[str, object] = (),
    out: str | Path | None = None,
    resume: str | Path | None = None,
    fork: str | Path | None = None,
    runtime_env: Mapping | None = None,
    echo: Callable[[str], None] = print,
) -> Prepared:
    """The config and run directory of a run `train` would start, checked (plug-ins imported,
    the environment made once, a URI's store answering) without starting Ray; a fork's
    directory is written; a resumed URI's run is pulled into its local copy."""
    from es_ray.runs.rundir import RunDir
    from es_ray.runs.storage import fresh_staging, open_remote, pull, reconcile_staging

    sets = _as_overrides(overrides)
    if runtime_env is not None:
        sets.append(f"ray.runtime_env={json.dumps(dict(runtime_env))}")
    storage, pulled, from_checkpoint = None, None, False
    if resume is not None:
        if config is not None or out is not None or fork is not None:
            raise ConfigError("resume", "takes the config and directory of the run", "no config, out or fork with it")
        if is_uri(str(resume)):
            storage = open_remote(str(resume), "--resume", must_exist=True)
            reconcile_staging(storage, echo)  # what a killed run left in its local copy reaches the URI first
            run_dir = fresh_staging(storage.uri, "--resume")
            pulled = pull(storage, run_dir, echo)
        else:
            run_dir = Path(resume)
        chosen = resume_config(run_dir, sets)
        from_checkpoint = check_resumable(run_dir)
        if chosen.stop.time_s is not None:
            echo(
                f"note: stop.time_s = {chosen.stop.time_s:g} counts wall time across resumes: where the run stops "
                "depends on how fast this machine is now, and so may θ; generations or frames stop it at the same θ"
            )
        if not from_checkpoint:  # stopped while it started: it begins again, its rows so far go
            echo("note: the run has no checkpoint yet (it was stopped while it started); it starts from generation 0")
            RunDir(run_dir).truncate_metrics(0)
    elif fork is not None:
        from es_ray.runs.fork import fork as fork_run
        from es_ray.runs.fork import forked_config, source_checkpoint

        if config is not None or out is None:
            raise ConfigError(
                "fork", "takes the config of the checkpoint it starts from, and a new out", "fork=..., out=NEW"
            )
        if is_uri(str(out)):
            storage = _new_remote_run(str(out))
            run_dir = fresh_staging(storage.uri, "--out")  # the fork is written there now
        else:
            run_dir = Path(out)
            check_out_dir(run_dir)
        source = source_checkpoint(_fork_source(fork, echo))
        forked_config(_checkpoint_config(source), sets)  # refuse a bad override before anything is written
        chosen = fork_run(source, sets, run_dir)
    else:
        chosen = resolve_config(config, sets, echo)
        if out is not None and is_uri(str(out)):
            storage, run_dir = _new_remote_run(str(out)), None  # its local copy: once all is checked
        else:
            run_dir = Path(out) if out is not None else None
            check_out_dir(run_dir)
    from es_ray.play.players import check_playable  # gymnasium's registry: only once the config is read

    with plugin_search_path(runtime_env_paths(chosen.ray.runtime_env)):
        check_playable(chosen)
    if run_dir is None:
        run_dir = fresh_staging(storage.uri, "--out") if storage is not None else new_run_dir(chosen.name)
    return Prepared(chosen, run_dir, storage, pulled, from_checkpoint=fork is not None or from_checkpoint)


def _fork_source(fork: str | Path, echo) -> Path:
    """The run or checkpoint directory to fork from (a URI's run pulled into its local copy)."""
    from es_ray.runs.storage import local_source

    return local_source(fork, "--fork", echo)


def prepare(
    config=None,
    *,
    overrides: Iterable[str] | Mapping[str, object] = (),
    out: str | Path | None = None,
    resume: str | Path | None = None,
    fork: str | Path | None = None,
    runtime_env: Mapping | None = None,
    echo: Callable[[str], None] = print,
) -> tuple[Config, Path]:
    """`prepare_run`'s config and local run directory (for a URI: its staging copy)."""
    p = prepare_run(config, overrides=overrides, out=out, resume=resume, fork=fork, runtime_env=runtime_env, echo=echo)
    return p.config, p.run_dir


def _checkpoint_config(path: Path) -> Config:
    from es_ray.runs import checkpoint as ckpt

    try:
        return ckpt.load(path).config
    except ckpt.CheckpointError as exc:
        raise ConfigError("--fork", str(exc), "a valid es_ray checkpoint") from None


def train(
    config: str | Path | Mapping | Config | None = None,
    *,
    overrides: Iterable[str] | Mapping[str, object] = (),
    out: str | Path | None = None,
    address: str | None = None,
    resume: str | Path | None = None,
    fork: str | Path | None = None,
    callbacks: Iterable[Callable[[dict], object]] = (),
    runtime_env: Mapping | None = None,
    echo: Callable[[str], None] = print,
    handle_signals: bool = False,
    actors: KeptActors | None = None,
) -> Run:
    """Train until the config's stop condition; return the `Run`.

    `config`: a YAML path, a mapping shaped like the YAML, or a `Config`; `overrides`: what
    `--set` takes (`["optimizer.sigma=0.05"]`, or `{"optimizer.sigma": 0.05}`); `out`: the run
    directory (default runs/<name>-<time>), or a URI (s3://bucket/prefix: a local copy is
    written and uploaded there as the run goes, es_ray.runs.storage); `address`: a Ray cluster
    to join (default: Ray on this machine, or the one this process already initialised);
    `resume`: a run directory or URI to continue (then no config: its own); `fork`: a run or
    checkpoint (or its URI) to start a new run `out` from;
    `runtime_env`: Ray's, for the job (as ray.runtime_env in the config).

    Each callback is called in this process with each committed generation's metrics row, before
    the next generation starts. Returning True, or a string (the reason), stops the run after that
    generation, checkpointed, with `stop == "callback"`. A callback that raises stops the run as
    Ctrl-C does (a checkpoint of the last finished generation) and raises `CallbackError`, one line
    naming the callback, its error and the `--resume` command. Ctrl-C checkpoints too.
    `echo` gets every line the command would print.

    `actors`: an `es_ray.KeptActors` (a context manager) for many runs from one process: a run
    that ends as planned leaves its driver and workers alive in it, and the next run given it
    starts on them instead of starting new processes (on a Ray this process started or joined
    before; es_ray.runtime.kept)."""
    from es_ray.runtime.launch import run_training

    prepared = prepare_run(
        config, overrides=overrides, out=out, resume=resume, fork=fork, runtime_env=runtime_env, echo=echo
    )
    last = run_training(
        prepared.config,
        prepared.run_dir,
        address,
        echo=echo,
        resume=prepared.from_checkpoint,
        handle_signals=handle_signals,
        callbacks=tuple(callbacks),
        actors=actors,
        storage=prepared.storage,
        pulled=prepared.pulled,
    )
    uri = prepared.storage.uri if prepared.storage is not None else None
    return Run(prepared.run_dir, prepared.config, last.get("stop"), uri)


def _source_of(run_or_checkpoint, echo: Callable[[str], None] = print) -> PolicySource:
    from es_ray.runs.storage import local_source

    if isinstance(run_or_checkpoint, Run):
        path = run_or_checkpoint.path
    else:
        path = local_source(run_or_checkpoint, "run", echo)  # a URI's run: pulled into its local copy
    return load_source(path, warn=echo)  # warns of a damaged checkpoint it passes over


def evaluate(
    run_or_checkpoint: Run | str | Path,
    episodes: int = 30,
    *,
    seed: int = 0,
    max_steps: int | None = None,
    workers: int | None = None,
    address: str | None = None,
    random: bool = False,
    echo: Callable[[str], None] = print,
) -> dict:
    """The paper's evaluation protocol for the θ of a run (its theta.npy, else its newest valid
    checkpoint) or of one checkpoint: `episodes` episodes from seeded no-op starts with the full
    step cap (25,000 on Atari; `max_steps` to change it), on Ray workers. `random` plays uniform
    random actions instead (the paper's baseline; no Ray). Returns what `python -m es_ray.evaluate`
    writes as JSON: source, env, returns, lengths, mean, std, …"""
    from es_ray.play.baselines import eval_config, evaluate_random

    for name, value in (("episodes", episodes), ("max_steps", max_steps), ("workers", workers)):
        if value is not None and (not isinstance(value, int) or value < 1):
            raise ConfigError(name, f"{value!r}", "an integer >= 1")
    source = _source_of(run_or_checkpoint, echo)
    config = eval_config(source.config, max_steps)
    if random:
        scores, label = evaluate_random(config, episodes, seed), "random actions"
    else:
        scores, label = _evaluate_on_ray(config, source, episodes, seed, workers, address), source.label
    returns = [s.ret for s in scores]
    return {
        "source": label,
        "env": kind_of(config).plays(config),
        "episodes": episodes,
        "seed": seed,
        "max_episode_steps": config.env.max_episode_steps,
        "noop_max": config.env.noop_max,
        "returns": returns,
        "lengths": [s.steps for s in scores],
        "mean": float(np.mean(returns)),
        "std": float(np.std(returns)),
        "videos": [],
    }


def _evaluate_on_ray(config: Config, source: PolicySource, episodes: int, seed: int, workers, address) -> list:
    import ray

    from es_ray.runtime import resources
    from es_ray.runtime.evaluation import check_evaluation_workers, evaluate_parallel, evaluation_members

    if resources.starts_ray_here(address):  # refused before Ray starts
        cpus = resources.local_cpus()
        check_evaluation_workers(evaluation_members(episodes, workers, cpus), False, cpus, have=cpus)
    with resources.ray_session(address, config.ray.runtime_env if not ray.is_initialized() else None) as connection:
        return evaluate_parallel(
            config, source.theta, source.policy_state, episodes, seed, workers, joined=connection.joined
        )


class TrainedPolicy:
    """A trained policy to use outside es_ray: `act(observation)` gives the action the run's
    policy takes (greedy; Box actions clipped or squashed as in training), for observations as
    `make_env()` returns them (for Atari: es_ray's pipeline of stacked 84×84 frames)."""

    def __init__(self, source: PolicySource):
        from es_ray.envs.make import make_env
        from es_ray.play.rollout import build_policy

        self.config, self.theta, self.source = source.config, source.theta, source.label
        kind = kind_of(self.config)
        if not kind.has_policy:
            raise ConfigError(
                "load_policy",
                f"{self.source} is a run of {kind.plays(self.config)} ({kind.claimed_by})",
                "a run with a policy (its θ is Run.theta)",
            )
        probe = make_env(self.config.env)
        try:
            self.network = build_policy(self.config, probe)
        finally:
            probe.close()
        if source.policy_state:
            self.network.set_state(source.policy_state)
        self.network.set_flat(self.theta)
        self.network.refresh()

    def act(self, observation):
        return self.network.act(observation)

    def make_env(self, render_mode: str | None = None):
        """The environment as the run played it (its wrappers and step cap)."""
        from es_ray.envs.make import make_env

        return make_env(self.config.env, render_mode=render_mode)


def load_policy(run_or_checkpoint: Run | str | Path, echo: Callable[[str], None] = print) -> TrainedPolicy:
    """The policy of a run (its final θ, else its newest valid checkpoint) or of one checkpoint."""
    return TrainedPolicy(_source_of(run_or_checkpoint, echo))
