"""Checkpoints, exact resume, fault tolerance, evaluation, comparison, plots and video."""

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
from tests.helpers import quiet, small_cartpole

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


def joining(ray):
    """`--address` of the test run's Ray, so that a resumed CLI run starts no Ray of its own."""
    return ["--address", ray.get_runtime_context().gcs_address]


def make_checkpoint(run, generation, theta):
    config = cartpole()
    return ckpt.save(
        run,
        ckpt.Checkpoint(
            generation,
            10 * generation,
            12 * generation,
            1.5,
            theta,
            {"theta": theta, "sigma": 0.1, "path": np.zeros_like(theta)},
            {"state": {"state": 1, "inc": 3}},
            config,
        ),
    )


@pytest.mark.unit
def test_checkpoint_round_trip_and_no_pickle(tmp_path):
    theta = np.arange(5, dtype=np.float32)
    path = make_checkpoint(tmp_path, 3, theta)
    assert path.name == "gen_000003"
    assert {p.suffix for p in path.iterdir()} <= {".npy", ".npz", ".json", ".yaml"}
    c = ckpt.load(path)
    assert c.generation == 3 and c.frames == 30 and c.theta.tobytes() == theta.tobytes()
    assert c.optimizer["sigma"] == 0.1 and c.rng_state == {"state": {"state": 1, "inc": 3}}
    assert c.config == cartpole()
    with np.load(path / "optimizer.npz", allow_pickle=False) as z:
        assert set(z.files) == {"theta", "sigma", "path"}


@pytest.mark.unit
def test_crash_during_save_leaves_previous_checkpoint_newest(tmp_path, monkeypatch):
    make_checkpoint(tmp_path, 1, np.ones(4, np.float32))

    def crash(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", crash)
    with pytest.raises(OSError):
        make_checkpoint(tmp_path, 2, np.full(4, 2, np.float32))
    assert [p.name for p in ckpt.list_checkpoints(tmp_path)] == ["gen_000001"]  # the half-written one is hidden
    assert ckpt.latest_valid(tmp_path).generation == 1


@pytest.mark.unit
def test_corrupt_checkpoint_is_reported_and_skipped(tmp_path):
    make_checkpoint(tmp_path, 1, np.ones(4, np.float32))
    newest = make_checkpoint(tmp_path, 2, np.full(4, 2, np.float32))
    data = bytearray((newest / "theta.npy").read_bytes())
    data[-1] ^= 0xFF
    (newest / "theta.npy").write_bytes(bytes(data))
    with pytest.raises(ckpt.CheckpointError, match="checksum"):
        ckpt.load(newest)
    warnings = []
    c = ckpt.latest_valid(tmp_path, warn=warnings.append)
    assert c.generation == 1 and c.theta.tolist() == [1, 1, 1, 1]
    assert len(warnings) == 1 and "gen_000002" in warnings[0] and "checksum" in warnings[0]
    (tmp_path / "checkpoints" / "gen_000001" / "state.json").write_text("{not json")
    assert ckpt.latest_valid(tmp_path, warn=warnings.append) is None


@pytest.mark.unit
def test_prune_keeps_newest_and_marked(tmp_path):
    for g in range(1, 6):
        make_checkpoint(tmp_path, g, np.ones(3, np.float32))
    state = tmp_path / "checkpoints" / "gen_000002" / "state.json"
    s = json.loads(state.read_text())
    s["mark"] = "1h/1B frames"
    state.write_text(json.dumps(s))
    ckpt.prune(tmp_path, 2)
    assert [p.name for p in ckpt.list_checkpoints(tmp_path)] == ["gen_000002", "gen_000004", "gen_000005"]


def test_stop_and_resume_is_bit_identical(kept_actors, tmp_path):
    silent = {**QUIET, "actors": kept_actors}
    full, part = tmp_path / "full", tmp_path / "part"
    train(cartpole("stop.generations=6", "optimizer.name=openai"), full, **silent)
    train(cartpole("stop.generations=3", "optimizer.name=openai"), part, **silent)
    train(cartpole("stop.generations=6", "optimizer.name=openai"), part, resume=True, **silent)
    assert np.load(full / "theta.npy").tobytes() == np.load(part / "theta.npy").tobytes()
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
    assert np.load(full / "theta.npy").tobytes() == np.load(part / "theta.npy").tobytes()
    assert len((part / "metrics.jsonl").read_text().splitlines()) == 6


@pytest.mark.parametrize("strategy", ["sep_cma_es", "snes"])
def test_per_coordinate_strategies_resume_bit_identically(kept_actors, tmp_path, strategy):
    silent = {**QUIET, "actors": kept_actors}
    full, part = tmp_path / "full", tmp_path / "part"
    train(cartpole("stop.generations=4", f"optimizer.name={strategy}"), full, **silent)
    train(cartpole("stop.generations=2", f"optimizer.name={strategy}"), part, **silent)
    train(cartpole("stop.generations=4", f"optimizer.name={strategy}"), part, resume=True, **silent)
    assert np.load(full / "theta.npy").tobytes() == np.load(part / "theta.npy").tobytes()
    rows = [json.loads(line) for line in (full / "metrics.jsonl").read_text().splitlines()]
    assert len({r["sigma"] for r in rows}) > 1  # the logged mean scale moves: the strategy adapts it


def session_pids(sid):
    out = subprocess.run(["ps", "-e", "-o", "pid=,sid="], capture_output=True, text=True).stdout
    return [int(p) for p, s in (line.split() for line in out.splitlines()) if int(s) == sid]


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
    assert np.load(killed / "theta.npy").tobytes() == uninterrupted(load_config(killed / "config.yaml")).tobytes()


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
    assert np.load(run / "theta.npy").tobytes() == uninterrupted(load_config(run / "config.yaml")).tobytes()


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


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _flip_one_byte(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))


