"""Shared by the test modules: a small CartPole run that checkpoints every generation, as a
Config (`small_cartpole`) or as overrides for es_ray.train (`small_cartpole_overrides`); saved
configs edited as an older es_ray wrote them (`edit_saved_configs`)."""

from __future__ import annotations

import hashlib
import importlib.util
import json
from pathlib import Path

import yaml

from es_ray.config import load_config

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def small_cartpole(strategy: list[str], workers: int, generations: int, *extra: str):
    """`strategy` (optimizer.name first, then its keys) on CartPole: λ small, 200-step episodes,
    an 8-unit MLP, one evaluation episode, a checkpoint every generation, all kept."""
    return load_config(
        None,
        [
            *strategy,
            f"workers.num={workers}",
            "workers.chunk_size=1",
            "noise.size=1000000",
            f"stop.generations={generations}",
            "stop.eval_return=null",
            "eval.episodes=1",
            "policy.hidden=[8]",
            "env.max_episode_steps=200",
            "checkpoint.every=1",
            "checkpoint.keep=null",
            *extra,
        ],
    )


def small_cartpole_overrides(generations: int) -> dict:
    """configs/cartpole.yaml made small for es_ray.train: 2 workers, chunks of one, an 8-unit
    MLP, 100-step episodes, one evaluation episode sharing the CPUs, every checkpoint kept."""
    return {
        "workers.num": 2,
        "workers.chunk_size": 1,
        "noise.size": 200_000,
        "stop.generations": generations,
        "stop.eval_return": None,
        "eval.episodes": 1,
        "eval.num_cpus": 0,
        "policy.hidden": [8],
        "env.max_episode_steps": 100,
        "checkpoint.every": 1,
        "checkpoint.keep": None,
    }


def load_benchmark(name: str):
    """A script of benchmarks/ (not a package) as a module, for tests of its functions."""
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def edit_saved_configs(run: Path, edit) -> None:
    """Apply `edit` (a function changing the mapping in place) to the config.yaml of a run and of
    each of its checkpoints, as an older es_ray would have written them; a checkpoint's manifest
    then lists the edited file, so that it still loads as intact."""
    for path in [run / "config.yaml", *run.glob("checkpoints/*/config.yaml")]:
        data = yaml.safe_load(path.read_text())
        edit(data)
        path.write_text(yaml.safe_dump(data))
        manifest = path.parent / "manifest.json"
        if manifest.exists():
            listed = json.loads(manifest.read_text())
            listed["files"]["config.yaml"] = {
                "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
                "bytes": path.stat().st_size,
            }
            manifest.write_text(json.dumps(listed, indent=2))
