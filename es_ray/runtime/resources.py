"""CPUs a job asks Ray for, against what Ray has: a clear error instead of a silent hang.

Ray queues an actor that asks for more CPUs than the cluster has, forever and without a word.
On a Ray that es_ray started itself nothing will ever add CPUs, so asking for more is an
input error (exit status 2). On a cluster joined with --address an autoscaler may add nodes,
so the job goes on and says every `REPORT_S` seconds what it is still waiting for.
"""

from __future__ import annotations

import copy
import os
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import ray

from es_ray.config import Config, ConfigError
from es_ray.runtime.signals import deferred_signals

REPORT_S = 30.0  # how often a job waiting for CPUs says so


def available_cpus() -> float:
    return float(ray.cluster_resources().get("CPU", 0.0))


def starts_ray_here(address: str | None) -> bool:
    """`connect_ray(address)` will start a new Ray on this machine (no address, no RAY_ADDRESS,
    no Ray initialised in this process): one whose CPUs are `local_cpus()`, and that nothing
    will add to, so that a job too big for it can be refused before it starts."""
    return not ray.is_initialized() and address is None and not os.environ.get("RAY_ADDRESS")


def local_cpus() -> int:
    """The CPUs of a Ray that es_ray starts here: Ray's own count (which heeds cgroup and
    container limits), given to ray.init, so that what a job was checked against is what it gets."""
    try:
        from ray._private.utils import get_num_cpus  # what ray.init counts when not told

        return int(get_num_cpus(override_docker_cpu_warning=True))  # Ray's own start warns, once
    except (ImportError, TypeError):  # a Ray that moved or changed it: the CPUs this process may use
        return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def eval_cpus(config: Config) -> float:
    return config.eval.num_cpus if config.eval.episodes else 0.0


def num_workers(config: Config, cpus: float | None = None) -> int:
    """The run's training workers, the one place they are counted: `workers.num`, or one per CPU
    of the cluster (or of `cpus`, a Ray about to start here) minus the evaluation worker's, as
    the paper's one CPU."""
    if config.workers.num:
        return config.workers.num
    cpus = ray.cluster_resources().get("CPU", 1) if cpus is None else cpus
    return max(1, int(cpus - eval_cpus(config)))


def training_cpus(config: Config, num_workers: int) -> tuple[float, str]:
    """CPUs of a training run (one per training worker plus the evaluation worker's) and what they are."""
    ev = eval_cpus(config)
    what = f"{num_workers} training worker{'s' if num_workers != 1 else ''} + {ev:g} for the evaluation worker"
    return num_workers + ev, what


def check_cpus(
    needed: float,
    what: str,
    joined: bool,
    fixes: str,
    echo=print,
    key: str = "workers.num",
    kept_cpus: float = 0.0,
    have: float | None = None,
) -> None:
    """Raise a ConfigError (on `key`) naming both numbers and `fixes` when `needed` exceeds what a
    Ray that es_ray started has (`have`, by default the running Ray's CPUs; plus `kept_cpus`,
    held by workers the job takes over); on a joined cluster only say that the job will wait."""
    have = (available_cpus() if have is None else have) + kept_cpus
    if needed <= have:
        return
    if not joined:
        raise ConfigError(key, f"the job needs {needed:g} CPUs ({what}) but Ray has {have:g} on this machine", fixes)
    echo(
        f"note: the job needs {needed:g} CPUs ({what}); the cluster has {have:g} now, so it waits for "
        f"more (an autoscaler may add nodes; a line every {REPORT_S:g} s says what is pending)"
    )


def run_fixes(config: Config, have: float | None = None) -> str:
    have = available_cpus() if have is None else have
    most = max(int(have - eval_cpus(config)), 0)
    fixes = f"workers.num <= {most}" if most >= 1 else "a machine with more CPUs"
    if eval_cpus(config) > 0:
        fixes += ", or eval.num_cpus: 0 to let the evaluation worker share the training CPUs"
    return fixes


