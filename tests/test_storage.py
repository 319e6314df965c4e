"""Run directories on object storage (es_ray.runs.storage), against a real S3 server: moto's,
started here on 127.0.0.1 and stopped after.

Without Ray: the mirror uploads a run directory and `pull` brings it back; a checkpoint cut off
mid-upload (no manifest) or damaged (a file that does not match its manifest) is passed over for
the newest good one; a pruned checkpoint goes from the store too; bad input (an unknown scheme,
a bucket that does not exist, no credentials, a URI that is not empty) is one `error:` line
before anything is written. With Ray (slow): `python -m es_ray.run --out s3://…` interrupted
with SIGINT, resumed from the URI alone in another working directory and staging directory,
ends on the θ of an uninterrupted local run.
"""

import io
import os
import signal
import socket
import subprocess
import sys
import time
from contextlib import redirect_stderr
from pathlib import Path

import numpy as np
import pytest

from es_ray.config import dump_yaml, load_config
from es_ray.runs import checkpoint as ckpt
from es_ray.runs.storage import Mirror, RemoteDir, open_remote, pull

ROOT = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def s3_server(tmp_path_factory):
    """moto's S3 server on 127.0.0.1, and the environment that points boto3 and pyarrow at it."""
    port = _free_port()
    log = open(tmp_path_factory.mktemp("moto") / "server.log", "w")
    server = subprocess.Popen(
        [sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)], stdout=log, stderr=subprocess.STDOUT
    )
    env = {
        "AWS_ACCESS_KEY_ID": "testing",
        "AWS_SECRET_ACCESS_KEY": "testing",
        "AWS_ENDPOINT_URL": f"http://127.0.0.1:{port}",
        "AWS_REGION": "us-east-1",
        "AWS_EC2_METADATA_DISABLED": "true",
    }
    deadline = time.time() + 60
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            break
        except OSError:
            assert server.poll() is None and time.time() < deadline, "moto_server did not start"
            time.sleep(0.1)
    try:
        yield env
    finally:
        server.terminate()
        server.wait(timeout=30)
        log.close()


@pytest.fixture
def s3(s3_server, monkeypatch, tmp_path):
    """The server's environment in this process, a staging root of this test's, and a new bucket."""
    from pyarrow import fs as pafs

    for key, value in s3_server.items():
        monkeypatch.setenv(key, value)
    monkeypatch.setenv("ES_RAY_STAGING", str(tmp_path / "staging"))
    bucket = f"b{time.time_ns()}"
    pafs.S3FileSystem(
        endpoint_override=s3_server["AWS_ENDPOINT_URL"], region="us-east-1", allow_bucket_creation=True
    ).create_dir(bucket)
    return bucket


def _checkpoint(generation: int, theta: np.ndarray) -> ckpt.Checkpoint:
    config = load_config(None, ["objective.function=sphere", "objective.dim=5"])
    return ckpt.Checkpoint(generation, 10 * generation, generation, 1.0, theta, {"step": generation}, {}, config)


def _a_run(path: Path, generations=(1, 2)) -> Path:
    path.mkdir(parents=True)
    (path / "config.yaml").write_text("name: test\n")
    (path / "metrics.jsonl").write_text("".join(f'{{"generation": {g}}}\n' for g in range(max(generations))))
    for g in generations:
        ckpt.save(path, _checkpoint(g, np.full(5, g, dtype=np.float32)))
    return path


def test_the_mirror_uploads_a_run_and_pull_brings_it_back(s3, tmp_path):
    remote = open_remote(f"s3://{s3}/runs/one")
    local = _a_run(tmp_path / "local")
    Mirror(remote, local).sync()
    assert set(remote.files()) >= {"config.yaml", "metrics.jsonl", "checkpoints/gen_000002/manifest.json"}
    back = tmp_path / "back"
    pulled = pull(remote, back)
    assert sorted(pulled) == ["gen_000001", "gen_000002"]
    for path in local.rglob("*"):
        if path.is_file():
            assert (back / path.relative_to(local)).read_bytes() == path.read_bytes(), path
    assert ckpt.latest_valid(back).generation == 2

    # a checkpoint pruned here (checkpoint.keep) goes from the store too
    ckpt.prune(local, 1)
    Mirror(remote, local, pulled).sync()
    assert not any(rel.startswith("checkpoints/gen_000001/") for rel in remote.files())


