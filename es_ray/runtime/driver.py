"""The Ray driver actor: a thin shell over one `Training` (es_ray.runtime.training), so that
the run's own work is plain Python and the actor only adds where it runs and what it answers.

`generations` is the one loop over it, shared by `python -m es_ray.run` and each Tune trial.
"""

from __future__ import annotations

import numpy as np
import ray

from es_ray.config import Config
from es_ray.runtime.resources import REPORT_S
from es_ray.runtime.training import Training

__all__ = ["Driver", "generations"]


def generations(driver, on_pending=lambda pending: None, noise=None):
    """Start the `Driver` actor (`on_pending(n)` every REPORT_S seconds while n workers are
    still starting; `noise` = [the noise table's ref] for a driver made with
    table_from_caller), then yield one metrics row per generation until a stop condition, the
    driver's workers shut down before the last one. On an exception the caller kills the
    driver (its workers go with it). A finished run resumed without a larger budget yields
    {"stop": reason, "nothing_to_do": True}."""
    while pending := ray.get(driver.start.remote(REPORT_S, noise)):
        on_pending(pending)
    done = ray.get(driver.stop_reached.remote())
    if done:
        ray.get(driver.shutdown.remote())
        yield {"stop": done, "nothing_to_do": True}
        return
    while True:
        row = ray.get(driver.step.remote())
        if row["stop"]:  # the workers go before the last row is handed over (the caller may kill the driver)
            ray.get(driver.shutdown.remote())
        yield row
        if row["stop"]:
            return


@ray.remote(num_cpus=0, max_concurrency=2)  # a second thread: save_interrupted runs beside step
class Driver:
    def __init__(
        self,
        config: Config,
        run_dir: str,
        resume: bool = False,
        table_from_caller=False,
        launched=None,
        keep_workers: bool = False,
    ):
        """One run's Training; with `keep_workers` its workers outlive it, idle in this actor,
        for the next run that `begin` starts here (es_ray.runtime.kept). It imports no torch:
        the policy's θ_0 and state come from a worker (es_ray.runtime.training)."""
        self.keep_workers, self.spare_workers, self.closed = keep_workers, [], False
        self.training = Training(config, run_dir, resume, table_from_caller, launched)

    def begin(self, config: Config, run_dir: str, resume: bool = False, table_from_caller=False, launched=None):
        """The next run, on this kept driver and the workers its last run left (es_ray.runtime.kept)."""
        spare, self.spare_workers = self.spare_workers, []
        self.training = Training(config, run_dir, resume, table_from_caller, launched, spare)
        self.closed = False

    def kept_cpus(self) -> list[float]:
        return [cpus for cpus, _ in self.spare_workers]

    # ------------------------------------------------------------------ the run
    def start(self, timeout: float | None, noise: list | None = None) -> int:
        return self.training.start(timeout, noise)

    def stop_reached(self) -> str | None:
        return self.training.stop_reached()

    def step(self) -> dict:
        return self.training.step()

    def save_interrupted(self) -> tuple[int, str] | None:
        return self.training.save_interrupted()

    def finish(self) -> str:
        return self.training.finish()

    def shutdown(self) -> None:
        """End the run's workers (or keep them: `keep_workers`); once, however often it is called."""
        if not self.closed:
            self.spare_workers, self.closed = self.training.close(self.keep_workers), True

    # ------------------------------------------------------------------ queries for tests and tools
    def theta(self):
        return self.training.opt.theta.copy()

    def policy_state_arrays(self) -> dict:
        """The policy state the next generation plays with (es_ray.policies.state)."""
        return {k: np.array(v) for k, v in (self.training.policy_state or {}).items()}

    def _training_workers(self) -> list:
        return self.training.pool.members[: self.training.num_workers]

    def worker_pids(self) -> list[int]:
        return [i.pid for i in ray.get([w.info.remote() for w in self._training_workers()])]

    def worker_timings(self) -> list[dict]:
        """Each training worker's time split since the last call (see `Worker.take_timings`)."""
        return ray.get([w.take_timings.remote() for w in self._training_workers()])

    def modules(self) -> list[str]:
        """The modules imported in this process (a test checks that torch is not among them)."""
        import sys

        return sorted(sys.modules)

    def worker_modules(self) -> list[list[str]]:
        """Each training worker's imported modules (`Worker.modules`)."""
        return ray.get([w.modules.remote() for w in self._training_workers()])

    def worker_noise_flags(self) -> list[dict]:
        return ray.get([w.noise_table_flags.remote() for w in self._training_workers()])
