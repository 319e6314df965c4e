"""Numeric fingerprints (es_ray.play.numerics): the same bits give the same fingerprint, another
kernel gives another one and names the part that differs, and a run on a cluster whose nodes
compute differently stops (or, if asked, warns and goes on)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from es_ray.config import load_config
from es_ray.play.numerics import Numerics, mismatch_line
from es_ray.play.protocol import WorkerInfo
from es_ray.play.rollout import Evaluator
from es_ray.runtime.pool import numerics_line

ROOT = Path(__file__).resolve().parents[1]
PONG = ["env.id=ALE/Pong-v5", "policy.name=nature"]


def numerics_of(sets: list[str]) -> Numerics:
    """The fingerprint a worker of this config computes (its evaluator's, as Worker.attach asks)."""
    evaluator = Evaluator(load_config(None, sets), None)
    try:
        return evaluator.numerics()
    finally:
        evaluator.close()


SCRIPT = """
import json, sys
sys.path.insert(0, {tests!r})
from test_numerics import numerics_of
print(json.dumps(dict(numerics_of({sets!r}).parts)))
"""


def parts_in_a_process(sets: list[str], **env) -> dict:
    """The fingerprint's parts in a fresh process with `env` added (the kernels are chosen as a
    library loads, so a variable has to be set before the process starts)."""
    code = SCRIPT.format(tests=str(ROOT / "tests"), sets=sets)
    out = subprocess.run(
        [sys.executable, "-c", code], env={**os.environ, **env}, capture_output=True, text=True, check=True, cwd=ROOT
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize(
    "sets,parts,other",
    [
        (["env.id=CartPole-v1"], ["numpy", "policy"], "policy.hidden=[32]"),
        (
            ["env.id=Pendulum-v1", "policy.obs_norm=true", "policy.hidden=[16]"],
            ["numpy", "policy"],
            "policy.hidden=[8]",
        ),
        (
            [*PONG, "optimizer.noise=lowrank", "workers.lockstep=3"],
            ["numpy", "policy", "lockstep"],
            "policy.init_std=0.1",
        ),
    ],
    ids=["cartpole", "pendulum_obs_norm", "pong_lockstep"],
)
def test_fingerprint_is_the_same_for_the_same_kernels_and_differs_between_policies(sets, parts, other):
    first = numerics_of(sets)
    assert [name for name, _ in first.parts] == parts
    assert numerics_of(sets) == first
    assert numerics_of([*sets, "seed=1"]) == first  # the probe's inputs are fixed, not the run's
    assert numerics_of([*sets, other]).differing(first) == parts[1:]  # another network: its parts


@pytest.mark.unit
def test_objective_fingerprint_is_numpys_alone():
    from es_ray.play.objective import ObjectiveEvaluator

    config = load_config(None, ["objective.function=sphere", "objective.dim=5"])
    numerics = ObjectiveEvaluator(config, None).numerics()
    assert [name for name, _ in numerics.parts] == ["numpy"]
    assert numerics.parts == numerics_of(["env.id=CartPole-v1"]).parts[:1]


def test_another_blas_kernel_changes_numpys_part_and_the_mlps():
    base = parts_in_a_process(["env.id=CartPole-v1", "policy.hidden=[64, 64]"])
    other = parts_in_a_process(["env.id=CartPole-v1", "policy.hidden=[64, 64]"], OPENBLAS_CORETYPE="Prescott")
    assert other["numpy"] != base["numpy"] and other["policy"] != base["policy"]


def test_another_onednn_isa_changes_the_nature_networks_part_alone():
    sets = [*PONG, "optimizer.noise=lowrank", "workers.lockstep=3"]
    base = parts_in_a_process(sets)
    other = parts_in_a_process(sets, ONEDNN_MAX_CPU_ISA="SSE41")
    assert other["numpy"] == base["numpy"]
    assert other["policy"] != base["policy"] and other["lockstep"] != base["lockstep"]


@pytest.mark.unit
def test_mismatch_line_names_the_nodes_the_workers_and_the_parts():
    a = Numerics((("numpy", "1" * 16), ("policy", "2" * 16)), "CPU A")
    b = Numerics((("numpy", "1" * 16), ("policy", "3" * 16)), "CPU B, ONEDNN_MAX_CPU_ISA=AVX2")
    infos = [WorkerInfo(0, "a" * 20, 1, a), WorkerInfo(1, "b" * 20, 2, b), WorkerInfo(2, "a" * 20, 3, a)]
    names = ["worker 0", "worker 1", "worker 2"]
    assert numerics_line(infos[::2], names[::2]) is None
    line = numerics_line(infos, names)
    assert line == (
        f"workers compute different numbers: node {'a' * 12} (worker 0, worker 2; CPU A) against "
        f"node {'b' * 12} (worker 1; CPU B, ONEDNN_MAX_CPU_ISA=AVX2) differ in policy"
    )
    assert mismatch_line([]) is None
    assert "\n" not in line
    record = infos[1].record()
    assert record["numerics"] == {"digest": b.digest, "parts": dict(b.parts), "machine": b.machine}
    assert json.loads(json.dumps(record)) == record


@pytest.mark.slow
def test_a_node_that_computes_differently_stops_the_run_or_with_the_key_off_is_named(no_ray, tmp_path, monkeypatch):
    """Two nodes of a cluster_utils cluster, the second started with another BLAS kernel: the run
    stops before its first generation with one line naming both nodes; with
    workers.require_identical_numerics false it trains on, with that line as a warning."""
    from ray.cluster_utils import Cluster

    from es_ray.runtime.launch import run_training as train
    from es_ray.runtime.pool import NumericsDiffer

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0, "include_dashboard": False})
    cluster.add_node(num_cpus=2)
    monkeypatch.setenv("OPENBLAS_CORETYPE", "Prescott")  # inherited by that node's raylet and its workers
    other = cluster.add_node(num_cpus=2)
    monkeypatch.undo()
    try:
        cluster.wait_for_nodes()
        sets = [
            "env.id=CartPole-v1",
            "policy.hidden=[64, 64]",
            "optimizer.lam=8",
            "optimizer.mu=2",
            "workers.num=4",
            "eval.episodes=0",
            "noise.size=100000",
            "stop.generations=2",
            "stop.eval_return=null",
        ]
        lines = []
        with pytest.raises(NumericsDiffer) as stopped:
            train(load_config(None, sets), tmp_path / "strict", address=cluster.address, echo=lines.append)
        message = str(stopped.value)
        assert message.startswith("workers compute different numbers: node ")
        assert other.node_id[:12] in message and "OPENBLAS_CORETYPE=Prescott" in message
        assert "differ in numpy, policy" in message and "workers.require_identical_numerics: false" in message
        assert not (tmp_path / "strict" / "metrics.jsonl").exists()  # stopped before any generation

        lines = []
        out = tmp_path / "lenient"
        config = load_config(None, [*sets, "workers.require_identical_numerics=false"])
        train(config, out, address=cluster.address, echo=lines.append)
        warning = next(line for line in lines if "workers compute different numbers" in line)
        assert "θ now depends on which node plays which offspring" in warning
        rows = (out / "metrics.jsonl").read_text().splitlines()
        assert len(rows) == 2
        info = json.loads((out / "run.json").read_text())
        digests = {w["node_id"]: w["numerics"]["digest"] for w in info["workers"]}
        assert len(digests) == 2 and len(set(digests.values())) == 2  # two nodes, two fingerprints
    finally:
        cluster.shutdown()


