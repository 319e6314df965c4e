"""A full disk loses nothing: a failed write of a checkpoint or of the metrics stops the run with
one `error:` line naming the path and the cause, exit status 1, the previous checkpoint intact
and resumable; a partly written checkpoint or metrics line is never taken as valid."""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import es_ray
from es_ray.runs import checkpoint as ckpt
from es_ray.runs import rundir
from es_ray.runs.rundir import DiskWriteError, RunDir
from tests.helpers import assert_same_theta, quiet, small_cartpole_overrides

ROOT = Path(__file__).resolve().parents[1]
SMALL = small_cartpole_overrides(generations=5)


def full_disk(*args, **kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), "optimizer.npz")


@pytest.mark.unit
def test_a_checkpoint_cut_short_leaves_no_trace_and_the_older_one_valid(tmp_path, monkeypatch):
    from tests.test_checkpoints import make_checkpoint

    make_checkpoint(tmp_path, 1, np.ones(4, np.float32))
    monkeypatch.setattr(ckpt.np, "savez", full_disk)  # the disk fills while the optimizer state is written
    with pytest.raises(OSError, match="No space left"):
        make_checkpoint(tmp_path, 2, np.full(4, 2, np.float32))
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == ["gen_000001"]  # no .tmp-… left
    assert ckpt.latest_valid(tmp_path).generation == 1


@pytest.mark.unit
def test_a_metrics_line_cut_short_is_cut_off(tmp_path, monkeypatch):
    run = RunDir(tmp_path)
    run.append_metrics({"generation": 0, "frames": 10})
    real_open = open

    class HalfThenFull:
        def __init__(self, f):
            self.f = f

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

        def tell(self):
            return self.f.tell()

        def truncate(self, size):
            return self.f.truncate(size)

        def write(self, data):
            if len(data) > 4:
                return self.f.write(data[: len(data) // 2])  # a partial write, then the disk is full
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(rundir, "open", lambda *a, **k: HalfThenFull(real_open(*a, **k)), raising=False)
    with pytest.raises(OSError):
        run.append_metrics({"generation": 1, "frames": 20, "padding": "x" * 40})
    monkeypatch.undo()
    assert run.read_metrics() == [{"generation": 0, "frames": 10}]  # every line parses


@pytest.mark.slow
def test_a_failed_write_stops_the_run_and_it_resumes_bit_identically(kept_actors, tmp_path):
    """Injected: after generation 2 metrics.jsonl cannot be written (a directory stands in its
    place). The run stops with one line naming it, gen_000003 stays valid, and once the path
    is writable again --resume ends on the θ of an uninterrupted run."""
    config = ROOT / "configs/cartpole.yaml"
    straight = es_ray.train(config, overrides=SMALL, out=tmp_path / "straight", echo=quiet, actors=kept_actors)
    run_dir = tmp_path / "run"
    metrics = run_dir / "metrics.jsonl"

    def break_the_disk(row):
        if row["generation"] == 2:
            saved = metrics.read_bytes()
            metrics.unlink()
            metrics.mkdir()  # every write to it fails from now on (IsADirectoryError)
            (tmp_path / "saved_metrics").write_bytes(saved)

    with pytest.raises(DiskWriteError) as caught:
        es_ray.train(config, overrides=SMALL, out=run_dir, callbacks=[break_the_disk], echo=quiet, actors=kept_actors)
    message = str(caught.value)
    assert "\n" not in message and f"cannot write {metrics}" in message and "EISDIR" in message
    assert "its newest checkpoint, gen_000003, is intact" in message
    assert f"continue with: python -m es_ray.run --resume {run_dir}" in message
    assert ckpt.latest_valid(run_dir).generation == 3
    metrics.rmdir()
    metrics.write_bytes((tmp_path / "saved_metrics").read_bytes())
    resumed = es_ray.train(resume=run_dir, echo=quiet, actors=kept_actors)
    assert_same_theta(resumed, straight)
    assert [r["generation"] for r in resumed.metrics] == list(range(5))


@pytest.fixture
def small_filesystem(tmp_path):
    """A real filesystem of 1 MiB (tmpfs, mounted as root), unmounted afterwards."""
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root; the injected-failure tests above cover the rest")
    mount = tmp_path / "small"
    mount.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mount)], check=True)
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def test_a_full_filesystem_stops_the_command_with_one_line_and_loses_nothing(
    small_filesystem, ray_local, kept_actors, tmp_path
):
    """`python -m es_ray.run` into a 1 MiB filesystem with 100 KiB checkpoints: it fills after a
    few generations, the command exits 1 with one `error:` line (the path, ENOSPC, the intact
    checkpoint, the --resume command), and the newest checkpoint loads."""
    run_dir = small_filesystem / "run"
    sets = {**SMALL, "policy.hidden": [128, 128], "stop.generations": 40, "workers.num": 1}
    args = [a for k, v in sets.items() for a in ("--set", f"{k}={json.dumps(v)}")]
    proc = subprocess.run(
        # on the test run's Ray (--address): what is tested is the write that fails, not Ray's start
        [sys.executable, "-m", "es_ray.run", "--config", "configs/cartpole.yaml", *args, "--out", str(run_dir)]
        + ["--address", ray_local.get_runtime_context().gcs_address],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert proc.returncode == 1 and len(errors) == 1, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr and "No space left on device (ENOSPC)" in errors[0]
    assert f"cannot write {run_dir}" in errors[0] and "is intact" in errors[0]
    newest = ckpt.latest_valid(run_dir, warn=quiet)
    assert newest is not None and f"its newest checkpoint, gen_{newest.generation:06d}, is intact" in errors[0]
    rows = RunDir(run_dir).read_metrics()  # every line parses
    assert len(rows) >= newest.generation
    shutil.copytree(run_dir, tmp_path / "copy")  # and the run resumes elsewhere, with room, exactly
    more = {**sets, "stop.generations": newest.generation + 1}
    straight = es_ray.train(
        "configs/cartpole.yaml", overrides=more, out=tmp_path / "straight", echo=quiet, actors=kept_actors
    )
    resumed = es_ray.train(
        resume=tmp_path / "copy",
        overrides=[f"stop.generations={newest.generation + 1}"],
        echo=quiet,
        actors=kept_actors,
    )
    assert_same_theta(resumed, straight)
