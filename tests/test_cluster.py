"""Scaling out: cluster files, a multi-node run that loses a node, and a Ray Tune grid."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from es_ray.config import ConfigError, load_config
from tests.helpers import assert_same_theta, quiet

ROOT = Path(__file__).resolve().parents[1]
PAPER_CPUS = 400  # 399 training workers + 1 evaluation worker


@pytest.mark.unit
@pytest.mark.parametrize("name", ["cluster.yaml", "gcp.yaml"])
def test_cluster_file_is_valid_and_fits_the_paper_layout(name):
    from ray.autoscaler._private.util import fillout_defaults, validate_config

    config = yaml.safe_load((ROOT / "cluster" / name).read_text())
    validate_config(fillout_defaults(config))  # Ray's own autoscaler schema and checks
    types = config["available_node_types"]
    assert config["head_node_type"] in types
    workers = {k: v for k, v in types.items() if k != config["head_node_type"]}
    assert workers, "no worker node type"
    capacity = types[config["head_node_type"]]["resources"]["CPU"]
    for t in types.values():
        assert {"resources", "node_config", "min_workers", "max_workers"} <= set(t)
        assert 0 <= t["min_workers"] <= t["max_workers"]
    capacity += sum(t["max_workers"] * t["resources"]["CPU"] for t in workers.values())
    assert capacity >= PAPER_CPUS
    assert sum(t["max_workers"] for t in workers.values()) <= config["max_workers"]
    assert config["provider"]["type"] == ("aws" if name == "cluster.yaml" else "gcp")
    # es_ray is installed on every node from this repository
    assert "." in config["file_mounts"].values()
    assert any("pip install -e ~/es_ray" in c for c in config["setup_commands"])
    assert any("torch" in c and "cpu" in c for c in config["setup_commands"])
    # the dashboard is bound to loopback only, never to a public interface
    head = " ".join(config["head_start_ray_commands"])
    assert "--dashboard-host=127.0.0.1" in head and "0.0.0.0" not in head
    # token authentication on every node, the token mounted from the user's machine, never from here
    for commands in (config["head_start_ray_commands"], config["worker_start_ray_commands"]):
        assert all("RAY_AUTH_MODE=token" in c for c in commands if "ray start" in c)
    assert config["file_mounts"]["~/.ray/auth_token"] == "~/.ray/auth_token"
    assert not any("RAY_AUTH_TOKEN=" in c for c in config["setup_commands"])


@pytest.mark.unit
def test_paper_configs_fill_the_cluster():
    paths = sorted((ROOT / "configs" / "paper").glob("*.yaml"))
    assert len([p for p in paths if p.stem.endswith("_ga")]) == 8
    for path in paths:
        c = load_config(path)
        assert c.env.max_episode_steps == 25_000 and c.env.noop_max == 30
        assert c.workers.num + c.eval.num_cpus == PAPER_CPUS
        if c.optimizer.name == "ga":  # Such et al. 2017's Atari setting (uber-research's ga_atari_config.json)
            o = c.optimizer.params
            assert (o.lam, o.truncation, o.sigma, o.validate, o.validation_episodes) == (1000, 20, 0.002, 10, 30)
            assert c.stop.frames == 10**9 and c.stop.time_s is None
            continue
        assert c.optimizer.params.lam == 798
        assert c.stop.time_s == 10 * 3600  # the paper's "5 hours": 10 h on 400 CPUs, 2 offspring each
        assert c.checkpoint.mark_time_s == 2 * 3600 and c.checkpoint.mark_frames == 10**9  # its "1 hour"
        if c.optimizer.name == "canonical":
            assert c.optimizer.params.mu == 50


# The three tests that stop the test run's Ray (no_ray: each starts a cluster of its own) stand
# together, so that a test process that runs them in turn restarts its Ray once, not three times.
@pytest.mark.slow
def test_multi_node_run_survives_a_lost_node(no_ray, tmp_path):
    """`python -m es_ray.run --address` joins a 3-node cluster; one node is removed mid-run."""
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    doomed = cluster.add_node(num_cpus=2)
    cluster.add_node(num_cpus=2)
    try:
        cluster.wait_for_nodes()
        lam, generations = 16, 12
        sets = [
            "env.id=es_ray/Slow-v0",
            f"optimizer.lam={lam}",
            "optimizer.mu=4",
            "workers.num=4",
            "workers.chunk_size=1",
            "noise.size=100000",
            "stop.eval_return=null",
            f"stop.generations={generations}",
            "eval.episodes=1",
            "policy.hidden=[4]",
        ]
        out = tmp_path / "run"
        cmd = [sys.executable, "-m", "es_ray.run", "--address", cluster.address, "--out", str(out)]
        proc = subprocess.Popen(
            cmd + [a for s in sets for a in ("--set", s)],
            cwd=ROOT,
            text=True,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
        )
        deadline = time.time() + 180
        while not (out / "metrics.jsonl").exists() or len((out / "metrics.jsonl").read_text().splitlines()) < 3:
            assert time.time() < deadline and proc.poll() is None, proc.stdout.read() if proc.poll() else ""
            time.sleep(0.05)
        info = json.loads((out / "run.json").read_text())
        cluster.remove_node(doomed)
        stdout, _ = proc.communicate(timeout=300)
        lines = stdout.splitlines()
        assert proc.returncode == 0 and any(line.startswith("stopped: generations") for line in lines), stdout[-3000:]
        nodes = {w["node_id"] for w in info["workers"]} | {info["eval_worker"]["node_id"]}
        assert len(nodes) == 3  # the five actors were spread over all three nodes
        assert doomed.node_id in nodes  # and the removed node did host some of them
        rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
        assert [r["generation"] for r in rows] == list(range(generations))
        assert all(r["episodes"] == lam for r in rows)  # every generation fully scored
        assert any("died" in line for line in lines), stdout[-3000:]
        assert info["ray_nodes"] == 3
    finally:
        cluster.shutdown()


@pytest.mark.slow
def test_joined_cluster_waits_for_cpus_and_goes_on_when_a_node_joins(no_ray, tmp_path, monkeypatch):
    """On a cluster joined with --address the run asks for more CPUs than there are: it says so,
    repeats what is pending, and goes on once a node with the missing CPU joins."""
    from ray.cluster_utils import Cluster

    from es_ray.runtime import resources
    from es_ray.runtime.launch import run_training as train

    monkeypatch.setattr(resources, "REPORT_S", 0.5)
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    try:
        lines, added = [], []

        def echo(line):
            lines.append(line)
            if line.startswith("waiting for") and not added:  # the event: the run says what it waits for
                added.append(cluster.add_node(num_cpus=1))

        config = load_config(
            None,
            [
                "workers.num=1",
                "eval.num_cpus=1",
                "eval.episodes=1",
                "optimizer.lam=8",
                "optimizer.mu=2",
                "noise.size=100000",
                "stop.generations=2",
                "stop.eval_return=null",
                "policy.hidden=[4]",
            ],
        )
        last = train(config, tmp_path / "run", address=cluster.address, echo=echo)
        assert last["stop"] == "generations" and added
        assert any(
            line.startswith("note: the job needs 2 CPUs") and "the cluster has 1 now" in line for line in lines
        ), lines
        waiting = [line for line in lines if line.startswith("waiting for")]
        assert waiting and all(
            line.endswith("of 2 workers to start: the job asks for 2 CPUs, the cluster has 1") for line in waiting[:1]
        ), lines
    finally:
        cluster.shutdown()


CLUSTER_PLUGIN = '''
"""A user's objective that exists only in this folder: no node imports it but through py_modules."""
import numpy as np