@pytest.mark.unit
def test_every_node_of_the_cluster_files_starts_ray_under_the_recipe():
    import yaml

    from es_ray.play.numerics import NUMERIC_VARIABLES

    lines = (ROOT / "cluster" / "numerics.env").read_text().splitlines()
    names = {line.split("=", 1)[0] for line in lines if line.strip() and not line.startswith("#")}
    assert names == {
        "ONEDNN_MAX_CPU_ISA",
        "ATEN_CPU_CAPABILITY",
        "MKL_CBWR",
        "OPENBLAS_CORETYPE",
        "NPY_DISABLE_CPU_FEATURES",
    }
    assert names <= set(NUMERIC_VARIABLES)  # so that a fingerprint's machine names each one set
    for name in ("cluster.yaml", "gcp.yaml"):
        config = yaml.safe_load((ROOT / "cluster" / name).read_text())
        for commands in (config["head_start_ray_commands"], config["worker_start_ray_commands"]):
            starts = [c for c in commands if "ray start" in c]
            assert starts and all(". ~/es_ray/cluster/numerics.env" in c.split("ray start")[0] for c in starts)


@pytest.mark.unit
def test_evaluate_says_in_one_line_that_its_workers_disagree(monkeypatch, capsys, tmp_path):
    """An evaluation pool checks its workers' fingerprints as a run's does (WorkerPool.start): the
    command prints the stop as one error line and exits 1, no traceback."""
    import es_ray.api
    from es_ray.commands import evaluate as command
    from es_ray.runtime.pool import NumericsDiffer

    line = "workers compute different numbers: node aaa (…) against node bbb (…) differ in policy"

    def disagree(*args, **kwargs):
        raise NumericsDiffer(line)

    monkeypatch.setattr(command, "load_source", lambda *args, **kwargs: None)
    monkeypatch.setattr(es_ray.api, "evaluate", disagree)
    assert command.main([str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: {line}"]


def test_a_torch_module_plugin_is_fingerprinted_by_its_own_outputs():
    """A policy plug-in (a torch.nn.Module, as Writing plug-ins shows) has outputs and a probe
    state without writing either: its fingerprint has a policy part, which a wider net changes."""
    sets = ["env.id=CartPole-v1", "policy.name=tests.user_plugins:TinyNet"]
    numerics = numerics_of(sets)
    assert [name for name, _ in numerics.parts] == ["numpy", "policy"]
    assert numerics_of([*sets, "policy.kwargs={hidden: 9}"]).differing(numerics) == ["policy"]
