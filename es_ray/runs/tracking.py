"""Experiment trackers beside metrics.jsonl (the config's `tracking:` section, the [tracking]
extra): MLflow (`tracking.mlflow.uri`) and Weights & Biases (`tracking.wandb.project`).

Each es_ray run is one tracker run: its config as params (flattened keys, `optimizer.sigma`),
one metrics point per committed generation (step = generation), and at the end θ
(theta.npy), the config and the evaluations written in the run directory as artifacts. The
tracker run's id is kept in run.json (`tracking`), so a resumed run, or a driver restarted
after a fault, goes on in the same one. A Ray Tune trial is an es_ray run of its own, so each
trial is a tracker run of its own, the sweep's values among its params.

metrics.jsonl stays the record: a tracker is fed from a thread (`Tracking.row` only queues the
row), so a tracker that fails (its server down, no network) never stops or slows training; it
says so in one warning line, keeps the rows it could not send and tries again every
`RETRY_S`, and once more at the end.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from pathlib import Path

from es_ray.config import Config, to_dict

RETRY_S = 15.0  # a failing tracker is tried again this often
CLOSE_WAIT_S = 60.0  # how long the end of a run waits for its trackers' last rows and artifacts
ARTIFACTS = ("theta.npy", "config.yaml", "policy_state.npz")  # and every evaluation*.json


def flat_config(config: Config) -> dict[str, object]:
    """The config as `section.key` → its value (`tracking.mlflow.uri`: a section's section; a
    mapping-valued key such as `objective.kwargs` one level more)."""
    out: dict[str, object] = {}

    def walk(prefix: str, value) -> None:
        if isinstance(value, dict) and value and prefix.count(".") < 2:
            for k, v in value.items():
                walk(f"{prefix}.{k}" if prefix else str(k), v)
        else:
            out[prefix] = value

    walk("", to_dict(config))
    return out


def as_text(value) -> str:
    """A param's value as MLflow keeps it: text (a number, list or null as JSON)."""
    return value if isinstance(value, str) else json.dumps(value)


def metric_values(row: dict) -> dict[str, float]:
    """The row's finite numbers (not the generation, which is the step)."""
    return {
        k: float(v)
        for k, v in row.items()
        if k != "generation" and isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    }


def artifacts_of(run_dir: Path) -> list[Path]:
    return [p for p in (run_dir / name for name in ARTIFACTS) if p.is_file()] + sorted(run_dir.glob("evaluation*.json"))


class MLflowTracker:
    """One MLflow run through MlflowClient (its own tracking URI: nothing global is set)."""

    name = "mlflow"

    def __init__(self, cfg):
        self.cfg = cfg
        self.client = self.run_id = None

    def open(self, run_dir: Path, config: Config, known: str | None, label: str, tags: dict) -> str:
        from mlflow.tracking import MlflowClient

        # a server that does not answer fails fast here (the row waits in the queue), not after
        # MLflow's default of 7 retries with backoff; a user's own settings win
        os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "1")
        os.environ.setdefault("MLFLOW_HTTP_REQUEST_TIMEOUT", "10")
        self.client = MlflowClient(tracking_uri=self.cfg.uri)
        if known is not None:
            self.client.update_run(known, status="RUNNING")
            self.run_id = known
            return known
        from mlflow.entities import Param

        experiment = self.client.get_experiment_by_name(self.cfg.experiment)
        experiment_id = (
            experiment.experiment_id if experiment is not None else self.client.create_experiment(self.cfg.experiment)
        )
        run = self.client.create_run(experiment_id, run_name=label, tags={"es_ray.run_dir": label, **tags})
        params = [Param(k, as_text(v)[:6000]) for k, v in flat_config(config).items()]
        for start in range(0, len(params), 100):  # MLflow takes at most 100 params a batch
            self.client.log_batch(run.info.run_id, params=params[start : start + 100])
        self.run_id = run.info.run_id
        return self.run_id

    def log(self, rows: list[dict]) -> None:
        from mlflow.entities import Metric

        metrics = [
            Metric(k, v, int(row.get("_time", time.time()) * 1000), int(row["generation"]))
            for row in rows
            for k, v in metric_values(row).items()
            if k != "_time"
        ]
        for start in range(0, len(metrics), 1000):  # and at most 1,000 metrics
            self.client.log_batch(self.run_id, metrics=metrics[start : start + 1000])

    def finish(self, run_dir: Path, status: str) -> None:
        for path in artifacts_of(run_dir):
            self.client.log_artifact(self.run_id, str(path))
        self.client.set_terminated(self.run_id, status="FINISHED" if status == "finished" else "KILLED")


class WandbTracker:
    """One W&B run (wandb.init with the kept id and resume="allow"), its files under
    <run dir>/wandb."""

    name = "wandb"

    def __init__(self, cfg):
        self.cfg = cfg
        self.run = None

    def open(self, run_dir: Path, config: Config, known: str | None, label: str, tags: dict) -> str:
        import secrets

        import wandb

        run_id = known or secrets.token_hex(4)  # W&B's ids: 8 lowercase characters
        self.run = wandb.init(
            project=self.cfg.project,
            mode=self.cfg.mode,
            dir=str(run_dir),
            id=run_id,
            name=label,
            resume="allow",
            config=flat_config(config),
            tags=[f"{k}={v}" for k, v in tags.items()][:64],
            settings=wandb.Settings(console="off", silent=True),
        )
        return run_id

    def log(self, rows: list[dict]) -> None:
        for row in rows:
            values = {k: v for k, v in metric_values(row).items() if k != "_time"}
            self.run.log({**values, "generation": int(row["generation"])}, step=int(row["generation"]))

    def finish(self, run_dir: Path, status: str) -> None:
        import wandb

        files = artifacts_of(run_dir)
        if files:
            artifact = wandb.Artifact(f"es_ray-{self.run.id}", type="es_ray-run")
            for path in files:
                artifact.add_file(str(path))
            self.run.log_artifact(artifact)
        self.run.finish(exit_code=0 if status == "finished" else 1)


