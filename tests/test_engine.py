"""The Ray runtime end to end: reproducibility, the shared noise table, run outputs, CartPole."""

import json
import re
import time
from pathlib import Path

import numpy as np
import pytest

from es_ray.config import load_config
from es_ray.runtime.launch import run_training as train
from tests.helpers import assert_same_theta, quiet, small_cartpole

ROOT = Path(__file__).resolve().parents[1]


def small(optimizer="canonical", workers=1, **extra):
    return small_cartpole(optimizer, workers, 3, *[f"{k}={v}" for k, v in extra.items()])


@pytest.mark.parametrize(
    "optimizer,workers", [("canonical", (1, 2, 3)), ("openai", (1, 2)), ("sep_cma_es", (1, 2)), ("snes", (1, 2))]
)
def test_theta_identical_whatever_the_number_of_workers(kept_actors, tmp_path, optimizer, workers):
    for n in workers:
        out = tmp_path / f"w{n}"
        train(small(optimizer, n), out, echo=quiet, actors=kept_actors)
        assert len(json.loads((out / "run.json").read_text())["workers"]) == n
    assert np.linalg.norm(assert_same_theta(*(tmp_path / f"w{n}" for n in workers))) > 0


def test_theta_identical_whatever_the_chunking(kept_actors, tmp_path):
    """Decreasing chunks (the default) on 1 and 3 workers and fixed chunks of 1 give one θ:
    scores go back in offspring order whatever the requests were."""
    names = []
    for name, n, chunk in (("fixed", 2, "1"), ("decreasing1", 1, "null"), ("decreasing3", 3, "null")):
        config = small_cartpole("canonical", n, 3, f"workers.chunk_size={chunk}")
        train(config, tmp_path / name, echo=quiet, actors=kept_actors)
        names.append(tmp_path / name)
        info = json.loads((tmp_path / name / "run.json").read_text())
        assert info["chunk_size"] == (1 if chunk == "1" else "decreasing")
    assert_same_theta(*names)


@pytest.mark.unit
def test_decreasing_chunks_cover_the_offspring_with_few_requests_and_single_ones_last():
    from es_ray.runtime.dealing import chunk_sizes

    for n, members in ((40, 2), (20, 2), (798, 2), (798, 400), (10, 3), (1, 2), (0, 2), (41, 1)):
        sizes = chunk_sizes(n, members, None)
        assert sum(sizes) == n and all(s >= 1 for s in sizes)
        assert sizes == sorted(sizes, reverse=True)
        if n >= 4 * members:  # a generation ends in single offspring, one per member at least
            assert sizes[-members:] == [1] * members
    assert chunk_sizes(40, 2, None) == [5, 5, 4, 4, 3, 3, 2, 2, *[2, 2], *[1] * 8]  # ⌈40/8⌉, ⌈30/8⌉, …
    assert len(chunk_sizes(798, 2, None)) < 798 / 10  # against 798 requests of 1
    assert chunk_sizes(10, 2, 3) == [3, 3, 3, 1] and chunk_sizes(4, 2, 5) == [4]


def test_run_directory_outputs(kept_actors, tmp_path):
    out = tmp_path / "run"
    last = train(small(), out, echo=quiet, actors=kept_actors)
    assert last["stop"] == "generations"
    assert load_config(out / "config.yaml") == small()
    info = json.loads((out / "run.json").read_text())
    assert info["num_params"] == 4 * 8 + 8 + 8 * 2 + 2
    assert info["versions"]["ray"] and info["versions"]["torch"]
    assert all(len(w["node_id"]) > 10 for w in info["workers"]) and info["eval_worker"]["node_id"]
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["generation"] for r in rows] == [0, 1, 2]
    keys = {
        "generation",
        "frames",
        "episodes",
        "time_s",
        "train_mean",
        "train_max",
        "train_min",
        "eval_return",
        "sigma",
        "theta_norm",
        "step_norm",
    }
    assert all(keys <= set(r) for r in rows)
    assert all(r["episodes"] == 12 for r in rows)
    assert rows[0]["frames"] < rows[1]["frames"] < rows[2]["frames"]
    assert all(r["train_min"] <= r["train_mean"] <= r["train_max"] for r in rows)
    theta = np.load(out / "theta.npy", allow_pickle=False)
    assert theta.dtype == np.float32 and np.linalg.norm(theta) == pytest.approx(rows[-1]["theta_norm"], rel=1e-5)
    events = list((out / "tensorboard").glob("events.out.tfevents.*"))
    assert len(events) == 1
    data = events[0].read_bytes()  # TFRecord of scalar summaries, tags stored as plain bytes
    assert b"es/eval_return" in data and b"es/train_mean" in data and b"es/sigma" in data


