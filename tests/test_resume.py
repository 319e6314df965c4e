"""Exact resume: a run stopped, SIGKILLed or interrupted (SIGINT, SIGTERM) goes on to the θ of an
uninterrupted one."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from es_ray.config import dump_yaml, load_config
from es_ray.runs import checkpoint as ckpt
from es_ray.runtime.launch import run_training as train
from tests.helpers import assert_same_theta, joining, quiet, small_cartpole

ROOT = Path(__file__).resolve().parents[1]
QUIET = dict(echo=quiet)


def cartpole(*sets):
    """The shared small run on 2 workers, its strategy the sets' optimizer.name (canonical if none)."""
    names = [s.split("=", 1)[1] for s in sets if s.startswith("optimizer.name=")]
    return small_cartpole(names[0] if names else "canonical", 2, 100, *sets)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """θ of an uninterrupted run of a config, each config trained once per module (the SIGINT
    and SIGTERM tests resume the same run)."""
    thetas = {}

    def theta(config):
        key = dump_yaml(config)
        if key not in thetas:
            out = tmp_path_factory.mktemp("uninterrupted")
            train(config, out, **QUIET)
            thetas[key] = np.load(out / "theta.npy")
        return thetas[key]

    return theta


def session_pids(sid):
    out = subprocess.run(["ps", "-e", "-o", "pid=,sid="], capture_output=True, text=True).stdout
    return [int(p) for p, s in (line.split() for line in out.splitlines()) if int(s) == sid]


def test_stop_and_resume_is_bit_identical(kept_actors, tmp_path):
    silent = {**QUIET, "actors": kept_actors}
    full, part = tmp_path / "full", tmp_path / "part"
    train(cartpole("stop.generations=6", "optimizer.name=openai"), full, **silent)
    train(cartpole("stop.generations=3", "optimizer.name=openai"), part, **silent)
    train(cartpole("stop.generations=6", "optimizer.name=openai"), part, resume=True, **silent)
    assert_same_theta(full, part)
    rows = [json.loads(line) for line in (part / "metrics.jsonl").read_text().splitlines()]
    assert [r["generation"] for r in rows] == list(range(6))
    full_rows = [json.loads(line) for line in (full / "metrics.jsonl").read_text().splitlines()]
    assert [r["train_mean"] for r in rows] == [r["train_mean"] for r in full_rows]
    assert len(json.loads((part / "run.json").read_text())["resumes"]) == 1
    lines = []  # resuming a finished run without a larger budget changes nothing
    train(
        cartpole("stop.generations=6", "optimizer.name=openai"),
        part,
        resume=True,
        echo=lines.append,
        actors=kept_actors,
    )
    assert any(line.startswith("nothing to do") for line in lines)
    assert_same_theta(full, part)
    assert len((part / "metrics.jsonl").read_text().splitlines()) == 6


@pytest.mark.parametrize("strategy", ["sep_cma_es", "snes"])
def test_per_coordinate_strategies_resume_bit_identically(kept_actors, tmp_path, strategy):
    silent = {**QUIET, "actors": kept_actors}
    full, part = tmp_path / "full", tmp_path / "part"
    train(cartpole("stop.generations=4", f"optimizer.name={strategy}"), full, **silent)
    train(cartpole("stop.generations=2", f"optimizer.name={strategy}"), part, **silent)
    train(cartpole("stop.generations=4", f"optimizer.name={strategy}"), part, resume=True, **silent)
    assert_same_theta(full, part)
    rows = [json.loads(line) for line in (full / "metrics.jsonl").read_text().splitlines()]
    assert len({r["sigma"] for r in rows}) > 1  # the logged mean scale moves: the strategy adapts it


