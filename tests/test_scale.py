"""The scale harness's own arithmetic (es_ray.bench.sleeping): candidates' durations drawn from
their seeds alone, the zero-cost makespan of es_ray's dispatch against a schedule worked out by
hand, and the bound no schedule beats. The harness itself (python -m es_ray.bench.scale) starts
clusters for minutes and is not part of the suite."""

import json

import numpy as np
import pytest

from es_ray.bench.sleeping import episode_duration, oracle_bound, sleep_episode
from es_ray.runtime.dealing import IN_FLIGHT_PER_WORKER, chunk_sizes
from tests.helpers import list_schedule_makespan

pytestmark = pytest.mark.unit


def test_a_duration_is_its_seeds_alone_lognormal_or_recorded(tmp_path):
    assert episode_duration(7) == episode_duration(7) != episode_duration(8)
    draws = np.array([episode_duration(s, median=0.5, sigma=0.5) for s in range(4000)])
    assert np.median(draws) == pytest.approx(0.5, rel=0.05)
    assert np.std(np.log(draws)) == pytest.approx(0.5, rel=0.05)
    recorded = tmp_path / "pong.json"
    recorded.write_text(json.dumps({"seconds": [1.5, 2.5, 9.0]}))
    seen = {episode_duration(s, recorded=str(recorded)) for s in range(200)}
    assert seen == {1.5, 2.5, 9.0}
    # a results file names the recorded file where it was made (another checkout): read by its name
    shipped = [episode_duration(s, recorded="es_ray/bench/data/qbert_early.json") for s in range(20)]
    assert [episode_duration(s, recorded=str(tmp_path / "gone" / "qbert_early.json")) for s in range(20)] == shipped


def test_the_objective_sleeps_its_duration_and_scores_the_candidate(monkeypatch):
    slept = []
    monkeypatch.setattr("es_ray.bench.sleeping.time.sleep", slept.append)
    x = np.array([1.0, 2.0], np.float32)
    assert sleep_episode(x, 5, median=0.2, sigma=0.1) == -5.0
    assert slept == [episode_duration(5, median=0.2, sigma=0.1)]


def test_zero_cost_makespan_deals_chunks_as_the_pool_does():
    # 2 workers, 2 chunks in flight each, chunks of one: worker 0 holds candidates 0 and 2 at
    # first (to t = 4 + 1 = 5), worker 1 holds 1 and 3; worker 1 frees a place first (t = 1), takes
    # the fifth behind its second (which ends at 2) and ends at 2 + 3 = 5, as worker 0 does.
    durations = np.array([4.0, 1.0, 1.0, 1.0, 3.0])
    assert list_schedule_makespan(durations, [1] * 5, 2, 2) == 5.0
    # one chunk in flight each: the third goes to worker 1 when it frees at t = 1, and so on
    assert list_schedule_makespan(durations, [1] * 5, 2, 1) == 6.0  # w1: 1, then 1 (to 2), 1 (to 3), 3 (to 6)
    # chunks of two: (4, 1) and (1, 1) dealt first, (3) to worker 1 at t = 2: ends at 5
    assert list_schedule_makespan(durations, [2, 2, 1], 2, 1) == 5.0
    assert oracle_bound(durations, 2) == 5.0 and oracle_bound(durations, 10) == 4.0


def test_zero_cost_makespan_never_beats_the_bound_for_the_pools_own_chunks():
    rng = np.random.default_rng(0)
    for workers in (3, 8, 32):
        lam = 2 * workers + int(rng.integers(0, workers))
        durations = rng.lognormal(0, 0.8, lam)
        chunks = chunk_sizes(lam, workers, None)
        made = list_schedule_makespan(durations, chunks, workers, IN_FLIGHT_PER_WORKER)
        assert oracle_bound(durations, workers) <= made + 1e-12 <= float(np.sum(durations)) + 1e-12


@pytest.mark.parametrize("name", ["pong_early", "qbert_early", "halfcheetah_early", "pong_late_scripted"])
def test_the_shipped_episode_times_are_recorded_runs_the_harness_can_draw_from(name):
    from pathlib import Path

    import es_ray.bench

    path = Path(es_ray.bench.__file__).parent / "data" / f"{name}.json"
    record = json.loads(path.read_text())
    assert len(record["seconds"]) == len(record["steps"]) >= 30 and record["config"].startswith("configs/")
    assert all(s > 0 for s in record["seconds"]) and record["date"]
    assert {episode_duration(k, recorded=str(path)) for k in range(500)} <= set(record["seconds"])


def test_the_late_pong_stand_in_is_its_scripted_games_lengths_at_the_networks_cost_a_step():
    from pathlib import Path

    import es_ray.bench

    data = Path(es_ray.bench.__file__).parent / "data"
    late = json.loads((data / "pong_late_scripted.json").read_text())
    early = json.loads((data / "pong_early.json").read_text())
    per_step = float(np.median(np.array(early["seconds"]) / np.array(early["steps"])))
    assert late["seconds_per_step"] == per_step and late["per_step_from"].endswith("pong_early.json")
    assert late["seconds"] == [round(n * per_step, 4) for n in late["steps"]]
    assert max(late["steps"]) <= 25_000 and np.median(late["steps"]) > np.median(early["steps"])


def test_the_timeline_says_where_a_generations_time_went(tmp_path):
    from es_ray.bench.sleeping import read_timeline, timeline_summary

    x = np.zeros(2, np.float32)
    for seed in (1, 2):
        sleep_episode(x, seed, median=0.001, sigma=0.1, timeline=str(tmp_path))
    episodes = read_timeline(tmp_path)
    assert set(episodes) == {1, 2} and all(p == next(iter(episodes.values()))[0] for p, _, _ in episodes.values())
    # by hand: worker 7 plays 0.2-1.0 and 1.5-2.0, worker 8 plays 0.4-3.0; the row comes at 3.5
    made = {10: (7, 0.2, 1.0), 11: (8, 0.4, 3.0), 12: (7, 1.5, 2.0)}
    t = timeline_summary(made, [10, 11, 12], start=0.0, end=3.5)
    assert t == {
        "first_start_median_s": pytest.approx(0.3),
        "first_start_max_s": 0.4,
        "idle_between_s": 0.5,
        "tail_s": 0.5,
    }
    assert timeline_summary(made, [10, 13], 0.0, 3.5) is None


def test_a_runs_medians_are_of_its_numbers_only():
    from es_ray.bench.scale import medians

    gens = [
        {"generation": g, "wall_s": w, "timeline": {"tail_s": 0.1}, "driver_wire_sent": 10 * g}
        for g, w in ((1, 3.0), (2, 1.0), (3, 2.0))
    ]
    assert medians(gens) == {"wall_s": 2.0, "driver_wire_sent": 20}
    assert medians([]) == {}
