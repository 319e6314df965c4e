"""Experiment tracking (the config's `tracking:`, es_ray.runs.tracking) against real trackers: an
`mlflow server` with a sqlite store started here on 127.0.0.1 (its runs read back with
MlflowClient), and W&B in offline mode (its run file read back).

`tracking:` without its extra is one error line. With Ray (slow): one MLflow run per es_ray
run, one `train_mean` point per generation, the config's keys as params, θ as an artifact; a
resumed run goes on in the same MLflow run; the server killed mid-run leaves the run to finish
with exit status 0 and every generation in metrics.jsonl; W&B offline writes one history row
per generation; each trial of a Tune sweep is an MLflow run of its own, its swept value a param.
"""

import io
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import time
import urllib.request
from contextlib import redirect_stderr
from pathlib import Path

import pytest

from es_ray.runtime.launch import run_training as train
from tests.helpers import quiet

ROOT = Path(__file__).resolve().parents[1]
SETS = {
    "objective.function": "sphere",
    "objective.dim": 6,
    "objective.theta0": 1.0,
    "optimizer.name": "canonical",
    "optimizer.lam": 8,
    "optimizer.mu": 2,
    "optimizer.sigma": 0.1,
    "noise.size": 100_000,
    "workers.num": 1,
    "eval.episodes": 0,
    "checkpoint.every": 1,
    "stop.eval_return": None,
}


def _sets(**more) -> list[str]:
    return [f"{k}={json.dumps(v)}" for k, v in {**SETS, **more}.items()]


