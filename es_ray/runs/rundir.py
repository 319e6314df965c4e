"""The files of a run directory: config.yaml, run.json, metrics.jsonl, theta.npy, and the
policy state beside it (policy_state.npz) for policies that have one."""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import platform
import time
from importlib import metadata
from pathlib import Path

import numpy as np

from es_ray.config import Config, dump_yaml
from es_ray.errors import RunError
from es_ray.policies import state as policy_state
from es_ray.runs.checkpoint import list_checkpoints

PACKAGES = ("es_ray", "ray", "torch", "gymnasium", "ale-py", "numpy", "opencv-python-headless")


def new_run_dir(name: str, root: str = "runs") -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    path, n = Path(root) / f"{name}-{stamp}", 1
    while path.exists():
        n += 1
        path = Path(root) / f"{name}-{stamp}-{n}"
    return path


def versions() -> dict:
    out = {"python": platform.python_version()}
    for pkg in PACKAGES:
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def _json_safe(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None  # JSON has no NaN/inf; null keeps every line parseable
    return value


class DiskWriteError(RunError):
    """Writing the run directory failed (a full disk, an I/O error, a read-only directory): the
    run stops; what was written before, its newest checkpoint included, stays valid."""


@contextlib.contextmanager
def disk_writes(run_path: Path):
    """Turn an OSError while writing the run directory into one `DiskWriteError` line that
    names the path, the cause, the newest intact checkpoint and how to continue."""
    try:
        yield
    except OSError as exc:
        where = exc.filename or run_path
        cause = f"{exc.strerror or exc}" + (f" ({errno.errorcode[exc.errno]})" if exc.errno in errno.errorcode else "")
        kept = list_checkpoints(run_path)
        intact = f"its newest checkpoint, {kept[-1].name}, is intact" if kept else "no checkpoint was written yet"
        raise DiskWriteError(
            f"cannot write {where}: {cause}; the run stopped and {intact}: "
            f"free space, then continue with: python -m es_ray.run --resume {run_path}"
        ) from None


class RunDir:
    def __init__(self, path: str | Path):
        self.path = Path(path)

    def create(self, config: Config, run_info: dict) -> None:
        """A new run's config.yaml and run.json. A driver restarted before its first checkpoint
        creates the run again: the tracker runs already named in run.json stay its own."""
        self.write_config(config)
        earlier = self.path / "run.json"
        tracking = json.loads(earlier.read_text()).get("tracking") if earlier.is_file() else None
        self.write_json("run.json", {**run_info, **({"tracking": tracking} if tracking else {})})

    def write_config(self, config: Config) -> None:
        """config.yaml, written to a temporary name, synced, then renamed: a reader (a resume, the
        mirror) never sees half of it."""
        self.path.mkdir(parents=True, exist_ok=True)
        tmp = self.path / ".config.yaml.tmp"
        with open(tmp, "w") as f:
            f.write(dump_yaml(config))
            f.flush()
            os.fsync(f.fileno())
        tmp.replace(self.path / "config.yaml")

    def write_json(self, name: str, data: dict) -> None:
        tmp = self.path / f".{name}.tmp"
        tmp.write_text(json.dumps(data, indent=2) + "\n")
        tmp.replace(self.path / name)

    def append_metrics(self, row: dict) -> None:
        """One line, written whole or not at all: a write that fails part-way (a full disk) is
        cut back off, so that every line stays parseable for a resume."""
        data = (json.dumps({k: _json_safe(v) for k, v in row.items()}) + "\n").encode()
        with open(self.path / "metrics.jsonl", "ab", buffering=0) as f:
            start = f.tell()
            try:
                view = memoryview(data)
                while view:
                    view = view[f.write(view) :]
            except OSError:
                with contextlib.suppress(OSError):
                    f.truncate(start)
                raise

    def save_array(self, name: str, array: np.ndarray) -> None:
        """`np.save` to a temporary name, then rename: a reader never sees half a file."""
        self.path.mkdir(parents=True, exist_ok=True)
        tmp = self.path / f".{name}.tmp.npy"
        np.save(tmp, array)
        tmp.replace(self.path / name)

    def save_theta(self, theta: np.ndarray) -> None:
        self.save_array("theta.npy", theta)

    def save_policy_state(self, state: dict) -> None:
        self.path.mkdir(parents=True, exist_ok=True)
        policy_state.save(self.path / policy_state.STATE_FILE, state)

    def load_array(self, name: str) -> np.ndarray:
        return np.load(self.path / name, allow_pickle=False)

    def truncate_metrics(self, generations: int) -> None:
        """Keep the rows of the first `generations` generations (resume replays the rest)."""
        rows = [r for r in self.read_metrics() if r["generation"] < generations]
        tmp = self.path / ".metrics.jsonl.tmp"
        tmp.write_text("".join(json.dumps(r) + "\n" for r in rows))
        tmp.replace(self.path / "metrics.jsonl")

    def record_resume(self, config: Config, run_info: dict, generation: int) -> None:
        """run.json keeps the first start's record and lists each resume with its workers."""
        info = json.loads((self.path / "run.json").read_text())
        info.setdefault("resumes", []).append(
            {
                "from_generation": generation,
                "time": time.time(),
                "workers": run_info["workers"],
                "eval_worker": run_info["eval_worker"],
            }
        )
        info["workers"], info["eval_worker"] = run_info["workers"], run_info["eval_worker"]
        info["driver_host"], info["driver_pid"] = run_info.get("driver_host"), run_info.get("driver_pid")
        self.write_config(config)
        self.write_json("run.json", info)

    def read_metrics(self) -> list[dict]:
        p = self.path / "metrics.jsonl"
        return [json.loads(line) for line in p.read_text().splitlines() if line.strip()] if p.exists() else []
