"""The Driver actor's process dies (SIGKILL here, as the OOM killer or a lost node would): the run
restarts it from the newest checkpoint, up to run.max_restarts times, one line each, and ends
bit-identical to an uninterrupted run; past the limit, `python -m es_ray.run` exits within 30 s
with one line and the --resume command, leaving none of its processes behind."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import psutil
import pytest

import es_ray
from tests.helpers import assert_same_theta, quiet, small_cartpole_overrides

ROOT = Path(__file__).resolve().parents[1]
SMALL = small_cartpole_overrides(generations=6)


def driver_pid(run_dir: Path) -> int:
    return json.loads((run_dir / "run.json").read_text())["driver_pid"]


@pytest.mark.slow
def test_a_killed_driver_is_restarted_from_its_checkpoint_and_ends_bit_identically(kept_actors, tmp_path):
    """Kept actors too: the run starts on the driver the straight run left, which is killed."""
    config = ROOT / "configs/cartpole.yaml"
    straight = es_ray.train(config, overrides=SMALL, out=tmp_path / "straight", echo=quiet, actors=kept_actors)
    first_driver = kept_actors.driver
    run_dir, killed, lines = tmp_path / "run", [], []

    def kill_the_driver(row):  # twice: after generations 1 and 3 (of 0 … 5)
        if row["generation"] in (1, 3) and row["generation"] not in [g for g, _ in killed]:
            pid = driver_pid(run_dir)
            killed.append((row["generation"], pid))
            os.kill(pid, signal.SIGKILL)

    run = es_ray.train(
        config, overrides=SMALL, out=run_dir, callbacks=[kill_the_driver], echo=lines.append, actors=kept_actors
    )
    assert [g for g, _ in killed] == [1, 3] and killed[0][1] != killed[1][1]  # a new process each time
    assert killed[0][1] == driver_pid(tmp_path / "straight")  # the kept driver was the first killed
    assert kept_actors.driver is not None and kept_actors.driver is not first_driver
    restarts = [line for line in lines if "the driver actor died" in line]
    assert len(restarts) == 2, lines
    assert "restart 1 of 2, from checkpoint gen_000002" in restarts[0]
    assert "restart 2 of 2, from checkpoint gen_000004" in restarts[1]
    assert run.stop == "generations"
    assert_same_theta(run, straight)
    assert [r["generation"] for r in run.metrics] == list(range(6))  # each generation once


def own_processes(marker: str) -> list[psutil.Process]:
    found = []
    for proc in psutil.process_iter():
        try:
            if proc.environ().get("ES_RAY_TEST_CASE") == marker:
                found.append(proc)
        except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
            continue
    return found


@pytest.mark.slow
def test_a_driver_that_dies_past_its_restarts_ends_the_command_in_one_line(tmp_path):
    """run.max_restarts: 0 and the driver SIGKILLed after its first generation: the command
    exits 1 within 30 s, one `error:` line with the --resume command, and no process it
    started (Ray's daemons and workers among them) outlives it for long."""
    marker = uuid.uuid4().hex
    run_dir = tmp_path / "run"
    sets = {**SMALL, "stop.generations": 500, "run.max_restarts": 0}
    args = [a for k, v in sets.items() for a in ("--set", f"{k}={json.dumps(v)}")]
    proc = subprocess.Popen(
        [sys.executable, "-m", "es_ray.run", "--config", "configs/cartpole.yaml", *args, "--out", str(run_dir)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        env={**os.environ, "ES_RAY_TEST_CASE": marker},
    )
    try:
        deadline = time.time() + 120
        while not (run_dir / "checkpoints" / "gen_000002").is_dir():  # the event: two generations checkpointed
            assert proc.poll() is None and time.time() < deadline, proc.communicate()
            time.sleep(0.1)
        os.kill(driver_pid(run_dir), signal.SIGKILL)
        killed_at = time.time()
        stdout, stderr = proc.communicate(timeout=60)
        took = time.time() - killed_at
    finally:
        if proc.poll() is None:
            proc.kill()
    errors = [line for line in stderr.splitlines() if line.startswith("error:")]
    assert proc.returncode == 1 and len(errors) == 1 and took < 30, (took, stderr[-3000:])
    assert errors[0].startswith("error: the driver actor died (") and "Traceback" not in stderr
    assert f"continue with: python -m es_ray.run --resume {run_dir}" in errors[0]
    assert "checkpoint gen_0000" in errors[0] and "is the newest" in errors[0]
    deadline = time.time() + 20
    while own_processes(marker) and time.time() < deadline:
        time.sleep(0.5)
    assert own_processes(marker) == []
    newest = sorted(p.name for p in (run_dir / "checkpoints").iterdir())[-1]
    assert newest in errors[0] and np.load(run_dir / "checkpoints" / newest / "theta.npy").size > 0


@pytest.mark.slow
def test_a_tune_trial_whose_driver_is_killed_restarts_and_ends_bit_identically(ray_local, tmp_path):
    """A one-trial sweep on the test run's Ray: its driver SIGKILLed after generation 1 restarts
    from the trial's newest checkpoint (the same path as `run`'s) and ends on the θ of the same
    sweep left alone; Tune sees each generation once."""
    import threading

    sets = [
        "env.id=es_ray/Slow-v0",  # 0.1 s episodes: a generation lasts long enough to be killed in
        "policy.hidden=[4]",
        "optimizer.lam=8",
        "optimizer.mu=2",
        "workers.num=1",
        "eval.episodes=1",
        "eval.num_cpus=0",
        "noise.size=100000",
        "stop.generations=8",
        "stop.eval_return=null",
        "checkpoint.every=1",
    ]

    def sweep(out: Path) -> subprocess.CompletedProcess:
        cmd = [sys.executable, "-m", "es_ray.tune", "--address", ray_local.get_runtime_context().gcs_address]
        cmd += ["--grid", "optimizer.sigma=0.1", "--out", str(out)] + [a for s in sets for a in ("--set", s)]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT)

    straight = sweep(tmp_path / "straight")
    assert straight.returncode == 0, straight.stdout[-2000:] + straight.stderr[-3000:]
    killed = []

    def kill_after_generation_1():
        deadline = time.time() + 300
        while time.time() < deadline and not killed:
            for metrics in (tmp_path / "killed" / "runs").glob("*/metrics.jsonl"):
                if len(metrics.read_text().splitlines()) >= 2:
                    pid = driver_pid(metrics.parent)
                    os.kill(pid, signal.SIGKILL)  # the trial's driver actor, a process of this test's sweep
                    killed.append((metrics.parent, pid))
                    return
            time.sleep(0.05)

    killer = threading.Thread(target=kill_after_generation_1)
    killer.start()
    proc = sweep(tmp_path / "killed")
    killer.join()
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    assert killed, "the driver was never killed"
    run_dir, pid = killed[0]
    assert driver_pid(run_dir) != pid  # a new driver finished the trial
    (straight_run,) = (tmp_path / "straight" / "runs").iterdir()
    assert_same_theta(run_dir, straight_run)
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [r["generation"] for r in rows] == list(range(8))
    table = [line for line in proc.stdout.splitlines() if line.startswith("| ") and "optimizer.sigma" not in line]
    assert len(table) == 1 and "| 8 |" in table[0] and table[0].rstrip().endswith("| done |"), proc.stdout[-2000:]