DAMAGE = {  # what happens to a checkpoint on a real disk: a write cut short, a flipped bit, a lost file
    "truncated": lambda c: _truncate(c / "theta.npy"),
    "one byte flipped": lambda c: _flip_one_byte(c / "optimizer.npz"),
    "a file deleted": lambda c: (c / "theta.npy").unlink(),
}


def test_resume_falls_back_past_a_damaged_checkpoint(kept_actors, tmp_path):
    """Each damage to the newest checkpoint: --resume warns, names it, resumes from the older
    one and ends bit-identical to the uninterrupted run."""
    import shutil

    silent = {**QUIET, "actors": kept_actors}
    run = tmp_path / "run"
    train(cartpole("stop.generations=4"), run, **silent)
    straight = np.load(run / "theta.npy")  # the θ of the run as it first finished, uninterrupted
    for name, damage in DAMAGE.items():
        copy = tmp_path / name.replace(" ", "_")
        shutil.copytree(run, copy)
        newest = ckpt.list_checkpoints(copy)[-1]
        damage(newest)
        (copy / "theta.npy").unlink()  # written again by the resumed run
        lines = []
        train(cartpole("stop.generations=4"), copy, resume=True, echo=lines.append, actors=kept_actors)
        assert any("skipping corrupt checkpoint" in line and newest.name in line for line in lines), (name, lines)
        assert any("resumed from checkpoint gen_000003" in line for line in lines), name
        assert np.load(copy / "theta.npy").tobytes() == straight.tobytes(), name