def trackers_of(config: Config) -> list:
    t = config.tracking
    return ([MLflowTracker(t.mlflow)] if t.mlflow.uri is not None else []) + (
        [WandbTracker(t.wandb)] if t.wandb.project is not None else []
    )


class Tracking:
    """The run's trackers, fed from one thread: `row` queues a committed generation's row,
    `close` sends what is left and the artifacts (waiting at most CLOSE_WAIT_S)."""

    def __init__(self, config: Config, run_dir: Path, label: str, warn=print, tags: dict | None = None):
        self.config, self.run_dir, self.label, self.warn = config, Path(run_dir), label, warn
        self.tags = dict(tags or {})
        self.trackers = trackers_of(config)
        self._rows: dict[str, list[dict]] = {t.name: [] for t in self.trackers}
        self._open: set[str] = set()
        self._failing: dict[str, str] = {}
        self._cond = threading.Condition()
        self._stopping = False
        self._thread = threading.Thread(target=self._run, name="es_ray-tracking", daemon=True)
        if self.trackers:
            self._thread.start()

    def row(self, row: dict) -> None:
        if not self.trackers:
            return
        with self._cond:
            for rows in self._rows.values():
                rows.append({**row, "_time": time.time()})
            self._cond.notify()

    def _run(self) -> None:
        while True:
            with self._cond:
                if not self._stopping and not any(self._rows.values()):
                    self._cond.wait(RETRY_S)
                if self._stopping:
                    return
            self._send_all()
            if self._failing:
                with self._cond:
                    if not self._stopping:
                        self._cond.wait(RETRY_S)

    def _send_all(self) -> None:
        for tracker in self.trackers:
            self._send(tracker)

    def _send(self, tracker) -> bool:
        """Open `tracker` if it is not yet, and send its queued rows; False (one warning line
        per failing spell) if that failed."""
        with self._cond:
            rows = list(self._rows[tracker.name])
        if not rows and tracker.name not in self._open:
            # opened with the first committed generation's row, so that run.json is the
            # driver's by then: the run is named in it, not in a file the driver overwrites
            return True
        try:
            if tracker.name not in self._open:
                self._open_tracker(tracker)
            if rows:
                tracker.log(rows)
        except Exception as exc:  # any tracker failure: its server, the network, its own bugs
            line = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:300]
            if tracker.name not in self._failing:
                self.warn(
                    f"warning: tracking.{tracker.name}: {type(exc).__name__}: {line}; training goes on, "
                    f"metrics.jsonl has every generation, and the rows are sent again every {RETRY_S:.0f} s"
                )
            self._failing[tracker.name] = line
            return False
        with self._cond:
            del self._rows[tracker.name][: len(rows)]
        if self._failing.pop(tracker.name, None) is not None:
            self.warn(f"note: tracking.{tracker.name} works again; the rows it missed are sent")
        return True

    def _open_tracker(self, tracker) -> None:
        """Its run: the one run.json names (a resumed run), else a new one, named there."""
        info_path = self.run_dir / "run.json"
        info = json.loads(info_path.read_text()) if info_path.is_file() else {}
        known = info.get("tracking", {}).get(tracker.name)
        run_id = tracker.open(self.run_dir, self.config, known, self.label, self.tags)
        if run_id != known:
            info = json.loads(info_path.read_text()) if info_path.is_file() else {}
            info.setdefault("tracking", {})[tracker.name] = run_id
            tmp = self.run_dir / ".run.json.tracking.tmp"
            tmp.write_text(json.dumps(info, indent=2) + "\n")
            tmp.replace(info_path)
        self._open.add(tracker.name)

    def close(self, status: str = "finished") -> None:
        """The last rows and the artifacts, for at most CLOSE_WAIT_S; what could not be sent is
        one warning line (metrics.jsonl has it)."""
        if not self.trackers:
            return
        with self._cond:
            self._stopping = True
            self._cond.notify()
        self._thread.join()
        done = threading.Event()

        def last() -> None:
            for tracker in self.trackers:
                if self._send(tracker) and tracker.name in self._open:
                    try:
                        tracker.finish(self.run_dir, status)
                    except Exception as exc:
                        self.warn(f"warning: tracking.{tracker.name}: the artifacts were not sent ({exc})")
            done.set()

        threading.Thread(target=last, name="es_ray-tracking-close", daemon=True).start()
        if not done.wait(CLOSE_WAIT_S):
            self.warn(f"warning: tracking: gave up after {CLOSE_WAIT_S:.0f} s; metrics.jsonl has every generation")
        for name, rows in self._rows.items():
            if rows:  # said once already, as it began to fail
                self.warn(f"note: tracking.{name}: {len(rows)} generations were not sent; metrics.jsonl has them")