def value(params, seed):
    return -float(np.sum((params.astype(np.float64) - 0.5) ** 2))
'''


@pytest.mark.slow
def test_a_plugin_reaches_every_node_only_through_the_runtime_env(no_ray, tmp_path):
    """The objective's package is on no node's import path: without ray.runtime_env the config is
    refused before Ray; with py_modules naming it, a run on a two-node cluster trains with it on
    both nodes, as on one Ray started here, bit for bit."""
    import sys

    from ray.cluster_utils import Cluster

    import es_ray

    package = tmp_path / "user_code" / "cluster_plugin"
    package.mkdir(parents=True)
    (package / "__init__.py").write_text(CLUSTER_PLUGIN)
    sets = {
        "objective.function": "cluster_plugin:value",
        "objective.dim": 6,
        "optimizer.lam": 12,
        "optimizer.mu": 3,
        "noise.size": 100_000,
        "workers.num": 2,
        "workers.chunk_size": 1,
        "eval.episodes": 1,
        "eval.num_cpus": 0,
        "stop.eval_return": None,
        "stop.generations": 3,
    }
    with pytest.raises(ConfigError, match=r"^objective\.function: .*cannot import 'cluster_plugin'"):
        es_ray.train(overrides=sets, out=tmp_path / "none", echo=quiet)
    runtime_env = {"py_modules": [str(package)]}
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    try:
        cluster.add_node(num_cpus=1)
        run = es_ray.train(
            overrides=sets, out=tmp_path / "cluster", address=cluster.address, runtime_env=runtime_env, echo=quiet
        )
        info = json.loads((tmp_path / "cluster" / "run.json").read_text())
    finally:
        cluster.shutdown()
        sys.modules.pop("cluster_plugin", None)
    assert run.stop == "generations" and info["ray_nodes"] == 2
    assert len({w["node_id"] for w in info["workers"]}) == 2  # one worker on each node imported it
    assert run.config.ray.runtime_env == runtime_env  # saved with the run: a resume gets it too
    local = es_ray.train(overrides=sets, out=tmp_path / "local", runtime_env=runtime_env, echo=quiet)
    sys.modules.pop("cluster_plugin", None)
    assert_same_theta(local, run)


def test_tune_trial_larger_than_this_machine_is_an_error(ray_tmpdir):
    """Refused before Ray starts (a Ray that started would have made its folder in RAY_TMPDIR)."""
    cpus, ray_tmp = len(os.sched_getaffinity(0)), ray_tmpdir
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "es_ray.tune",
            "--config",
            str(ROOT / "configs/cartpole.yaml"),
            "--grid",
            "optimizer.mu=5,10",
            "--set",
            f"workers.num={cpus}",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
        env={**os.environ, "RAY_TMPDIR": str(ray_tmp)},
    )
    assert proc.returncode == 2, proc.stderr[-2000:]
    err = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert len(err) == 1 and f"needs {cpus + 1} CPUs" in err[0] and "per trial" in err[0], proc.stderr[-2000:]
    assert not ray_tmp.exists()


@pytest.mark.unit
def test_paper_mu_sweep_file():
    from es_ray.commands.tune import parse_args, read_sweep

    base, sets, grid, samples = read_sweep(parse_args(["--config", str(ROOT / "configs/tune/paper_mu.yaml")]))
    assert grid == {"optimizer.mu": [10, 20, 50, 100, 200, 400]} and samples == 3
    config = load_config(base, sets)
    assert config.optimizer.params.lam == 798 and config.optimizer.name == "canonical"


@pytest.mark.slow
def test_tune_grid_names_the_best_trial_and_resumes(ray_local, tmp_path):
    cmd = [
        sys.executable,
        "-m",
        "es_ray.tune",
        "--address",  # the test run's Ray: the sweep starts none of its own
        ray_local.get_runtime_context().gcs_address,
        "--config",
        str(ROOT / "configs/cartpole.yaml"),
        "--grid",
        "optimizer.mu=5,10",
        "--grid",
        "optimizer.sigma=0.05,0.1",
        "--set",
        "stop.generations=3",
        "--set",
        "stop.time_s=null",
        "--set",
        "noise.size=1000000",
        "--set",
        "workers.num=1",
        "--set",
        "eval.num_cpus=0",
        "--set",
        "checkpoint.every=1",
        "--out",
        str(tmp_path / "sweep"),
    ]
    env = {**os.environ, "RAY_DEDUP_LOGS": "0"}
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    table = [line for line in proc.stdout.splitlines() if line.startswith("| ") and "optimizer.mu" not in line]
    assert len(table) == 4 and all(line.rstrip().endswith("| done |") for line in table)
    best = [line for line in proc.stdout.splitlines() if line.startswith("best trial: ")]
    assert len(best) == 1 and "optimizer.mu" in best[0] and "optimizer.sigma" in best[0]
    runs = sorted((tmp_path / "sweep" / "runs").iterdir())
    assert len(runs) == 4
    for run in runs:
        rows = (run / "metrics.jsonl").read_text().splitlines()
        assert len(rows) == 3 and (run / "config.yaml").exists() and (run / "checkpoints").is_dir()
    mus = sorted(load_config(r / "config.yaml").optimizer.params.mu for r in runs)
    assert mus == [5, 5, 10, 10]
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    assert again.returncode == 0 and "resuming the sweep" in again.stdout
    assert [line for line in again.stdout.splitlines() if line.startswith("best trial: ")] == best


WORKER_PORTS = range(40000, 41000)  # the head's worker ports (--min/--max-worker-port)


def _free_port() -> int:
    """A free loopback port outside WORKER_PORTS: the kernel hands out ports from that range too,
    and `ray start` refuses a component port that lies inside the worker range."""
    import socket

    while True:
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            port = sock.getsockname()[1]
        if port not in WORKER_PORTS:
            return port


@pytest.mark.slow
def test_a_token_authenticated_cluster_takes_es_ray_with_the_token_and_refuses_everyone_else(tmp_path):
    """`ray start --head` with RAY_AUTH_MODE=token on loopback ports: es_ray's run and tune join
    it with the token; without it run and tune are one `error:` line each (exit 2), and a job
    submission to the dashboard and a Ray client connection are refused."""
    import json as json_
    import secrets
    import urllib.error
    import urllib.request
    import uuid

    import psutil

    token, marker = secrets.token_hex(32), uuid.uuid4().hex
    gcs, dashboard, client = _free_port(), _free_port(), _free_port()
    home = tmp_path / "head_home"
    home.mkdir()
    base = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    head_env = {
        **base,
        "HOME": str(home),
        "RAY_AUTH_MODE": "token",
        "RAY_AUTH_TOKEN": token,
        "ES_RAY_TEST_CASE": marker,
    }
    start = [sys.executable, "-m", "ray.scripts.scripts", "start", "--head", "--port", str(gcs), "--num-cpus", "2"]
    start += ["--node-ip-address", "127.0.0.1", "--dashboard-host", "127.0.0.1", "--dashboard-port", str(dashboard)]
    start += ["--ray-client-server-port", str(client), "--min-worker-port", str(WORKER_PORTS[0])]
    start += ["--max-worker-port", str(WORKER_PORTS[-1])]
    stranger_home = tmp_path / "stranger"
    stranger_home.mkdir()
    stranger = {**base, "HOME": str(stranger_home), "ES_RAY_TEST_CASE": marker}  # no token anywhere
    user = {**stranger, "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": token}
    small = ["workers.num=1", "eval.num_cpus=0", "eval.episodes=1", "noise.size=100000", "stop.generations=2"]
    small += ["stop.eval_return=null", "policy.hidden=[4]", "optimizer.lam=6", "optimizer.mu=2"]
    sets = [a for s in small for a in ("--set", s)]
    address = f"127.0.0.1:{gcs}"

    def command(args, env, timeout=180):
        return subprocess.run(args, capture_output=True, text=True, env=env, cwd=ROOT, timeout=timeout)

    try:
        started = command(start, head_env)
        assert started.returncode == 0, started.stderr[-2000:]
        run = command(
            [sys.executable, "-m", "es_ray.run", "--address", address, *sets, "--out", str(tmp_path / "r")], user
        )
        assert run.returncode == 0 and "stopped: generations" in run.stdout, run.stderr[-3000:]
        refused = command(
            [sys.executable, "-m", "es_ray.run", "--address", address, *sets, "--out", str(tmp_path / "x")], stranger
        )
        lines = [line for line in refused.stderr.splitlines() if line.strip()]
        assert refused.returncode == 2 and len(lines) == 1, refused.stderr[-3000:]
        assert lines[0].startswith(f"error: --address: the cluster at {address} refused this job: ")
        assert "Traceback" not in refused.stderr and not (tmp_path / "x").exists()
        tune = [sys.executable, "-m", "es_ray.tune", "--address", address, *sets, "--grid", "seed=3"]
        tuned = command([*tune, "--out", str(tmp_path / "sweep")], user, timeout=300)
        assert tuned.returncode == 0 and "best trial" in tuned.stdout.lower(), (
            tuned.stdout[-2000:] + tuned.stderr[-2000:]
        )
        untuned = command([*tune, "--out", str(tmp_path / "sweep2")], stranger)
        assert untuned.returncode == 2 and untuned.stderr.startswith("error: --address: the cluster at"), untuned.stderr
        # a job submitted over the dashboard's REST API without the token: refused, nothing runs
        body = json_.dumps({"entrypoint": f"touch {tmp_path / 'pwned'}"}).encode()
        request = urllib.request.Request(f"http://127.0.0.1:{dashboard}/api/jobs/", data=body, method="POST")
        request.add_header("Content-Type", "application/json")
        with pytest.raises(urllib.error.HTTPError) as http_error:
            urllib.request.urlopen(request, timeout=30)
        assert http_error.value.code in (401, 403)
        listed = urllib.request.Request(f"http://127.0.0.1:{dashboard}/api/jobs/")
        listed.add_header("Authorization", f"Bearer {token}")
        jobs = json_.loads(urllib.request.urlopen(listed, timeout=30).read())  # asked with the token
        assert [j for j in jobs if j["type"] == "SUBMISSION"] == [] and len(jobs) == 2  # es_ray's run and tune only
        # a Ray client connection without the token
        probe = "import ray\ntry:\n    ray.init('ray://127.0.0.1:%d')\n    print('JOINED')\nexcept Exception as e:\n"
        probe = probe % client + "    print('REFUSED', type(e).__name__)\n"
        clientside = command([sys.executable, "-c", probe], stranger, timeout=120)
        assert "REFUSED AuthenticationError" in clientside.stdout, clientside.stdout + clientside.stderr[-2000:]
        assert not (tmp_path / "pwned").exists()
    finally:  # end what this test started (never `ray stop`: it would stop every Ray of this user)
        for proc in psutil.process_iter():
            try:
                if proc.environ().get("ES_RAY_TEST_CASE") == marker:
                    proc.kill()
            except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
                continue