def test_eval_every_evaluates_only_those_generations_and_leaves_theta_alone(kept_actors, tmp_path):
    train(small(**{"stop.generations": 5}), tmp_path / "every1", echo=quiet, actors=kept_actors)
    train(small(**{"stop.generations": 5, "eval.every": 2}), tmp_path / "every2", echo=quiet, actors=kept_actors)
    rows = [json.loads(line) for line in (tmp_path / "every2" / "metrics.jsonl").read_text().splitlines()]
    evaluated = [r["generation"] for r in rows if r["eval_return"] is not None]  # NaN is written as null
    assert evaluated == [0, 2, 4]
    assert_same_theta(tmp_path / "every1", tmp_path / "every2")  # evaluation never touches θ


@pytest.mark.unit
def test_progress_line_shows_eta_while_a_budget_runs():
    from es_ray.runs.metrics import format_row as format_line

    row = {
        "generation": 3,
        "frames": 12_000,
        "gen_fps": 4000.0,
        "train_mean": 1.0,
        "train_max": 2.0,
        "eval_return": 3.0,
        "sigma": 0.1,
        "time_s": 30.0,
        "stop": None,
        "budget": 0.25,
    }
    line = format_line(row)
    assert "gen    3" in line and "4,000 f/s" in line and "eval      3.00" in line
    assert line.endswith("ETA     90 s")  # 30 s spent for a quarter of the budget
    assert "ETA" not in format_line({**row, "budget": None})
    assert "ETA" not in format_line({**row, "stop": "time_s", "budget": 1.0})


def plasma_usage():
    import ray
    from ray._private.internal_api import memory_summary

    summary = memory_summary(address=ray.get_runtime_context().gcs_address, stats_only=True)
    m = re.search(r"Plasma memory usage (\d+) MiB, (\d+) objects", summary)
    return int(m.group(1)), int(m.group(2))


def settled_plasma_mib(timeout: float = 30, steady_s: float = 3.0) -> int:
    """The object store's use once it has not changed for `steady_s`: objects of an earlier
    test (a noise table its kept driver borrowed, say) are freed a moment after their borrower
    has gone, and a table freed during the measurement would hide a second copy."""
    last, since, deadline = plasma_usage()[0], time.time(), time.time() + timeout
    while time.time() < deadline and time.time() - since < steady_s:
        time.sleep(0.25)
        now = plasma_usage()[0]
        if now != last:
            last, since = now, time.time()
    return last


def test_noise_table_is_put_once_and_mapped_zero_copy(ray_local, tmp_path):
    from es_ray.runtime.driver import Driver

    before_mib = settled_plasma_mib()  # what an earlier test's actors held may still be going
    size = 50_000_000  # 200 MB: large enough that a second copy would show
    config = small(workers=3, **{"noise.size": size})
    driver = Driver.remote(config, str(tmp_path / "run"))
    ray_local.get(driver.step.remote())
    flags = ray_local.get(driver.worker_noise_flags.remote())
    assert len(flags) == 3
    for f in flags:  # a read-only view of the object store, not a private copy
        assert f == {"writeable": False, "owndata": False, "size": size}
    used_mib, _ = plasma_usage()
    table_mib = size * 4 / 2**20
    assert table_mib * 0.95 <= used_mib - before_mib < table_mib * 1.5
    ray_local.get(driver.shutdown.remote())
    ray_local.kill(driver)


@pytest.mark.parametrize("name", ["cartpole.yaml", "cartpole_openai.yaml", "cartpole_lowrank.yaml"])
def test_cartpole_configs_solve_the_task(kept_actors, tmp_path, name):
    config = load_config(ROOT / "configs" / name, ["stop.time_s=null"])
    last = train(config, tmp_path / "run", echo=quiet, actors=kept_actors)
    assert last["stop"] == "eval_return" and last["eval_return"] >= 475


@pytest.mark.unit
def test_evaluator_timings_account_for_each_episode():
    """The bench's per-worker time split: one episode adds one count, its steps, and time to
    every phase; a fresh Timings starts from zero."""
    from es_ray.optimizers.noise import Perturbation, make_table
    from es_ray.play.protocol import Offspring
    from es_ray.play.rollout import Evaluator, Timings

    config = load_config(None, ["env.id=CartPole-v1", "noise.size=100000"])
    evaluator = Evaluator(config, make_table(100_000, 0), None)
    theta = evaluator.policy.init_theta(np.random.default_rng(0))
    scores = [evaluator.score(theta, 0.1, Offspring(k, Perturbation(17 * k, 1), k)) for k in range(3)]
    t = evaluator.timings
    assert t.episodes == 3 and t.steps == sum(s.steps for s in scores)
    assert t.play > 0 and t.reset > 0 and t.perturb > 0 and t.refresh >= 0
    assert t.busy() == pytest.approx(t.play + t.reset + t.perturb + t.refresh)
    assert Timings().busy() == 0.0