def _config(**more):
    from es_ray.config import load_config

    return load_config(None, _sets(**more))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_mlflow(root: Path) -> tuple[subprocess.Popen, str]:
    """`mlflow server` on a sqlite store in `root`, on 127.0.0.1; (its process, its URI)."""
    port = _free_port()
    root.mkdir(parents=True, exist_ok=True)
    server = subprocess.Popen(
        [sys.executable, "-m", "mlflow", "server", "--host", "127.0.0.1", "--port", str(port)]
        + ["--backend-store-uri", f"sqlite:///{root / 'mlflow.db'}", "--artifacts-destination", str(root / "art")]
        + ["--workers", "1"],
        stdout=open(root / "server.log", "a"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    uri = f"http://127.0.0.1:{port}"
    deadline = time.time() + 120
    while True:
        try:
            with urllib.request.urlopen(f"{uri}/health", timeout=2) as r:
                if r.status == 200:
                    return server, uri
        except OSError:
            pass
        assert server.poll() is None, (root / "server.log").read_text()[-3000:]
        assert time.time() < deadline, "mlflow server did not answer in 120 s"
        time.sleep(0.5)


def stop(server: subprocess.Popen) -> None:
    if server.poll() is None:
        os.killpg(server.pid, signal.SIGKILL)  # the server and its workers: its own session
        server.wait(timeout=30)


@pytest.fixture(scope="module")
def mlflow_server(tmp_path_factory):
    server, uri = start_mlflow(tmp_path_factory.mktemp("mlflow"))
    try:
        yield uri
    finally:
        stop(server)


def test_tracking_without_its_extra_is_one_error_line(monkeypatch, tmp_path):
    from es_ray import extras
    from es_ray.commands.train import main

    real = extras._findable
    monkeypatch.setattr(extras, "_findable", lambda module: module not in ("mlflow", "wandb") and real(module))
    for key, value in (("tracking.mlflow.uri", "http://127.0.0.1:1"), ("tracking.wandb.project", "p")):
        err = io.StringIO()
        with redirect_stderr(err):
            assert (
                main(
                    ["--out", str(tmp_path / key), *sum((["--set", s] for s in _sets()), []), "--set", f"{key}={value}"]
                )
                == 2
            )
        lines = err.getvalue().strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"error: {key}: ") and "[tracking]" in lines[0], lines
        assert not (tmp_path / key).exists()


def test_a_tracker_is_opened_with_the_first_row_and_named_in_the_drivers_run_json(tmp_path, monkeypatch):
    """Startup may outlast the retry interval: the tracking thread wakes before the driver has
    written run.json, and must not name its run in a file the driver then overwrites. A driver
    restarted before its first checkpoint creates run.json again and keeps the name."""
    from es_ray.runs import tracking as tracking_module
    from es_ray.runs.rundir import RunDir

    monkeypatch.setenv("WANDB_SILENT", "true")
    monkeypatch.setattr(tracking_module, "RETRY_S", 0.02)
    config = _config(**{"tracking.wandb.project": "es-ray-test", "tracking.wandb.mode": "offline"})
    out = tmp_path / "run"
    out.mkdir()
    tracking = tracking_module.Tracking(config, out, str(out), warn=print)
    try:
        time.sleep(2.0)  # the thread has woken ~100 times with nothing to send (a W&B open takes ~0.6 s)
        assert not (out / "run.json").exists() and not (out / "wandb").exists()
        RunDir(out).create(config, {"config": "the driver's"})
        tracking.row({"generation": 0, "train_mean": 1.5})
        deadline = time.time() + 120
        while "tracking" not in json.loads((out / "run.json").read_text()):
            assert time.time() < deadline, "the tracker was not opened in 120 s"
            time.sleep(0.05)
        named = json.loads((out / "run.json").read_text())
        assert named["config"] == "the driver's" and set(named["tracking"]) == {"wandb"}
        RunDir(out).create(config, {"config": "the restarted driver's"})
        again = json.loads((out / "run.json").read_text())
        assert again == {"config": "the restarted driver's", "tracking": named["tracking"]}
    finally:
        tracking.close()
    run_id = named["tracking"]["wandb"]
    (file,) = (out / "wandb").glob(f"offline-run-*-{run_id}/run-{run_id}.wandb")
    assert [float(h["train_mean"]) for h in wandb_history(file)] == [1.5]


def _runs(uri: str, experiment: str):
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    found = client.get_experiment_by_name(experiment)
    return client, ([] if found is None else client.search_runs([found.experiment_id]))


@pytest.mark.slow
def test_one_mlflow_run_per_run_a_point_per_generation_and_a_resume_goes_on_in_it(mlflow_server, kept_actors, tmp_path):
    tracked = {"tracking.mlflow.uri": mlflow_server, "tracking.mlflow.experiment": "resume"}
    out = tmp_path / "run"
    train(_config(**tracked, **{"stop.generations": 3}), out, echo=quiet, actors=kept_actors)
    client, runs = _runs(mlflow_server, "resume")
    assert len(runs) == 1
    run = runs[0]
    assert json.loads((out / "run.json").read_text())["tracking"]["mlflow"] == run.info.run_id
    assert [m.step for m in client.get_metric_history(run.info.run_id, "train_mean")] == [0, 1, 2]
    assert run.data.params["optimizer.sigma"] == "0.1" and run.data.params["objective.function"] == "sphere"
    assert run.info.status == "FINISHED"
    assert "theta.npy" in {a.path for a in client.list_artifacts(run.info.run_id)}

    from es_ray.config import load_config

    resumed = load_config(out / "config.yaml", ["stop.generations=6"], saved=True)
    train(resumed, out, echo=quiet, actors=kept_actors, resume=True)
    client, runs = _runs(mlflow_server, "resume")
    assert len(runs) == 1 and runs[0].info.run_id == run.info.run_id  # the same MLflow run
    history = client.get_metric_history(run.info.run_id, "train_mean")
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert sorted({m.step for m in history}) == list(range(6)) == [r["generation"] for r in rows]
    assert {m.step: m.value for m in history} == {r["generation"]: r["train_mean"] for r in rows}


@pytest.mark.slow
def test_the_mlflow_server_killed_mid_run_leaves_the_run_to_finish(tmp_path):
    """The server is killed once the run has two generations: the run says so once, goes on,
    exits 0 with every generation in metrics.jsonl; the MLflow run has those sent before."""
    server, uri = start_mlflow(tmp_path / "mlflow")
    out = tmp_path / "run"
    sets = _sets(**{"tracking.mlflow.uri": uri, "tracking.mlflow.experiment": "killed", "stop.generations": 12})
    try:
        proc = subprocess.Popen(
            [sys.executable, "-m", "es_ray.run", "--out", str(out), *sum((["--set", s] for s in sets), [])],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            cwd=ROOT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},  # each progress line as it is printed
        )
        lines = []
        for line in proc.stdout:
            lines.append(line)
            if line.startswith("gen    2 "):
                stop(server)
        proc.wait(timeout=300)
    finally:
        stop(server)
        if proc.poll() is None:
            proc.kill()
    text = "".join(lines)
    assert proc.returncode == 0, text[-3000:]
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["generation"] for r in rows] == list(range(12))
    warned = [line for line in lines if line.startswith("warning: tracking.mlflow")]
    assert len(warned) == 1 and "training goes on" in warned[0], text[-3000:]