@pytest.mark.slow
def test_sigkill_then_resume_is_bit_identical(ray_local, uninterrupted, tmp_path):
    sets = [
        "--set",
        "stop.generations=12",
        "--set",
        "env.max_episode_steps=200",
        "--set",
        "optimizer.lam=12",
        "--set",
        "workers.num=1",
        "--set",
        "noise.size=1000000",
        "--set",
        "stop.eval_return=null",
        "--set",
        "checkpoint.every=1",
        "--set",
        "eval.episodes=1",
        "--set",
        "policy.hidden=[8]",
        "--set",
        "eval.num_cpus=0",
    ]
    killed = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "es_ray.run", "--out", str(killed), *sets],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
        cwd=ROOT,
    )
    try:
        deadline = time.time() + 120
        while not (killed / "checkpoints" / "gen_000002").exists():
            assert time.time() < deadline and proc.poll() is None, "the run never reached generation 2"
            time.sleep(0.02)
    finally:
        for pid in session_pids(proc.pid):  # the run and the Ray processes it started, by id
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        proc.wait()
    assert not (killed / "theta.npy").exists()  # it really died before the end
    rc = subprocess.run(
        [sys.executable, "-m", "es_ray.run", "--resume", str(killed), *joining(ray_local)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert rc.returncode == 0, rc.stderr
    assert "resumed from checkpoint" in rc.stdout
    assert_same_theta(killed, uninterrupted(load_config(killed / "config.yaml")))


@pytest.mark.slow
@pytest.mark.parametrize("signum,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupt_checkpoints_says_how_to_resume_and_resumes_exactly(ray_local, uninterrupted, tmp_path, signum, code):
    """SIGINT / SIGTERM to `python -m es_ray.run`: a checkpoint of the last finished generation
    (no periodic ones here), one line naming --resume, exit 128 + signal, no Ray process left;
    the resumed run ends on the θ of an uninterrupted one."""
    sets = [
        "stop.generations=15",
        "env.max_episode_steps=200",
        "optimizer.lam=12",
        "workers.num=1",
        "noise.size=1000000",
        "stop.eval_return=null",
        "checkpoint.every=null",
        "eval.episodes=1",
        "policy.hidden=[8]",
        "eval.num_cpus=0",
    ]
    run = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "es_ray.run", "--out", str(run), *[a for s in sets for a in ("--set", s)]],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        cwd=ROOT,
    )
    try:
        deadline = time.time() + 120
        metrics = run / "metrics.jsonl"
        while not metrics.exists() or len(metrics.read_text().splitlines()) < 3:
            ended = proc.poll() is not None
            assert time.time() < deadline and not ended, "the run never reached generation 3: " + (
                proc.stderr.read()[-3000:] if ended else "timed out"
            )
            time.sleep(0.02)
        os.kill(proc.pid, signum)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == code, stderr
    assert stderr.strip().splitlines()[-1].endswith(f"continue with: python -m es_ray.run --resume {run}"), stderr
    deadline = time.time() + 30  # ray.shutdown() has returned; its processes may take a moment to exit
    while session_pids(proc.pid):
        assert time.time() < deadline, f"Ray processes left behind: {session_pids(proc.pid)}"
        time.sleep(0.1)
    assert not (run / "theta.npy").exists()
    finished = len(metrics.read_text().splitlines())
    assert [p.name for p in ckpt.list_checkpoints(run)] == [f"gen_{finished:06d}"]
    rc = subprocess.run(
        [sys.executable, "-m", "es_ray.run", "--resume", str(run), *joining(ray_local)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert rc.returncode == 0 and f"resumed from checkpoint gen_{finished:06d}" in rc.stdout, rc.stderr
    assert_same_theta(run, uninterrupted(load_config(run / "config.yaml")))


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_that_ray_wraps_while_it_deserialises_is_still_an_interrupt(
    kept_actors, tmp_path, monkeypatch, signum
):
    """The signal handler raises Interrupted in the main thread; arriving while Ray deserialises
    a reply there, it reaches run_training wrapped in RaySystemError (seen in CI: exit status 1
    instead of 130). It is still the interrupt: a checkpoint line to resume from, its exit code."""
    import ray

    from es_ray.runtime import launch

    config = small_cartpole("canonical", 2, 3)
    real_drive = launch.drive

    def drive_then_signal(driver, *args):
        real_drive(driver, *args)  # the run's generations, checkpointed
        raise ray.exceptions.RaySystemError(launch.Interrupted(signum), "Traceback: … raise Interrupted(signum)")

    monkeypatch.setattr(launch, "drive", drive_then_signal)
    with pytest.raises(launch.Interrupted) as stop:
        launch.run_training(config, tmp_path / "run", echo=quiet, actors=kept_actors)
    assert stop.value.exit_code == 128 + signum
    assert "--resume" in stop.value.resume_line and "gen_000003" in stop.value.resume_line


def test_a_run_stopped_while_it_started_resumes_from_generation_0(tmp_path):
    """Its directory holds config.yaml (run_training writes it first, before any actor starts) and maybe rows, no
    checkpoint: `--resume` begins again from generation 0, its rows so far dropped; a directory
    that holds only a config is still a fresh `--out`."""
    from es_ray.api import check_out_dir, prepare_run
    from es_ray.runs.rundir import RunDir

    fresh = prepare_run(overrides=["stop.generations=2"], out=tmp_path / "run", echo=quiet)
    assert not fresh.from_checkpoint
    RunDir(tmp_path / "run").write_config(fresh.config)  # as run_training does first, before any actor starts
    check_out_dir(tmp_path / "run")  # only its config: not refused
    RunDir(tmp_path / "run").append_metrics({"generation": 0})
    lines = []
    again = prepare_run(resume=tmp_path / "run", echo=lines.append)
    assert not again.from_checkpoint and any("starts from generation 0" in line for line in lines)
    assert RunDir(tmp_path / "run").read_metrics() == []
    assert again.config == fresh.config


@pytest.mark.slow
def test_a_short_kill_point_sweep_resumes_every_kill_on_the_uninterrupted_theta(tmp_path):
    """benchmarks/kill_sweep.py at its smallest: one SIGINT and one SIGKILL (of the process
    group) at random moments, for a local run directory and one on moto_server, with a process
    spinning on the CPUs; each resumed from another working directory ends on the reference θ."""
    out = tmp_path / "sweep.json"
    rc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "kill_sweep.py"), "--kills", "1", "--generations", "6"]
        + ["--seed", "3", "--budget-s", "900", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=1200,
        cwd=tmp_path,
    )
    assert rc.returncode == 0, rc.stdout[-3000:] + rc.stderr[-3000:]
    outcomes = json.loads(out.read_text())["outcomes"]
    assert len(outcomes) == 4 and all(o["result"] in ("equal", "no run directory yet") for o in outcomes), outcomes