def pending_line(pending: int, total: int, needed: float) -> str:
    return (
        f"waiting for {pending} of {total} workers to start: the job asks for {needed:g} CPUs, "
        f"the cluster has {available_cpus():g}"
    )


class PendingWatch:
    """For Ray Tune, whose trials wait inside `Tuner.fit`: a daemon thread that says every
    REPORT_S seconds, while the cluster has fewer CPUs than `needed`, that `who` waits for them."""

    def __init__(self, needed: float, who: str, echo=print):
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._watch, args=(needed, who, echo), daemon=True)
        self.thread.start()

    def _watch(self, needed: float, who: str, echo) -> None:
        while not self.done.wait(REPORT_S):
            have = available_cpus()
            if have < needed:
                echo(f"waiting: {who} asks for {needed:g} CPUs, the cluster has {have:g}")

    def stop(self) -> None:
        self.done.set()


@dataclass(frozen=True)
class Connection:
    connected: bool  # this call connected (or started) Ray: the caller shuts it down afterwards
    joined: bool  # a Ray that this call did not start on this machine: an autoscaler may add CPUs


@contextmanager
def ray_session(address: str | None, runtime_env: dict | None = None) -> Iterator[Connection]:
    """The one way `run`, `evaluate`, `tune` and the Python API reach Ray: connect (`connect_ray`:
    join `address`, or start a new Ray here), hand over the Connection, and shut down on the way
    out the Ray that this call started or joined (never one the caller had initialised)."""
    connection = None
    try:
        with deferred_signals():  # a Ctrl-C while Ray starts is raised once it has, and Ray shut down below
            connection = connect_ray(address, runtime_env)
        yield connection
    finally:
        if connection is not None and connection.connected:
            # Cut in the middle (its raylet stopped, this process still connected), Ray's core
            # worker finds the raylet gone and ends the process with status 1, after the line
            # that says how to resume: a signal meanwhile is raised once Ray is down.
            with deferred_signals():
                ray.shutdown()


def connect_ray(address: str | None, runtime_env: dict | None = None) -> Connection:
    """Join the cluster at `address` (or at RAY_ADDRESS, when set), or start a new Ray on this
    machine (no dashboard) when neither is given; `runtime_env` (the config's
    ray.runtime_env) is the job's, so that every process of the run gets it. A Ray already
    initialised in this process is used as it is: it cannot take a runtime_env any more."""
    import logging

    runtime_env = copy.deepcopy(runtime_env) or None  # ray.init rewrites it in place (local paths → gcs:// URIs)
    if ray.is_initialized():
        if runtime_env:
            raise ConfigError(
                "ray.runtime_env",
                "Ray is already initialised in this process, and a job's runtime_env goes to ray.init",
                "ray.init(runtime_env=...) in your own code, or ray.shutdown() before es_ray starts Ray",
            )
        return Connection(connected=False, joined=True)
    if starts_ray_here(address):  # no address, no RAY_ADDRESS (`ray job submit` sets it)
        # "local": a new Ray on this machine. Without it ray.init() would join whatever Ray
        # /tmp/ray/ray_current_cluster names (the latest `ray start` here, maybe another user's).
        ray.init(
            address="local",
            num_cpus=local_cpus(),
            include_dashboard=False,
            logging_level=logging.WARNING,
            runtime_env=runtime_env,
        )
        return Connection(connected=True, joined=False)
    try:
        ray.init(address=address, logging_level=logging.WARNING, runtime_env=runtime_env)
    except ray.exceptions.AuthenticationError as exc:  # a cluster with token authentication
        where = address or os.environ.get("RAY_ADDRESS")
        why = str(exc).split(". To connect", 1)[0].removeprefix("RPC error: ")
        raise ConfigError(
            "--address",
            f"the cluster at {where} refused this job: {why}",
            "the cluster's token in ~/.ray/auth_token or RAY_AUTH_TOKEN (run `ray get-auth-token` on its head; "
            "cluster/README.md)",
        ) from None
    return Connection(connected=True, joined=True)
