"""The example plug-in package, examples/es_ray_plugin_example: installed with pip (into a folder
of its own), its entry points make `cem`, `tiny_mlp` and `shifted_rastrigin` valid names. Its
strategy trains its network on its environment and its objective, through `python -m es_ray.run`
and through `es_ray.train`, on 2 workers, bit-identical with 1 worker and after a resume."""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import es_ray
from tests.helpers import assert_same_theta, quiet

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "es_ray_plugin_example"

COMMON = [
    "optimizer.name=cem",
    "optimizer.lam=12",
    "noise.size=100000",
    "workers.chunk_size=1",
    "eval.episodes=1",
    "eval.num_cpus=0",
    "stop.eval_return=null",
    "checkpoint.every=1",
]
ON_ITS_ENV = [*COMMON, "policy.name=tiny_mlp", "policy.kwargs={hidden: 4}"]
ON_ITS_ENV += ["env.id=es_ray_plugin_example.envs:PluginCorridor-v0", "env.max_episode_steps=60"]
ON_ITS_OBJECTIVE = [*COMMON, "objective.function=shifted_rastrigin", "objective.dim=8", "objective.kwargs={noise: 0.1}"]


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """`pip install` of the example into a folder that is on no path until a test puts it there."""
    work = tmp_path_factory.mktemp("example")
    source = shutil.copytree(EXAMPLE, work / "source")  # pip builds in the source folder: not in the repository
    target = work / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--target", target, source],
        check=True,
        capture_output=True,
        timeout=300,
    )
    return target


def cli(args: list[str], site: Path, timeout: int = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run(
        [sys.executable, "-m", "es_ray.run", *args], capture_output=True, text=True, timeout=timeout, env=env, cwd=ROOT
    )


def sets(overrides: list[str]) -> list[str]:
    return [a for s in overrides for a in ("--set", s)]


def theta(run_dir: Path) -> bytes:
    return np.load(run_dir / "theta.npy").tobytes()


@pytest.mark.slow
def test_installed_names_through_the_command_line(installed, ray_local, tmp_path):
    """CEM + TinyMLP on the Corridor: 1 worker for 3 generations on the command's own Ray (which
    inherits PYTHONPATH), and 2 workers for 2 then resumed to 3 on the test run's Ray (joined with
    --address, the installed folder reaching its workers through --runtime-env, as on a cluster),
    end on the same θ; the help lists the installed names."""
    assert all(name in cli(["--help"], installed).stdout for name in ("cem", "tiny_mlp", "shifted_rastrigin"))
    one = cli([*sets([*ON_ITS_ENV, "workers.num=1", "stop.generations=3"]), "--out", str(tmp_path / "one")], installed)
    assert one.returncode == 0, one.stderr[-3000:]
    runtime_env = tmp_path / "runtime_env.yaml"
    runtime_env.write_text(f"env_vars: {{PYTHONPATH: {installed}}}\n")
    joined = ["--address", ray_local.get_runtime_context().gcs_address, "--runtime-env", str(runtime_env)]
    two_args = [*sets([*ON_ITS_ENV, "workers.num=2", "stop.generations=2"]), "--out", str(tmp_path / "two")]
    two = cli([*two_args, *joined], installed)
    assert two.returncode == 0, two.stderr[-3000:]
    resumed = cli(["--resume", str(tmp_path / "two"), "--set", "stop.generations=3", *joined], installed)
    assert resumed.returncode == 0 and "resumed from checkpoint gen_000002" in resumed.stdout, resumed.stderr[-3000:]
    assert theta(tmp_path / "one") == theta(tmp_path / "two")
    args = [*sets([*ON_ITS_OBJECTIVE, "workers.num=2", "stop.generations=3"]), "--out", str(tmp_path / "f")]
    objective = cli([*args, *joined], installed)
    assert objective.returncode == 0 and "stopped: generations after 3 generations" in objective.stdout
    assert np.load(tmp_path / "f" / "theta.npy").any()  # it moved from θ₀ = 0


@pytest.fixture
def ray_with_example(shared_ray, installed, monkeypatch):
    """A local Ray whose processes see the installed example (as a cluster would after `pip
    install` on every node); this process too, for the config's checks."""
    import ray

    shared_ray.stop()
    monkeypatch.syspath_prepend(str(installed))
    ray.init(
        address="local",
        num_cpus=4,
        include_dashboard=False,
        logging_level=logging.WARNING,
        runtime_env={"env_vars": {"PYTHONPATH": str(installed)}},
    )
    yield
    ray.shutdown()
    for name in [m for m in sys.modules if m.startswith("es_ray_plugin_example")]:
        del sys.modules[name]


@pytest.mark.slow
def test_installed_names_through_the_python_api(ray_with_example, installed, tmp_path):
    """The same through es_ray.train: the objective with 1 worker, and with 2 workers resumed,
    end on the same θ; CEM climbs; the network trains on the environment and plays outside."""
    with es_ray.KeptActors() as actors:  # the runs after the first on the same processes
        silent = {"echo": quiet, "actors": actors}
        first = [*ON_ITS_OBJECTIVE, "workers.num=1", "stop.generations=3"]
        one = es_ray.train(overrides=first, out=tmp_path / "a", **silent)
        two = [*ON_ITS_OBJECTIVE, "workers.num=2", "stop.generations=2"]
        es_ray.train(overrides=two, out=tmp_path / "b", **silent)
        resumed = es_ray.train(resume=tmp_path / "b", overrides=["stop.generations=3"], **silent)
        env_run = [*ON_ITS_ENV, "workers.num=2", "stop.generations=2"]
        on_env = es_ray.train(overrides=env_run, out=tmp_path / "e", **silent)
    assert_same_theta(one, resumed)
    assert type(resumed.config.optimizer.params).__name__ == "CEMParams"
    rows = one.metrics
    assert rows[-1]["train_max"] > rows[0]["train_min"] and all(r["failed"] == 0 for r in rows)
    assert on_env.stop == "generations" and es_ray.load_policy(on_env).network.module.__class__.__name__ == "TinyMLP"
    policy = es_ray.load_policy(on_env)
    obs, _ = policy.make_env().reset(seed=0)
    assert policy.act(obs) in (0, 1)


@pytest.mark.unit
def test_cem_update_follows_its_equations(monkeypatch):
    """One CEM generation against eqs. (1) and (2) written out: the elite's mean and variance."""
    monkeypatch.syspath_prepend(str(EXAMPLE))
    from es_ray_plugin_example.cem import CEM

    from es_ray.optimizers.noise import NoiseTable

    table = np.random.default_rng(0).standard_normal(5_000).astype(np.float32)
    noise = NoiseTable(table, 6)
    opt = CEM(np.ones(6, np.float32), noise, lam=10, sigma=0.5, elite_frac=0.3, extra_noise=0.01)
    offspring = opt.ask(np.random.default_rng(1))
    z = np.stack([1.0 + 0.5 * noise.get(p.index).astype(np.float64) for p in offspring])
    scores = -np.sum(z**2, axis=1)
    elite = z[np.argsort(-scores)[:3]]  # ⌈0.3 · 10⌉ = 3
    opt.tell(offspring, scores)
    np.testing.assert_allclose(opt.theta, elite.mean(axis=0), rtol=1e-6)
    np.testing.assert_allclose(opt.scale, np.sqrt(elite.var(axis=0) + 0.01), rtol=1e-6)
    for name in [m for m in sys.modules if m.startswith("es_ray_plugin_example")]:
        del sys.modules[name]