def test_a_checkpoint_cut_off_mid_upload_or_damaged_is_skipped_for_the_last_good_one(s3, tmp_path, monkeypatch):
    remote = open_remote(f"s3://{s3}/runs/cut")
    local = _a_run(tmp_path / "local", generations=(1,))
    mirror = Mirror(remote, local)
    mirror.sync()
    ckpt.save(local, _checkpoint(2, np.full(5, 2, dtype=np.float32)))

    upload = RemoteDir.upload

    def cut_off(self, path, rel, upto=None):  # the connection drops after the checkpoint's first file
        upload(self, path, rel, upto)
        if rel.startswith("checkpoints/gen_000002/"):
            raise OSError("connection reset by peer")

    monkeypatch.setattr(RemoteDir, "upload", cut_off)
    warnings = []
    assert not Mirror(remote, local, {"gen_000001": "?"}, warn=warnings.append).try_sync()
    assert len(warnings) == 1 and "training goes on" in warnings[0], warnings
    monkeypatch.setattr(RemoteDir, "upload", upload)
    assert any(rel.startswith("checkpoints/gen_000002/") for rel in remote.files())  # a part arrived
    assert "checkpoints/gen_000002/manifest.json" not in remote.files()

    said = []
    pull(remote, tmp_path / "back", warn=said.append)
    assert [p.name for p in ckpt.list_checkpoints(tmp_path / "back")] == ["gen_000001"]
    assert len(said) == 1 and "gen_000002" in said[0] and "no manifest.json" in said[0], said

    # whole this time, then one of its files damaged in the store: the loader passes over it
    mirror.sync()
    theta_rel = "checkpoints/gen_000002/theta.npy"
    with remote.fs.open_output_stream(remote.join(theta_rel)) as f:
        f.write(remote.read_bytes(theta_rel)[:-8])
    skipped = []
    pull(remote, tmp_path / "again")
    assert ckpt.latest_valid(tmp_path / "again", warn=skipped.append).generation == 1
    assert len(skipped) == 1 and "checksum mismatch" in skipped[0], skipped


def _cli_error(argv) -> str:
    from es_ray.commands.train import main

    err = io.StringIO()
    with redirect_stderr(err):
        assert main(argv) == 2
    lines = err.getvalue().strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err.getvalue()
    return lines[0]


@pytest.mark.parametrize(
    "uri,expected",
    [
        ("nosuchscheme://bucket/run", "no filesystem knows the scheme nosuchscheme://"),
        ("s3://no-such-bucket/run", "the bucket 'no-such-bucket' does not exist"),
        ("s3://", "names no bucket"),
    ],
)
def test_a_bad_uri_is_one_error_line_and_nothing_is_written(s3, tmp_path, uri, expected):
    line = _cli_error(["--out", uri, "--set", "stop.generations=1"])
    assert line.startswith("error: --out: ") and expected in line, line
    assert not (tmp_path / "staging").exists()