@pytest.mark.unit
def test_plot_smoothing_leaves_out_generations_without_a_value():
    """A run with eval.episodes 0 (or a generation without eval_return) must not plot as 0."""
    from es_ray.analysis.curves import smooth

    y = np.array([1.0, 3.0, np.nan, 5.0, np.nan, np.nan, np.nan, 9.0])
    np.testing.assert_array_equal(smooth(y, 2), [1.0, 2.0, 3.0, 5.0, 5.0, np.nan, np.nan, 9.0])
    assert np.isnan(smooth(np.full(6, np.nan), 3)[2:]).all()
    np.testing.assert_allclose(smooth(np.arange(6.0), 3)[2:], [1.0, 2.0, 3.0, 4.0])


@pytest.mark.unit
def test_cpu_shares_attribute_each_process_once_and_add_up_to_the_machine():
    """Over a stretch: a process's ticks since the first snapshot count to its role (a renamed
    one to its new role, a new one from its start); the rest of the busy time is "other"."""
    from es_ray.runtime.cpu_usage import CpuSnapshot, shares

    zero = dict.fromkeys(("user", "nice", "system", "idle", "iowait", "irq", "softirq", "steal"), 0)
    before = CpuSnapshot(
        zero,
        {
            10: ("training_workers", 1000),
            11: ("training_workers", 2000),
            12: ("driver", 50),
            13: ("ray_processes", 5),
            14: ("ray_processes", 7),  # ends before the second snapshot
            16: ("ray_processes", 3),  # an idle Ray worker that becomes a training worker
        },
    )
    after = CpuSnapshot(
        {**zero, "user": 100, "nice": 300, "system": 20, "idle": 60, "steal": 20},  # 500 ticks
        {
            10: ("training_workers", 1150),
            11: ("training_workers", 2140),
            12: ("driver", 70),
            13: ("ray_processes", 15),
            15: ("evaluation_workers", 30),  # started in between
            16: ("training_workers", 13),
        },
    )
    got = shares(before, after)
    want = {
        "training_workers": 0.6,  # 150 + 140 + 10
        "evaluation_workers": 0.06,
        "driver": 0.04,
        "ray_processes": 0.02,
        "other": 0.12,  # busy 420 − 360
        "idle": 0.12,
        "steal": 0.04,
    }
    assert got == pytest.approx(want) and sum(got.values()) == pytest.approx(1.0)


def test_cpu_snapshot_reads_a_ray_named_process_from_proc():
    """A process named as Ray names an actor's (ray::Worker) and spinning between the snapshots
    shows up as a training worker when its pid is among the training ones, else as evaluation."""
    import os
    import subprocess
    import sys
    import time

    from es_ray.runtime.cpu_usage import shares, snapshot

    spin = (
        "import time\n"
        "open('/proc/self/comm', 'w').write('ray::Worker')\n"
        "print('ready', flush=True)\n"
        "t = time.time()\n"
        "while time.time() - t < 30: pass\n"
    )
    child = subprocess.Popen([sys.executable, "-c", spin], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "ready"
        cores = os.cpu_count() or 1
        as_training, as_other = snapshot({child.pid}), snapshot(set())
        time.sleep(1.0)
        after_training, after_other = snapshot({child.pid}), snapshot(set())
        training, other = shares(as_training, after_training), shares(as_other, after_other)
    finally:
        child.kill()
        child.wait()
    # The child's role by its pid; other Ray workers on the machine (another test process's)
    # may add to the evaluation share, never to the training one.
    assert after_training.processes[child.pid][0] == "training_workers"
    assert after_other.processes[child.pid][0] == "evaluation_workers"
    assert training["training_workers"] > 0.3 / cores
    assert other["evaluation_workers"] > 0.3 / cores and other["training_workers"] == 0
    assert sum(training.values()) == pytest.approx(1.0, abs=1e-3)


@pytest.mark.unit
def test_episode_seeds_all_at_once_are_the_seed_sequences_one_by_one():
    from es_ray.seeding import EVAL_EPISODE, TRAIN_EPISODE, episode_seed, episode_seeds

    rng = np.random.default_rng(7)
    seeds = [0, 1, 2**32 - 1, 2**32, 2**40 + 7, 2**70 + 3, *rng.integers(0, 2**63, 4).tolist()]
    for seed in seeds:
        for kind, generation in ((TRAIN_EPISODE, 0), (TRAIN_EPISODE, 17), (EVAL_EPISODE, 2**31), (5, 2**33)):
            indices = [*range(40), 2**32 - 1, *rng.integers(0, 2**32, 8).tolist()]
            one_by_one = [episode_seed(seed, kind, generation, k) for k in indices]
            assert episode_seeds(seed, kind, generation, indices) == one_by_one
    # outside the array path's range: the same numbers, one by one
    assert episode_seeds(3, 2, 1, [2**32 + 5]) == [episode_seed(3, 2, 1, 2**32 + 5)]
    assert episode_seeds(3, 2, 1, []) == []