@pytest.mark.slow
def test_wandb_offline_writes_one_history_row_per_generation(kept_actors, tmp_path, monkeypatch):
    monkeypatch.setenv("WANDB_SILENT", "true")
    out = tmp_path / "run"
    config = _config(
        **{"tracking.wandb.project": "es-ray-test", "tracking.wandb.mode": "offline", "stop.generations": 4}
    )
    train(config, out, echo=quiet, actors=kept_actors)
    run_id = json.loads((out / "run.json").read_text())["tracking"]["wandb"]
    files = list((out / "wandb").glob(f"offline-run-*-{run_id}/run-{run_id}.wandb"))
    assert len(files) == 1, list((out / "wandb").rglob("*"))
    history = wandb_history(files[0])
    assert [int(h["_step"]) for h in history] == [0, 1, 2, 3]
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [float(h["train_mean"]) for h in history] == [r["train_mean"] for r in rows]
    (run,) = [r.run for r in wandb_records(files[0]) if r.WhichOneof("record_type") == "run"]
    config = {item.key: json.loads(item.value_json) for item in run.config.update}
    assert config["optimizer.sigma"] == 0.1 and config["objective.function"] == "sphere"


def wandb_records(path: Path) -> list:
    """The records of an offline W&B run file: wandb's LevelDB-style log (a 7-byte header, then
    32 KiB blocks of records, each a 7-byte header and a chunk, FULL or FIRST/MIDDLE/LAST), each
    record wandb's own protobuf `Record`."""
    from wandb.proto import wandb_internal_pb2

    data = path.read_bytes()
    assert data[:4] == b":W&B", data[:7]
    block, pos, records, parts = 32768, 7, [], b""
    while pos + 7 <= len(data):
        left = block - pos % block
        if left < 7:  # a block's tail too short for a header is padding
            pos += left
            continue
        _crc, length, kind = struct.unpack("<IHB", data[pos : pos + 7])
        if length == 0 and kind == 0:
            pos += left
            continue
        chunk, pos = data[pos + 7 : pos + 7 + length], pos + 7 + length
        if kind in (1, 4):  # FULL, LAST
            record = wandb_internal_pb2.Record()
            record.ParseFromString(parts + chunk)
            records.append(record)
            parts = b""
        else:  # FIRST, MIDDLE
            parts += chunk
    return records


def wandb_history(path: Path) -> list[dict]:
    return [
        {item.key or "/".join(item.nested_key): json.loads(item.value_json) for item in r.history.item}
        for r in wandb_records(path)
        if r.WhichOneof("record_type") == "history"
    ]


@pytest.mark.slow
def test_each_tune_trial_is_an_mlflow_run_of_its_own(mlflow_server, ray_local, tmp_path):
    tracked = {"tracking.mlflow.uri": mlflow_server, "tracking.mlflow.experiment": "sweep"}
    sets = _sets(**tracked, **{"stop.generations": 2, "eval.episodes": 1, "eval.num_cpus": 0})
    args = [a for s in sets if not s.startswith("optimizer.sigma=") for a in ("--set", s)]
    proc = subprocess.run(
        [sys.executable, "-m", "es_ray.tune", "--address", ray_local.get_runtime_context().gcs_address, *args]
        + ["--grid", "optimizer.sigma=0.05,0.2", "--out", str(tmp_path / "sweep")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    client, runs = _runs(mlflow_server, "sweep")
    assert sorted(r.data.params["optimizer.sigma"] for r in runs) == ["0.05", "0.2"]
    for run in runs:
        assert [m.step for m in client.get_metric_history(run.info.run_id, "train_mean")] == [0, 1]
        assert "tune_trial" in run.data.tags
