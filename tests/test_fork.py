"""`python -m es_ray.run --fork`: a new run from another run's checkpoint, its lineage, and that
a fork without changes continues exactly as the source would have."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from es_ray.runs import checkpoint as ckpt
from es_ray.runs.fork import fork
from es_ray.runtime.launch import run_training as train
from tests.helpers import assert_same_theta, quiet, small_cartpole

QUIET = dict(echo=quiet)


def cartpole(generations: int, *extra: str):
    strategy = ["optimizer.name=openai", "optimizer.lam=12", "optimizer.sigma=0.02", "optimizer.lr=0.01"]
    return small_cartpole(strategy, 2, generations, *extra)


def written_run(root):
    """A run directory with one checkpoint (generation 1), written without Ray."""
    config = cartpole(2)
    theta = np.zeros(4 * 8 + 8 + 8 * 2 + 2, np.float32)
    state = {"theta": theta, "sigma": 0.02, "step_m": theta, "step_v": theta, "step_t": 1}
    ckpt.save(root, ckpt.Checkpoint(1, 100, 12, 1.0, theta, state, {"state": {"state": 1, "inc": 3}}, config))
    (root / "config.yaml").write_text((root / "checkpoints" / "gen_000001" / "config.yaml").read_text())
    return root


def run_refused(args: list[str], needle: str) -> None:
    """`python -m es_ray.run ARGS` exits 2 with one `error:` line that names `needle`."""
    proc = subprocess.run([sys.executable, "-m", "es_ray.run", *args], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], proc.stderr


def rows(run):
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def test_fork_without_changes_continues_exactly_and_with_changes_uses_them(kept_actors, tmp_path):
    full, parent = tmp_path / "full", tmp_path / "parent"
    train(cartpole(4), full, **QUIET, actors=kept_actors)
    train(cartpole(2), parent, **QUIET, actors=kept_actors)

    same = tmp_path / "same"
    config = fork(parent, ["stop.generations=4"], same)
    train(config, same, resume=True, **QUIET, actors=kept_actors)
    assert_same_theta(same, full)
    assert [r["generation"] for r in rows(same)] == [0, 1, 2, 3]
    assert rows(same)[:2] == rows(parent)  # the source's rows up to the fork

    changed = tmp_path / "changed"
    config = fork(parent, ["stop.generations=4", "optimizer.sigma=0.05"], changed)
    info = json.loads((changed / "run.json").read_text())
    origin = info["forked_from"]
    assert origin["generation"] == 2 and origin["checkpoint"] == "gen_000002"
    assert origin["run"] == str(parent.resolve())
    assert origin["changed"] == {"optimizer.sigma": [0.02, 0.05], "stop.generations": [2, 4]}
    assert info["lineage"] == [origin]
    assert ckpt.load(changed / "checkpoints" / "gen_000002").optimizer["sigma"] == 0.05
    train(config, changed, resume=True, **QUIET, actors=kept_actors)
    sigmas = [r["sigma"] for r in rows(changed)]
    assert sigmas == [0.02, 0.02, 0.05, 0.05]
    assert_same_theta(full, unlike=[changed])
    assert json.loads((changed / "run.json").read_text())["forked_from"] == origin  # kept by the resume

    grandchild = tmp_path / "grandchild"
    fork(changed / "checkpoints" / "gen_000003", ["optimizer.lr=0.02"], grandchild)
    lineage = json.loads((grandchild / "run.json").read_text())["lineage"]
    assert [step["generation"] for step in lineage] == [2, 3]
    assert lineage[1]["changed"] == {"optimizer.lr": [0.01, 0.02]}


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--set", "env.id=Acrobot-v1"], "env.id"),
        (["--set", "policy.hidden=[4]"], "policy.hidden"),
        (["--set", "optimizer.name=canonical"], "optimizer.name"),
        (["--set", "optimizer.sigma=-1"], "optimizer.sigma"),
    ],
)
def test_fork_refuses_what_would_change_the_meaning_of_theta(tmp_path, args, needle):
    source = written_run(tmp_path / "src")
    out = tmp_path / "new"
    run_refused(["--fork", str(source), *args, "--out", str(out)], needle)
    assert not out.exists()


@pytest.mark.parametrize(
    "args,needle",
    [
        (["--fork", "{missing}"], "--fork"),
        (["--fork", "{src}", "--resume", "{src}"], "--fork"),
        (["--fork", "{src}", "--config", "configs/cartpole.yaml"], "--fork"),
        (["--fork", "{src}", "--out", "{src}"], "--out"),
    ],
)
def test_fork_bad_arguments(tmp_path, args, needle):
    source = written_run(tmp_path / "src")
    subst = {"{missing}": str(tmp_path / "nothing"), "{src}": str(source)}
    run_refused([subst.get(a, a) for a in args], needle)


@pytest.mark.slow
def test_pbt_exploits_through_forks_and_writes_the_lineage(ray_local, tmp_path):
    """Two CartPole trials under Tune's PopulationBasedTraining: at generation 2 the worse one
    copies the better one's checkpoint as an es_ray fork with a perturbed σ."""
    import os

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "pbt"
    sets = ["stop.generations=4", "stop.time_s=null", "noise.size=1000000", "workers.num=1", "eval.num_cpus=0"]
    cmd = [sys.executable, "-m", "es_ray.tune", "--config", str(root / "configs/cartpole.yaml"), "--samples", "2"]
    cmd += [x for s in sets for x in ("--set", s)]
    cmd += ["--scheduler", "pbt", "--perturb", "optimizer.sigma", "--interval", "2", "--quantile", "0.5"]
    cmd += ["--out", str(out), "--address", ray_local.get_runtime_context().gcs_address]  # the test run's Ray
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900, env={**os.environ, "RAY_DEDUP_LOGS": "0"})
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    lineage = json.loads((out / "lineage.json").read_text())
    assert (out / "results.md").read_text().startswith("| trial |")
    forks = {name: steps for name, steps in lineage.items() if "-fork" in name}
    assert forks, lineage  # at least one exploit happened
    for name, steps in forks.items():
        origin = steps[-1]
        donor = Path(origin["run"])
        assert donor.parent == out / "runs" and donor.name != name.rsplit("-fork", 1)[0]
        assert "optimizer.sigma" in origin["changed"]  # explored: σ perturbed from the donor's
        fork_rows = rows(out / "runs" / name)
        assert fork_rows[: origin["generation"]] == rows(donor)[: origin["generation"]]
