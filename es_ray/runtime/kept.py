"""Keeping a run's actors for the next run of the same process: `es_ray.KeptActors`.

Every run starts a `Driver` actor and its workers, each a process of its own (a worker imports
its libraries, torch for a torch network, and builds its environment): 1–2 s of CPU each, for
runs whose generations may take less than a second (a notebook's sweep over σ, a test suite).
Inside

    with es_ray.KeptActors() as actors:
        for sigma in (0.01, 0.02, 0.05):
            es_ray.train(config, overrides={"optimizer.sigma": sigma}, actors=actors)

a run that ends as planned (its stop condition, or a callback asking to stop) leaves its
driver actor alive, holding the workers, and
the next run in the block starts on them: the driver builds a new `Training` from the new
config, and each worker it keeps drops its environment, network and noise table and builds
them afresh from the new config, as a new worker would (`Worker.reset`). The run is the one a
fresh start gives, bit for bit (tests/test_kept_actors.py). Workers are kept by the CPUs they
reserve (a training worker's 1, the evaluation worker's eval.num_cpus): a run that needs more
starts the difference, one that needs fewer ends the rest. A run that ends any other way
(interrupted, a callback, an error, its driver lost) ends its actors as it always does, and the
next run starts new ones. Leaving the block ends what is kept.

Only a Ray that the caller started or joined (before the run) can keep actors between runs: a
run that starts Ray itself also shuts it down. Kept workers hold their CPUs between runs, so a
run that is not in the block, on the same Ray, waits for them: leave the block first.
"""

from __future__ import annotations

import time

import ray

FREE_WAIT_S = 10.0  # how long `end` waits for Ray to count the kept workers' CPUs as free


class KeptActors:
    """The driver actor kept from the last run that finished in the block, and the CPUs of the
    workers it holds (see the module docstring). Use as a context manager; `end` ends them."""

    def __init__(self):
        self.driver = None  # the kept Driver actor, or None
        self.held_cpus: tuple[float, ...] = ()  # the CPUs its idle workers reserve
        self._ray = None  # the Ray they live on: the node id of this process's Ray when kept

    def __enter__(self) -> KeptActors:
        return self

    def __exit__(self, *exc) -> None:
        self.end()

    @staticmethod
    def _ray_now():
        return ray.get_runtime_context().get_node_id() if ray.is_initialized() else None

    def take(self):
        """The kept driver for the next run (None when there is none, or it lives on a Ray that
        has gone since); the caller hands it back with `keep` or ends it."""
        driver, self.driver = self.driver, None
        if driver is not None and self._ray != self._ray_now():
            return None  # that Ray is gone, and the actors with it
        return driver

    def keep(self, driver) -> None:
        """Keep `driver` (its run ended at its stop condition; its workers idle inside it)."""
        self.driver, self._ray = driver, self._ray_now()
        self.held_cpus = tuple(ray.get(driver.kept_cpus.remote()))

    def cpus(self) -> float:
        """The CPUs the kept workers reserve, on the Ray that is up now (0 when none)."""
        return float(sum(self.held_cpus)) if self.driver is not None and self._ray == self._ray_now() else 0.0

    def end(self) -> None:
        """End the kept actors, and wait (up to FREE_WAIT_S) until the driver is gone and Ray
        counts their CPUs as free again, so that whatever starts next on this Ray finds them
        (ray.kill returns at once; what the driver held in the object store goes with it)."""
        held, driver = self.cpus(), self.driver
        self.driver, self.held_cpus = None, ()
        if driver is None or self._ray != self._ray_now():
            return
        before = ray.available_resources().get("CPU", 0.0)
        ray.kill(driver)  # its workers go with it (it owns them)
        deadline = time.time() + FREE_WAIT_S
        while time.time() < deadline:
            try:
                ray.get(driver.kept_cpus.remote(), timeout=max(deadline - time.time(), 0.1))
            except (ray.exceptions.RayActorError, ray.exceptions.GetTimeoutError):
                break
            time.sleep(0.05)
        while held and ray.available_resources().get("CPU", 0.0) < before + held - 1e-6 and time.time() < deadline:
            time.sleep(0.05)
