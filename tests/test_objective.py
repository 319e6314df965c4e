"""Your own objective, no environment (the config's `objective:` section): fitness(params, seed)
played by the same workers, noise table, metrics, checkpoints and exact resume; a candidate
whose call raises or returns NaN ranks worst and is counted; all failing stops the run."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import es_ray
from es_ray.config import ConfigError, load_config
from es_ray.objectives import rastrigin
from es_ray.optimizers.noise import Perturbation
from es_ray.optimizers.search import IsotropicSearch
from es_ray.play.objective import ObjectiveEvaluator
from es_ray.play.players import check_playable
from es_ray.play.protocol import Offspring
from tests.helpers import assert_same_theta, quiet

ROOT = Path(__file__).resolve().parents[1]

SETS = {
    "objective.function": "rastrigin",
    "objective.dim": 12,
    "objective.theta0": 1.5,
    "optimizer.lam": 16,
    "optimizer.mu": 4,
    "optimizer.sigma": 0.1,
    "noise.size": 100_000,
    "workers.chunk_size": 1,
    "eval.episodes": 1,
    "eval.num_cpus": 0,
    "stop.eval_return": None,
    "stop.generations": 6,
    "checkpoint.every": 1,
}


@pytest.mark.slow
def test_an_objective_trains_bit_identically_on_1_and_2_workers_and_resumed(kept_actors, tmp_path):
    """Rastrigin from θ₀ = 1.5: the evaluation of generation 0 is θ₀'s own value (computed here
    independently), the metrics are the function's values, and θ is the same bytes with 1 or 2
    workers and after a resume."""
    one = es_ray.train(overrides={**SETS, "workers.num": 1}, out=tmp_path / "w1", echo=quiet, actors=kept_actors)
    two = es_ray.train(
        overrides={**SETS, "workers.num": 2, "stop.generations": 3}, out=tmp_path / "w2", echo=quiet, actors=kept_actors
    )
    assert two.stop == "generations" and len(two.metrics) == 3
    resumed = es_ray.train(resume=tmp_path / "w2", overrides=["stop.generations=6"], echo=quiet, actors=kept_actors)
    assert_same_theta(one, resumed)
    rows = one.metrics
    assert rows[0]["eval_return"] == rastrigin(np.full(12, 1.5, np.float32), 0)
    assert all(r["frames"] == 16 * (r["generation"] + 1) and r["failed"] == 0 for r in rows)  # one frame a call
    assert rows[-1]["eval_return"] > rows[0]["eval_return"]  # it climbs
    assert [r["train_max"] for r in rows] == [r["train_max"] for r in resumed.metrics]


def test_failed_candidates_rank_worst_are_counted_and_reported(kept_actors, tmp_path):
    """tests.user_objectives:flaky raises on one seed in five and returns NaN on another: those
    candidates are told below every finite score, each row counts them, a note line says why."""
    lines = []
    sets = {**SETS, "objective.function": "tests.user_objectives:flaky", "workers.num": 2, "stop.generations": 3}
    run = es_ray.train(overrides=sets, out=tmp_path / "r", echo=lines.append, actors=kept_actors)
    rows = run.metrics
    assert run.stop == "generations" and all(r["failed"] > 0 for r in rows)
    assert all(math.isfinite(r["train_mean"]) and r["train_max"] <= 0 for r in rows)
    notes = [line for line in lines if "candidates failed and rank worst" in line]
    assert len(notes) == 3 and "objective tests.user_objectives:flaky" in notes[0]
    assert any("raised ValueError: simulator crashed on seed" in n or "returned nan" in n for n in notes)
    assert any(" failed" in line and line.startswith("gen ") for line in lines)


@pytest.mark.parametrize("strategy", [["optimizer.mu=4"], ["optimizer.name=openai"]])
def test_a_failed_candidate_is_never_selected(kept_actors, tmp_path, strategy):
    """The function rewards x0 (+10·x0) but refuses x0 > 0: were a failure ranked anything but
    worst, the strategy would step towards x0 > 0 (or to NaN); told correctly, it steps away."""
    sets = {k: v for k, v in SETS.items() if k != "optimizer.mu"}
    sets.update({"objective.function": "tests.user_objectives:fails_above", "objective.theta0": 0.0})
    sets.update({"workers.num": 2, "stop.generations": 1})
    overrides = [f"{k}={json.dumps(v)}" for k, v in sets.items()] + strategy
    run = es_ray.train(overrides=overrides, out=tmp_path / "r", echo=quiet, actors=kept_actors)
    assert 0 < run.metrics[0]["failed"] < 16 and np.isfinite(run.theta).all() and run.theta[0] < 0


def test_an_objective_that_fails_on_every_candidate_stops_the_run_with_its_error(ray_local, tmp_path):
    """Through `python -m es_ray.run` (on the test run's Ray): exit status 1, one error line
    with the exception's text."""
    sets = {**SETS, "objective.function": "tests.user_objectives:always_fails", "workers.num": 1}
    args = [a for k, v in sets.items() for a in ("--set", f"{k}={'null' if v is None else v}")]
    args += ["--address", ray_local.get_runtime_context().gcs_address]
    proc = subprocess.run(
        [sys.executable, "-m", "es_ray.run", *args, "--out", str(tmp_path / "r")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=180,
    )
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
    assert proc.returncode == 1 and len(errors) == 1, proc.stderr[-3000:]
    assert "generation 0: all 16 candidates failed" in errors[0]
    assert "RuntimeError: no licence for the simulator" in errors[0]
    assert "Traceback" not in proc.stderr


@pytest.mark.unit
def test_the_function_sees_each_candidate_read_only_with_its_seed():
    """A worker's evaluator writes θ + σε into one buffer, hands it over read-only with the
    episode seed, and turns a raise, NaN or a non-number into a failed Score."""
    config = load_config(None, ["objective.function=tests.user_objectives:shifted_sphere", "objective.dim=5"])
    table = np.random.default_rng(3).standard_normal(10_000).astype(np.float32)
    ev = ObjectiveEvaluator(config, table)
    theta = np.arange(5, dtype=np.float32)
    score = ev.play(IsotropicSearch(theta, 0.5), Offspring(0, Perturbation(7, -1), 11))
    x = theta - np.float32(0.5) * table[7:12]
    assert score.ret == -float(np.sum((x.astype(np.float64) - 1.0) ** 2)) and score.error is None
    assert (score.steps, score.frames) == (1, 1)
    broken = load_config(None, ["objective.function=tests.user_objectives:writes_its_input", "objective.dim=5"])
    failed = ObjectiveEvaluator(broken, table).play(IsotropicSearch(theta, 0.5), Offspring(0, Perturbation(7, 1), 11))
    assert math.isnan(failed.ret) and "ValueError" in failed.error and "read-only" in failed.error


@pytest.mark.unit
@pytest.mark.parametrize(
    "sets, key, problem",
    [
        (["objective.function=no_such_module:f"], "objective.function", "cannot import 'no_such_module'"),
        (["objective.function=tests.user_plugins:missing"], "objective.function", "has no attribute 'missing'"),
        (["objective.function=tests.user_plugins:NotAModule"], "objective.function", "is not a function"),
        (
            ["objective.function=tests.user_objectives:two_arguments_too_many"],
            "objective.function",
            "cannot be called as fitness",
        ),
        (["objective.function=sphere"], "objective.dim", "is not set"),
        (["objective.function=sphere", "objective.dim=0"], "objective.dim", "0"),
        (["objective.function=sphere", "objective.theta0=nowhere.npy"], "objective.theta0", "no such file"),
        (["objective.function=sphere", "objective.theta0=[1, 2]"], "objective.theta0", "wrong type list"),
    ],
)
def test_a_bad_objective_is_a_config_error(sets, key, problem):
    with pytest.raises(ConfigError, match=rf"^{key}: .*{problem}"):
        load_config(None, sets)


@pytest.mark.unit
def test_theta0_from_a_npy_file_sets_the_dimension(tmp_path):
    np.save(tmp_path / "start.npy", np.linspace(-1, 1, 7))
    config = load_config(None, ["objective.function=sphere", f"objective.theta0={tmp_path / 'start.npy'}"])
    check_playable(config)
    wrong = load_config(
        None, ["objective.function=sphere", f"objective.theta0={tmp_path / 'start.npy'}", "objective.dim=3"]
    )
    with pytest.raises(ConfigError, match=r"^objective\.theta0: .*holds 7 numbers, objective.dim is 3"):
        check_playable(wrong)


@pytest.mark.slow
def test_a_tune_sweep_over_an_objective(ray_local, tmp_path):
    """`python -m es_ray.tune` on an objective (its σ swept): every trial trains on the function
    and the best trial is named; each trial's metrics are the function's values."""
    sets = {**SETS, "workers.num": 1, "stop.generations": 3, "stop.time_s": None}
    args = [a for k, v in sets.items() if k != "optimizer.sigma" for a in ("--set", f"{k}={json.dumps(v)}")]
    proc = subprocess.run(
        [sys.executable, "-m", "es_ray.tune", "--address", ray_local.get_runtime_context().gcs_address, *args]
        + ["--grid", "optimizer.sigma=0.05,0.2", "--out", str(tmp_path / "sweep")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    assert any(line.startswith("best trial: ") and "optimizer.sigma" in line for line in proc.stdout.splitlines())
    runs = sorted((tmp_path / "sweep" / "runs").iterdir())
    assert len(runs) == 2
    for run in runs:
        rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
        assert len(rows) == 3 and all(r["frames"] == 16 * (r["generation"] + 1) for r in rows)
        assert rows[0]["eval_return"] == rastrigin(np.full(12, 1.5, np.float32), 0)


@pytest.mark.unit
def test_the_built_in_objectives_sum_in_float64_without_a_whole_copy():
    """Up to BLOCK entries the value is the one float64 formula's, to the bit; a larger candidate
    is summed a block at a time (a 30M-parameter one is never copied whole into float64)."""
    from es_ray.objectives import BLOCK, sphere

    for n in (3, BLOCK):
        x = np.random.default_rng(n).standard_normal(n).astype(np.float32)
        a = x.astype(np.float64)
        assert sphere(x, 0) == -float(a @ a)
        assert rastrigin(x, 0) == -float(10.0 * n + np.sum(a * a - 10.0 * np.cos(2 * np.pi * a)))
    x = np.random.default_rng(0).standard_normal(3 * BLOCK + 5).astype(np.float32)
    a = x.astype(np.float64)
    assert sphere(x, 0) == pytest.approx(-float(a @ a), rel=1e-12)
    assert rastrigin(x, 0) == pytest.approx(
        -float(10.0 * a.size + np.sum(a * a - 10.0 * np.cos(2 * np.pi * a))), rel=1e-12
    )