def test_no_credentials_is_one_error_line(s3, tmp_path, monkeypatch):
    for key in ("AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY", "AWS_PROFILE", "AWS_SESSION_TOKEN"):
        monkeypatch.delenv(key, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.aws either
    monkeypatch.setenv("AWS_SHARED_CREDENTIALS_FILE", str(tmp_path / "none"))
    monkeypatch.setenv("AWS_CONFIG_FILE", str(tmp_path / "none"))
    line = _cli_error(["--out", f"s3://{s3}/run"])
    assert "no AWS credentials found" in line and "AWS_ACCESS_KEY_ID" in line, line
    assert not (tmp_path / "staging").exists()


def test_a_uri_that_holds_files_is_refused_and_left_as_it_was(s3, tmp_path):
    remote = open_remote(f"s3://{s3}/taken")
    Mirror(remote, _a_run(tmp_path / "local", generations=(1,))).sync()
    before = remote.files()
    line = _cli_error(["--out", f"s3://{s3}/taken"])
    assert "is not empty" in line, line
    assert remote.files() == before
    line = _cli_error(["--resume", f"s3://{s3}/nothing-here"])
    assert "holds no config.yaml" in line, line


@pytest.mark.slow
def test_a_run_on_s3_interrupted_and_resumed_from_the_uri_elsewhere_ends_on_an_uninterrupted_theta(s3, tmp_path):
    """`--out s3://…`, SIGINT after 3 generations (its checkpoint uploaded before it exits), then
    `--resume s3://…` from another working directory and staging root: θ at the URI is that of
    an uninterrupted local run."""
    sets = [
        "stop.generations=8",
        "env.max_episode_steps=200",
        "optimizer.lam=12",
        "workers.num=1",
        "noise.size=1000000",
        "stop.eval_return=null",
        "stop.time_s=null",  # a wall-clock budget stops a loaded machine's run sooner: θ would differ
        "checkpoint.every=null",
        "eval.episodes=0",
        "policy.hidden=[8]",
    ]
    args = [a for s in sets for a in ("--set", s)]
    uri = f"s3://{s3}/runs/interrupted"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}  # each progress line as it is printed
    proc = subprocess.Popen(
        [sys.executable, "-m", "es_ray.run", "--out", uri, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        cwd=ROOT,
        env=env,
    )
    try:
        rows = 0
        deadline = time.time() + 180
        for line in proc.stdout:
            rows += line.startswith("gen ")
            if rows == 3:
                break
            assert time.time() < deadline, "the run never reached generation 3"
        assert rows == 3, proc.stderr.read()[-3000:]
        os.kill(proc.pid, signal.SIGINT)
        _, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    assert stderr.strip().splitlines()[-1].endswith(f"continue with: python -m es_ray.run --resume {uri}"), stderr
    remote = open_remote(uri)
    assert any(rel.endswith("manifest.json") for rel in remote.files())  # the interrupt's checkpoint is there

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    rc = subprocess.run(
        [sys.executable, "-m", "es_ray.run", "--resume", uri],
        cwd=elsewhere,
        env={**env, "ES_RAY_STAGING": str(tmp_path / "other-staging"), "PYTHONPATH": str(ROOT)},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert rc.returncode == 0 and "resumed from checkpoint" in rc.stdout, rc.stderr
    resumed = np.load(io.BytesIO(remote.read_bytes("theta.npy")), allow_pickle=False)

    local = tmp_path / "uninterrupted"
    rc = subprocess.run(
        [sys.executable, "-m", "es_ray.run", "--out", str(local), *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert rc.returncode == 0, rc.stderr
    assert resumed.tobytes() == np.load(local / "theta.npy").tobytes()


def test_a_local_copy_left_ahead_of_its_uri_is_uploaded_by_the_resume_itself(s3, tmp_path):
    """A run killed (SIGKILL) before its mirror uploaded its newest checkpoint leaves its local
    copy ahead of the URI, without the uploaded mark: `--resume URI` reconciles it (the newer
    checkpoint of the two wins, what the URI lacks goes up) instead of asking for a sync by hand."""
    from es_ray.api import prepare_run
    from es_ray.runs.storage import UPLOADED, staging_dir

    uri = f"s3://{s3}/runs/killed"
    remote = open_remote(uri)
    local = staging_dir(uri)
    _a_run(local, generations=(1,))
    (local / "config.yaml").write_text(dump_yaml(load_config(None, ["objective.function=sphere", "objective.dim=5"])))
    Mirror(remote, local).sync()  # the URI has generation 1
    ckpt.save(local, _checkpoint(2, np.full(5, 2, dtype=np.float32)))  # then the run wrote 2 and was killed
    assert not (local / UPLOADED).exists()
    lines = []
    prepared = prepare_run(resume=uri, echo=lines.append)
    assert any("uploading checkpoint gen_000002" in line for line in lines), lines
    assert "checkpoints/gen_000002/manifest.json" in remote.files()
    assert prepared.from_checkpoint and ckpt.latest_valid(prepared.run_dir).generation == 2

    # the URI ahead of the copy: the copy goes, the URI's checkpoint is resumed
    Mirror(remote, local).sync()
    ckpt.save(local, _checkpoint(3, np.full(5, 3, dtype=np.float32)))
    Mirror(remote, local).sync()  # the URI has 3
    import shutil

    shutil.rmtree(local / "checkpoints" / "gen_000003")
    (local / UPLOADED).unlink(missing_ok=True)
    lines.clear()
    prepared = prepare_run(resume=uri, echo=lines.append)
    assert any("not ahead" in line for line in lines) and ckpt.latest_valid(prepared.run_dir).generation == 3
