"""Faults in a run: too few CPUs, a killed or hung worker, NaN returns, an environment that keeps
raising."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from es_ray.config import load_config
from es_ray.runtime.launch import run_training as train
from tests.helpers import joining, quiet

ROOT = Path(__file__).resolve().parents[1]
QUIET = dict(echo=quiet)


def test_more_workers_than_cpus_is_an_error_within_seconds(tmp_path, ray_tmpdir):
    """On a Ray that es_ray would start, training workers + the evaluation worker's CPU beyond
    the machine's CPUs: exit 2 and one error line with both numbers and both fixes, before Ray
    starts (RAY_TMPDIR: a Ray that started would have made its folder there)."""
    cpus, ray_tmp = len(os.sched_getaffinity(0)), ray_tmpdir  # Ray sees at most these; the run asks for 1 more
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "es_ray.run",
            "--config",
            str(ROOT / "configs/cartpole.yaml"),
            "--set",
            f"workers.num={cpus}",
            "--out",
            str(tmp_path / "run"),
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
        env={**os.environ, "RAY_TMPDIR": str(ray_tmp)},
    )
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: workers.num: the job needs"), proc.stderr
    assert f"{cpus + 1} CPUs ({cpus} training workers + 1 for the evaluation worker)" in lines[0]
    assert "but Ray has" in lines[0] and "eval.num_cpus: 0" in lines[0] and "workers.num <=" in lines[0]
    assert not (tmp_path / "run").exists() and not ray_tmp.exists()


def test_sigkilled_worker_mid_generation(ray_local, tmp_path):
    from es_ray.runtime.driver import Driver

    config = load_config(
        None,
        [
            "env.id=es_ray/Slow-v0",
            "optimizer.lam=40",
            "optimizer.mu=10",
            "workers.num=2",
            "workers.chunk_size=1",
            "noise.size=1000000",
            "stop.eval_return=null",
            "stop.generations=5",
            "eval.episodes=1",
            "policy.hidden=[8]",
        ],
    )
    from es_ray.envs.testing import SlowEnv

    driver = Driver.remote(config, str(tmp_path / "run"))
    ray_local.get(driver.step.remote())
    pids = ray_local.get(driver.worker_pids.remote())
    started = Path(SlowEnv.STARTED) / str(pids[0])
    started.unlink(missing_ok=True)
    ref = driver.step.remote()
    deadline = time.time() + 60
    while not started.exists():  # the event: worker 0 has begun an episode of this generation
        assert time.time() < deadline, "worker 0 never started an episode"
        time.sleep(0.005)
    os.kill(pids[0], signal.SIGKILL)
    m = ray_local.get(ref)
    assert m["episodes"] == 40
    assert any("worker 0 died" in e for e in m["events"]), m["events"]
    events = m["events"]
    m = ray_local.get(driver.step.remote())  # the restarted worker takes part again
    assert m["episodes"] == 40
    assert any("worker 0 rejoined" in e for e in events + m["events"]), events + m["events"]
    new_pids = ray_local.get(driver.worker_pids.remote())
    assert new_pids[0] != pids[0] and new_pids[1] == pids[1]
    rows = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [r["episodes"] for r in rows] == [40, 40, 40]
    ray_local.get(driver.shutdown.remote())


def test_straggler_timeout_restarts_a_hung_worker(ray_local, tmp_path):
    from es_ray.envs.testing import HangOnceEnv

    markers = [Path(HangOnceEnv.MARKER), Path(HangOnceEnv.RELEASE), Path(HangOnceEnv.EXPIRED)]
    for m in markers:
        m.unlink(missing_ok=True)
    try:
        lines = []
        last = train(
            load_config(
                None,
                [
                    "env.id=es_ray/HangOnce-v0",
                    "optimizer.lam=8",
                    "optimizer.mu=2",
                    "workers.num=2",
                    "workers.chunk_size=1",
                    "workers.timeout_s=2",
                    "noise.size=10000",
                    "stop.eval_return=null",
                    "stop.generations=2",
                    "eval.episodes=0",
                    "policy.hidden=[4]",
                ],
            ),
            tmp_path / "run",
            echo=lines.append,
        )
        # The hung episode is released only below, after the run: it ended without waiting for it.
        assert Path(HangOnceEnv.MARKER).exists() and not Path(HangOnceEnv.EXPIRED).exists()
        assert last["episodes"] == 8
        assert any("exceeded workers.timeout_s" in line for line in lines)
    finally:
        Path(HangOnceEnv.RELEASE).touch()
        for m in markers:
            m.unlink(missing_ok=True)


@pytest.mark.parametrize("optimizer", ["canonical", "openai"])
def test_nan_returns_rank_worst_in_a_run(kept_actors, tmp_path, optimizer):
    """NanReward: an episode whose first action is 1 returns NaN, else the count of 0 actions
    (at most 10). θ_0 opens with 1 (its evaluation is NaN); only if NaN ranks worst does ES
    move θ to the policy that plays 0 throughout (with NaN ranked best it stays NaN)."""
    lr = "optimizer.lr=0.1" if optimizer == "openai" else "optimizer.lr=1.0"
    last = train(
        load_config(
            None,
            [
                "env.id=es_ray/NanReward-v0",
                f"optimizer.name={optimizer}",
                lr,
                "optimizer.lam=20",
                *(["optimizer.mu=5"] if optimizer == "canonical" else []),
                "optimizer.sigma=0.5",
                "workers.num=2",
                "noise.size=10000",
                "stop.eval_return=null",
                "stop.generations=8",
                "eval.episodes=4",
                "policy.hidden=[4]",
            ],
        ),
        tmp_path / "run",
        **QUIET,
        actors=kept_actors,
    )
    assert last["episodes"] == 20
    rows = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert rows[0]["eval_return"] is None  # θ_0 itself scores NaN: the test is not vacuous
    assert rows[-1]["eval_return"] == 10.0
    assert all(r["train_max"] is None or 0 <= r["train_max"] <= 10 for r in rows)
    assert np.isfinite(np.load(tmp_path / "run" / "theta.npy")).all()


@pytest.mark.slow
def test_env_that_keeps_raising_stops_the_run_with_a_clear_error(ray_local, tmp_path):
    """On the test run's Ray (--address): what is tested is the error line, not Ray's start."""
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "es_ray.run",
            *joining(ray_local),
            "--set",
            "env.id=es_ray/Crashing-v0",
            "--set",
            "noise.size=10000",
            "--set",
            "workers.num=1",
            "--set",
            "eval.num_cpus=0",
            "--out",
            str(tmp_path / "run"),
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )
    assert proc.returncode == 1
    err = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(err) == 1
    assert "es_ray/Crashing-v0" in err[0] and "RuntimeError: emulator exploded" in err[0] and "4 attempts" in err[0]
    assert (tmp_path / "run" / "config.yaml").exists()
