"""es_ray.KeptActors: runs that start on the driver and workers the last run left are the runs
that new actors give, bit for bit, whatever the last run was (another strategy, worker count,
policy, an objective instead of an environment, a worker killed meanwhile), and the processes
are indeed the same; a run that does not end as planned ends its actors; leaving the block
ends what is kept."""

from __future__ import annotations

import os
import signal
import time

import psutil
import pytest
import ray

import es_ray
from es_ray.runtime.kept import KeptActors
from es_ray.runtime.launch import CallbackError
from tests.helpers import assert_same_theta, quiet, small_cartpole_overrides

ROOT = es_ray.__file__.rsplit("/", 2)[0]
CARTPOLE = f"{ROOT}/configs/cartpole.yaml"


# One sequence of runs, each unlike the one before it on the same processes.
RUNS = {
    # Canonical ES, 2 workers and an evaluation worker sharing their CPUs
    "canonical": (CARTPOLE, small_cartpole_overrides(3)),
    # OpenAI ES with observation normalisation (a policy state), 3 workers and an evaluation
    # worker of its own: all 4 CPUs of the test run's Ray, 2 of them kept from the last run
    "openai": (
        CARTPOLE,
        {
            **small_cartpole_overrides(3),
            "optimizer.name": "openai",
            "policy.obs_norm": True,
            "policy.hidden": [6, 5],
            "workers.num": 3,
            "eval.num_cpus": 1,
            "seed": 7,
        },
    ),
    # a black-box objective (no environment) on 1 worker: the others end
    "objective": (
        None,
        {
            "objective.function": "rastrigin",
            "objective.dim": 12,
            "objective.theta0": 1.5,
            "optimizer.lam": 16,
            "optimizer.mu": 4,
            "noise.size": 100_000,
            "workers.num": 1,
            "eval.episodes": 1,
            "eval.num_cpus": 0,
            "stop.eval_return": None,
            "stop.generations": 3,
        },
    ),
    # the first run again, on 2 workers of which one was SIGKILLed while kept
    "canonical again": (CARTPOLE, small_cartpole_overrides(3)),
}


def train(name: str, out, actors=None, **extra):
    config, overrides = RUNS[name]
    return es_ray.train(config, overrides=overrides, out=out, echo=quiet, actors=actors, **extra)


def ended(pid: int, timeout: float = 20) -> bool:
    try:
        psutil.Process(pid).wait(timeout=timeout)
    except psutil.NoSuchProcess:
        pass
    return not psutil.pid_exists(pid)


def gone(driver, timeout: float = 30) -> bool:
    """The driver actor answers no more (ray.kill returns before the actor has gone)."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        try:
            ray.get(driver.kept_cpus.remote(), timeout=timeout)
        except ray.exceptions.RayActorError:
            return True
        time.sleep(0.2)
    return False


def restarted(driver, timeout: float = 60) -> list[int]:
    """The pids of the driver's kept training workers once they all answer (one is restarting)."""
    deadline = time.time() + timeout
    while True:
        try:
            return ray.get(driver.worker_pids.remote())
        except ray.exceptions.RayActorError:  # ActorUnavailableError while it restarts
            if time.time() > deadline:
                raise
            time.sleep(0.2)


def same_run(a, b) -> None:
    """The same θ, metrics and policy state (the observation moments, where there are some)."""
    assert_same_theta(a, b)
    state_a, state_b = a.policy_state, b.policy_state
    assert sorted(state_a) == sorted(state_b)
    assert all(state_a[k].tobytes() == state_b[k].tobytes() for k in state_a)
    keys = ("generation", "train_mean", "train_max", "eval_return", "frames", "episodes")
    assert [{k: r.get(k) for k in keys} for r in a.metrics] == [{k: r.get(k) for k in keys} for r in b.metrics]


@pytest.mark.slow
def test_runs_on_kept_actors_are_the_runs_new_actors_give(ray_local, tmp_path):
    fresh = {name: train(name, tmp_path / f"fresh {name}") for name in RUNS if name != "canonical again"}
    lines = []
    with KeptActors() as actors:
        kept = {"canonical": train("canonical", tmp_path / "kept canonical", actors)}
        driver = actors.driver
        first_pids = ray.get(driver.worker_pids.remote())
        assert driver is not None and actors.held_cpus == (1.0, 1.0, 0.0)  # 2 workers, an evaluation worker

        kept["openai"] = train("openai", tmp_path / "kept openai", actors)  # needs 4 CPUs: 3 kept count as free
        assert actors.driver is driver  # the same actor
        openai_pids = ray.get(driver.worker_pids.remote())
        assert set(first_pids) < set(openai_pids)  # both kept workers, and one new
        assert actors.held_cpus == (1.0, 1.0, 1.0, 1.0)

        kept["objective"] = train("objective", tmp_path / "kept objective", actors)
        assert actors.driver is driver and actors.held_cpus == (1.0, 0.0)
        (objective_pid,) = ray.get(driver.worker_pids.remote())
        assert objective_pid in openai_pids
        assert all(ended(pid) for pid in set(openai_pids) - {objective_pid})  # those it did not need ended

        # Ray restarts a SIGKILLed kept worker with the arguments of the run it was made for
        # (another config): once it answers again, the next run resets it to its own.
        os.kill(objective_pid, signal.SIGKILL)
        assert ended(objective_pid)
        (restarted_pid,) = restarted(driver)
        kept["canonical again"] = train("canonical again", tmp_path / "kept again", actors, callbacks=[lines.append])
        assert actors.driver is driver
        assert restarted_pid in ray.get(driver.worker_pids.remote())

        # A run that does not end as planned ends its actors: the next starts new ones.
        def broken(row):
            raise RuntimeError("on purpose")

        with pytest.raises(CallbackError):
            train("canonical", tmp_path / "broken", actors, callbacks=[broken])
        assert actors.driver is None and gone(driver)
        train("objective", tmp_path / "after broken", actors)
        last_driver = actors.driver
        assert last_driver is not None and last_driver is not driver
        last_pids = ray.get(last_driver.worker_pids.remote())

    for name in ("canonical", "openai", "objective"):
        same_run(kept[name], fresh[name])
    same_run(kept["canonical again"], fresh["canonical"])
    assert sorted(kept["openai"].policy_state) == ["obs_count", "obs_m2", "obs_mean"]  # compared above
    assert [row["generation"] for row in lines] == [0, 1]  # callbacks see every row before the last
    # leaving the block ended what it kept
    assert gone(last_driver)
    assert all(ended(pid) for pid in last_pids)