def test_resume_with_every_checkpoint_damaged_is_one_error_before_ray(tmp_path):
    """No valid checkpoint left: `--resume` is one `error:` line naming each and why, exit 2,
    and no Ray started (decided before any actor)."""
    for g in (1, 2):
        make_checkpoint(tmp_path / "run", g, np.ones(4, np.float32))
    (tmp_path / "run" / "config.yaml").write_text((ROOT / "configs" / "cartpole.yaml").read_text())
    DAMAGE["truncated"](tmp_path / "run" / "checkpoints" / "gen_000002")
    DAMAGE["a file deleted"](tmp_path / "run" / "checkpoints" / "gen_000001")
    proc = subprocess.run(
        [sys.executable, "-m", "es_ray.run", "--resume", str(tmp_path / "run")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert lines[0].startswith("error: --resume: ") and "has no valid checkpoint" in lines[0]
    assert "gen_000002" in lines[0] and "gen_000001" in lines[0] and "Traceback" not in proc.stderr
    assert "Ray" not in proc.stdout + proc.stderr.replace("error: --resume", "")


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


@pytest.mark.slow
def test_evaluate_30_episodes(kept_actors, tmp_path, ray_tmpdir):
    from es_ray.commands import evaluate

    a, b = tmp_path / "a", tmp_path / "b"
    train(cartpole("stop.generations=2"), a, **QUIET, actors=kept_actors)
    train(cartpole("stop.generations=2", "seed=5"), b, **QUIET, actors=kept_actors)
    kept_actors.end()  # the evaluations below start workers of their own: all the CPUs free
    assert evaluate.main([str(a), "--out", str(tmp_path / "a.json")]) == 0
    result = json.loads((tmp_path / "a.json").read_text())
    assert len(result["returns"]) == 30 and len(result["lengths"]) == 30
    assert result["mean"] == pytest.approx(np.mean(result["returns"]))
    assert result["source"].endswith("theta.npy")
    assert result["max_episode_steps"] == load_config(a / "config.yaml").env.max_episode_steps  # the run's cap
    assert len(set(result["returns"])) > 1  # different no-op / start states per episode
    newest = ckpt.list_checkpoints(b)[-1]
    assert evaluate.main([str(newest), "--episodes", "30"]) == 0
    # the default output goes beside the run's files; the checkpoint stays as written
    assert json.loads((b / "evaluation_gen_000002_seed0.json").read_text())["source"].endswith("gen_000002")
    assert not list(newest.glob("*evaluation*")) and ckpt.load(newest).generation == 2
    # More --workers than the CPUs of the Ray it would start: one error line, exit 2, nothing
    # written, and no Ray started (it would have made its folder in RAY_TMPDIR)
    cpus, ray_tmp = len(os.sched_getaffinity(0)), ray_tmpdir
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "es_ray.evaluate",
            str(a),
            "--workers",
            str(cpus + 1),
            "--episodes",
            str(cpus + 1),
            "--out",
            str(tmp_path / "none.json"),
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
        env={**os.environ, "RAY_TMPDIR": str(ray_tmp)},
    )
    err = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and len(err) == 1, proc.stderr
    assert err[0].startswith(f"error: --workers: the job needs {cpus + 1} CPUs") and "--workers <=" in err[0]
    assert not (tmp_path / "none.json").exists() and not ray_tmp.exists()


def write_eval(path, returns):
    path.write_text(json.dumps({"env": "ALE/Pong-v5", "returns": list(returns)}))
    return str(path)


@pytest.mark.unit
def test_compare_prints_table_with_p_values(tmp_path, capsys):
    from scipy.stats import mannwhitneyu

    from es_ray.commands import compare

    rng = np.random.default_rng(0)
    a = rng.normal(10, 2, 30)
    b = rng.normal(14, 2, 30)
    c = rng.normal(10.1, 2, 30)
    files = [write_eval(tmp_path / f"{n}.json", x) for n, x in (("canonical", a), ("openai", b), ("other", c))]
    assert compare.main(files) == 0
    out = capsys.readouterr().out
    p_b = mannwhitneyu(b, a, alternative="two-sided").pvalue
    p_c = mannwhitneyu(c, a, alternative="two-sided").pvalue
    assert p_b < 0.05 < p_c
    assert f"{p_b:.3g} †" in out and f"{p_c:.3g} (" in out
    assert f"**{b.mean():.1f} ± {b.std():.1f}** †" in out
    assert "| env | canonical (n=30) | openai (n=30) | other (n=30) |" in out


@pytest.mark.unit
def test_compare_bad_input(tmp_path, capsys):
    from es_ray.commands import compare

    (tmp_path / "x.json").write_text("[]")
    assert compare.main([str(tmp_path / "x.json"), str(tmp_path / "x.json")]) == 2
    assert capsys.readouterr().err.startswith("error: ")


def write_suite(tmp_path):
    """3 runs of two algorithms on Pong and Qbert, and random play on each game."""
    rng = np.random.default_rng(1)
    files = {"a": [], "b": []}
    randoms = [
        write_eval_env(tmp_path / "random_pong.json", "ALE/Pong-v5", rng.normal(-20.5, 0.6, 30)),
        write_eval_env(tmp_path / "random_qbert.json", "ALE/Qbert-v5", rng.normal(160, 40, 30)),
    ]
    for k in range(3):
        for name, shift in (("a", 2.0), ("b", 0.0)):
            files[name].append(
                write_eval_env(
                    tmp_path / f"{name}_pong_{k}.json", "ALE/Pong-v5", rng.normal(-12 + 3 * k + shift, 2, 30)
                )
            )
            files[name].append(
                write_eval_env(
                    tmp_path / f"{name}_qbert_{k}.json", "ALE/Qbert-v5", rng.normal(600 + 200 * k + 300 * shift, 50, 30)
                )
            )
    return files, randoms


def suite_args(files, randoms):
    return ["--algorithm", "a", *files["a"], "--algorithm", "b", *files["b"], "--random", *randoms]


def write_eval_env(path, env, returns):
    path.write_text(json.dumps({"env": env, "returns": [float(x) for x in returns]}))
    return str(path)


@pytest.mark.unit
def test_compare_aggregates_runs_and_games_with_rliable(tmp_path, capsys):
    """IQM of human-normalised scores (random play from the --random files as 0) and the
    probability of improvement, against the definitions computed by hand."""
    import re

    from scipy.stats import trim_mean

    from es_ray.commands import compare

    files, randoms = write_suite(tmp_path)
    assert compare.main(suite_args(files, randoms) + ["--reps", "2000", "--reps-improvement", "200"]) == 0
    out = capsys.readouterr().out

    def scores(name):  # (runs, games), games in name order: Pong, Qbert
        low = {
            g: np.mean(json.loads((tmp_path / f"random_{g}.json").read_text())["returns"]) for g in ("pong", "qbert")
        }
        human = {"pong": 14.6, "qbert": 13455.0}
        return np.array(
            [
                [
                    (np.mean(json.loads((tmp_path / f"{name}_{g}_{k}.json").read_text())["returns"]) - low[g])
                    / (human[g] - low[g])
                    for g in ("pong", "qbert")
                ]
                for k in range(3)
            ]
        )

    a, b = scores("a"), scores("b")
    for name, m in (("a", a), ("b", b)):
        row = re.search(rf"^\| {name} \| (.*) \|$", out, re.M).group(1).split(" | ")
        point, lo, hi = map(float, re.match(r"(\S+) \[(\S+), (\S+)\]", row[1]).groups())  # the IQM column
        assert point == pytest.approx(trim_mean(m.ravel(), 0.25), abs=5e-4)
        assert lo <= point <= hi
        assert float(row[2].split()[0]) == pytest.approx(m.mean(), abs=5e-4)
    # P(a > b): per game, the share of run pairs where a's run beats b's, then the mean over games
    by_hand = np.mean([np.mean(a[:, g][:, None] > b[:, g][None, :]) for g in range(2)])
    point = float(re.search(r"^\| a over b \| (\S+) \|", out, re.M).group(1))
    assert point == pytest.approx(by_hand, abs=5e-4) and 0.5 < point < 1
    assert "| Pong | 1 |" in out and "| Qbert | 3 |" in out  # the paper's row-wise table too
    assert "Human-normalised scores ((score − random) / (human − random)) over 2 game(s)" in out
    # the peer comparison's reference is a reward threshold, and the report says so
    from es_ray.analysis import aggregate

    suite = aggregate.load_suite([["a", *files["a"]], ["b", *files["b"]]], randoms)
    text = aggregate.report(suite, 200, 100, seed=0, reference="threshold 3430")
    assert text.startswith("Normalised scores ((score − random) / (threshold 3430 − random)) over 2 game(s)")


@pytest.mark.unit
def test_compare_aggregate_bad_input(tmp_path, capsys):
    from es_ray.commands import compare

    files, randoms = write_suite(tmp_path)
    cases = [
        (["--algorithm", "a", *files["a"], "--algorithm", "b", *files["b"]], "--random: no random-play evaluation"),
        (
            ["--algorithm", "a", *files["a"], "--algorithm", "b", *files["b"][:-1], "--random", *randoms],
            "the same number of runs",
        ),
        (["--algorithm", "a", *files["a"], "--random", *randoms], "two or more --algorithm"),
    ]
    for args, needle in cases:
        assert compare.main(args) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error: ") and needle in err[0], err


@pytest.mark.unit
def test_plot_interval_estimates_png(tmp_path):
    from es_ray.commands import plot

    files, randoms = write_suite(tmp_path)
    out = tmp_path / "intervals.png"
    assert plot.main(suite_args(files, randoms) + ["--reps", "500", "--out", str(out)]) == 0
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def test_plot_writes_png(kept_actors, tmp_path):
    from es_ray.commands import plot

    run = tmp_path / "run"
    train(cartpole("stop.generations=3"), run, **QUIET, actors=kept_actors)
    assert plot.main([str(run), str(run), "--out", str(tmp_path / "curves.png")]) == 0
    data = (tmp_path / "curves.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


@pytest.mark.slow
def test_video_is_a_playable_colour_mp4(kept_actors, tmp_path):
    import cv2

    from es_ray.commands import evaluate

    run = tmp_path / "pong"
    train(
        load_config(
            ROOT / "configs/atari/pong.yaml",
            [
                "env.max_episode_steps=50",
                "optimizer.lam=2",
                "optimizer.mu=1",
                "stop.generations=1",
                "stop.time_s=null",
                "noise.size=3000000",
                "eval.episodes=1",
                "policy.reference_prob=0.3",
                "policy.reference_size=16",
            ],
        ),
        run,
        **QUIET,
        actors=kept_actors,  # workers that may have loaded torch for an earlier test's network
    )
    kept_actors.end()  # the evaluation below starts workers of its own: all the CPUs free
    assert (
        evaluate.main(
            [
                str(run),
                "--episodes",
                "2",
                "--max-steps",
                "60",
                "--video",
                str(tmp_path / "video"),
                "--out",
                str(tmp_path / "e.json"),
            ]
        )
        == 0
    )
    result = json.loads((tmp_path / "e.json").read_text())
    video = result["videos"][0]
    assert video["return"] == result["returns"][0] and video["steps"] == result["lengths"][0] == 60
    cap = cv2.VideoCapture(video["path"])
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame)
    cap.release()
    assert len(frames) == 61  # the reset frame and one per agent step
    assert frames[0].shape == (210, 160, 3)
    colour = frames[30].astype(int)
    assert np.abs(colour[..., 0] - colour[..., 2]).max() > 30  # a colour image, not grayscale
