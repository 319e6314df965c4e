"""Noise from counters (es_ray.optimizers.counter_noise): ε of an offspring is a function of
(seed, index) alone, made layer by layer, and serves the strategies as the table does."""

import numpy as np
import pytest

from es_ray.optimizers.counter_noise import INDEX_RANGE, CounterNoise
from es_ray.optimizers.noise import NoiseTable, Perturbation

SHAPES = [(16, 4, 3, 3), (16,), (7, 33), (7,), ()]  # a conv, a vector, a matrix, a scalar


@pytest.mark.unit
def test_an_offsprings_noise_is_its_seed_and_index_alone_layer_by_layer():
    noise = CounterNoise(5, SHAPES)
    assert noise.dim == 16 * 36 + 16 + 7 * 33 + 7 + 1 and len(noise.layers) == 5
    eps = noise.get(123_456_789_012)
    assert eps.dtype == np.float32 and np.array_equal(eps, CounterNoise(5, SHAPES).get(123_456_789_012))
    assert not np.array_equal(eps, noise.get(123_456_789_013)) and not np.array_equal(
        eps, CounterNoise(6, SHAPES).get(123_456_789_012)
    )
    # each layer made alone is that layer of the whole; the layers are streams of their own
    for k, (a, b) in enumerate(noise.layers):
        alone = noise.layer(123_456_789_012, k, np.empty(b - a, np.float32))
        assert np.array_equal(alone, eps[a:b])
    first = noise.layers[0][1] - noise.layers[0][0]
    assert not np.array_equal(eps[:first][:16], eps[first : first + 16])
    # Philox-4×64 keyed (seed, index), the layer in the counter's second word: NumPy's own
    rng = np.random.Generator(np.random.Philox(key=np.array([5, 123_456_789_012], np.uint64), counter=[0, 2, 0, 0]))
    a, b = noise.layers[2]
    assert np.array_equal(eps[a:b], rng.standard_normal(b - a, dtype=np.float32))


@pytest.mark.unit
def test_counter_noise_is_standard_normal_and_indices_cover_their_range():
    from scipy import stats

    noise = CounterNoise(0, [(200_000,)])
    eps = noise.get(7)
    assert stats.kstest(eps, "norm").pvalue > 1e-3 and abs(eps.mean()) < 0.01 and abs(eps.std() - 1) < 0.01
    indices = noise.sample_indices(np.random.default_rng(0), 1000)
    assert indices.min() >= 0 and indices.max() < INDEX_RANGE and indices.max() > INDEX_RANGE // 2


@pytest.mark.unit
def test_perturb_and_weighted_sums_do_the_tables_arithmetic_on_the_same_noise():
    # a table that holds exactly ε(index) for a few indices: the counter's results must be the
    # table's bit for bit, for θ + sign·σ·ε and for Σ c ε (both ways of summing)
    noise = CounterNoise(3, SHAPES)
    indices = [11, 2**62 + 5, 42, 7]
    table = np.concatenate([noise.get(i) for i in indices])
    as_table = NoiseTable(table, noise.dim)
    at = {i: k * noise.dim for k, i in enumerate(indices)}
    theta = np.random.default_rng(1).standard_normal(noise.dim).astype(np.float32)
    for sign in (+1, -1, 0):
        out, expected = np.empty_like(theta), np.empty_like(theta)
        noise.perturb(theta, Perturbation(42, sign), 0.02, out)
        as_table.perturb(theta, Perturbation(at[42], sign), 0.02, expected)
        assert np.array_equal(out, expected), sign
    coeffs = [0.5, -0.25, 0.125, 1.0]
    one_by_one = noise.weighted_sum(indices, coeffs)
    assert np.array_equal(one_by_one, as_table.weighted_sum([at[i] for i in indices], coeffs))
    stacked = noise.weighted_sum(indices, coeffs, batch_size=3)
    assert np.allclose(stacked, one_by_one, rtol=1e-5, atol=1e-6)
    assert np.array_equal(stacked, noise.weighted_sum(indices, coeffs, batch_size=3))  # the same bits again


@pytest.mark.unit
def test_an_update_summed_on_threads_is_the_tables_sum_to_the_bit(monkeypatch):
    """A θ of some MiB has its update's layers shared out over threads: each layer's terms are
    still summed in order by one thread, so the sum is the table's (one thread) bit for bit."""
    from es_ray.optimizers import counter_noise

    shapes = [(700, 900), (3000,), (512, 1024), (5,), (1200, 333), ()]
    noise = CounterNoise(9, shapes)
    assert noise.dim >= counter_noise.SUM_THREADED_FROM
    indices, coeffs = [3, 2**61 + 1, 77], [0.75, -0.5, 0.3]
    table = np.concatenate([noise.get(i) for i in indices])
    expected = NoiseTable(table, noise.dim).weighted_sum([k * noise.dim for k in range(3)], coeffs)
    used = []
    real = counter_noise.ThreadPoolExecutor
    monkeypatch.setattr(counter_noise, "ThreadPoolExecutor", lambda n, **kw: used.append(n) or real(n, **kw))
    for threads in (1, 2, 4):
        monkeypatch.setattr(counter_noise, "sum_threads", lambda threads=threads: threads)
        assert noise.weighted_sum(indices, coeffs).tobytes() == expected.tobytes(), threads
    assert used == [2, 4]  # one thread sums alone, without a pool


@pytest.mark.parametrize(
    "strategy",
    [
        "canonical",
        "openai",
        ["optimizer.name=canonical", "optimizer.lam=12", "optimizer.mu=4", "optimizer.noise=lowrank"],
        ["optimizer.name=openai", "optimizer.lam=12", "optimizer.noise=lowrank", "workers.lockstep=2"],
    ],
    ids=["canonical", "openai", "canonical-lowrank", "openai-lowrank-lockstep"],
)
@pytest.mark.slow
def test_a_run_on_counter_noise_is_bit_identical_on_1_and_2_workers_and_after_resume(kept_actors, tmp_path, strategy):
    """noise.source: counter end to end: no table is made or put, every worker makes its own ε,
    and θ is the same whatever the workers and after a resume; not the table's θ."""
    import json

    from es_ray.runtime.launch import run_training
    from tests.helpers import assert_same_theta, bit_identity_runs, quiet, small_cartpole

    silent = {"echo": quiet, "actors": kept_actors}

    def counter_run(out, n, generations, resume):
        run_training(small_cartpole(strategy, n, generations, "noise.source=counter"), out, resume=resume, **silent)

    runs = bit_identity_runs(counter_run, tmp_path, workers=(1, 2), generations=3, stop_after=1)
    table = tmp_path / "table"
    run_training(small_cartpole(strategy, 2, 3), table, **silent)
    assert_same_theta(runs["w1"], unlike=[table])  # other noise, other θ
    info = json.loads((runs["w2"] / "run.json").read_text())
    assert info["noise_table"] == {"source": "counter", "seed": info["config"]["seed"], "bytes": 0}


@pytest.mark.unit
def test_noise_source_is_checked_with_one_error_naming_what_is_allowed():
    from es_ray.config import load_config
    from es_ray.errors import ConfigError

    with pytest.raises(ConfigError, match="noise.source") as err:
        load_config(None, ["noise.source=tape"])
    assert "table | counter" in str(err.value)


@pytest.mark.unit
def test_low_rank_factors_from_counters_are_the_keys_stream_read_as_the_tables_slice():
    """optimizer.noise: lowrank with noise.source: counter: an offspring's noise slice (its
    factors) is stream 0 of (seed, index), noise_dim numbers; read as a table's slice would be,
    bit for bit (ε, θ + σε, Σ c ε)."""
    from es_ray.optimizers.counter_noise import keyed_normal
    from es_ray.optimizers.lowrank import CounterLowRankNoise, LowRankLayout, LowRankNoise

    layout = LowRankLayout([(16, 4, 3, 3), (16,), (7, 33), (7,)], rank=2)
    noise = CounterLowRankNoise(9, layout)
    indices = [3, 2**61 + 1, 77]
    slices = [keyed_normal(9, i, 0, np.empty(layout.noise_dim, np.float32)) for i in indices]
    assert all(np.array_equal(noise.slice(i), z) for i, z in zip(indices, slices, strict=True))
    as_table = LowRankNoise(np.concatenate(slices), layout)
    at = {i: k * layout.noise_dim for k, i in enumerate(indices)}
    assert np.array_equal(noise.get(77), as_table.get(at[77])) and noise.get(77).size == layout.dim
    theta = np.random.default_rng(2).standard_normal(layout.dim).astype(np.float32)
    out, expected = np.empty_like(theta), np.empty_like(theta)
    noise.perturb(theta, Perturbation(3, -1), 0.1, out)
    as_table.perturb(theta, Perturbation(at[3], -1), 0.1, expected)
    assert np.array_equal(out, expected)
    coeffs = [0.5, -1.0, 0.25]
    assert np.array_equal(noise.weighted_sum(indices, coeffs), as_table.weighted_sum([at[i] for i in indices], coeffs))
    assert noise.table is None and noise.sample_indices(np.random.default_rng(0), 5).max() > 2**40


@pytest.mark.unit
def test_workers_make_the_noise_the_driver_makes_its_update_from():
    """A worker's player, of an environment or of an objective, holds the counters the driver's
    strategy reads (the run's noise seed, θ's layers): its candidate is θ + σ·ε of that noise."""
    from es_ray.config import load_config, noise_seed
    from es_ray.optimizers.lowrank import noise_of_config
    from es_ray.play.players import make_evaluator, run_policy
    from tests.helpers import small_cartpole

    config = small_cartpole("canonical", 2, 3, "noise.source=counter", "noise.seed=77")
    policy, _ = run_policy(config, None)
    driver = noise_of_config(config, policy.param_shapes(), None)
    player = make_evaluator(config, None)
    assert isinstance(player.noise, CounterNoise) and noise_seed(config) == 77
    assert (player.noise.seed, player.noise.layers) == (driver.seed, driver.layers)
    objective = load_config(None, ["objective.function=sphere", "objective.dim=10", "noise.source=counter", "seed=4"])
    player = make_evaluator(objective, None)
    assert player.noise.seed == 4 and player.noise.dim == 10
    theta = np.arange(10, dtype=np.float32)
    out = np.empty(10, np.float32)
    player.noise.perturb(theta, Perturbation(9, -1), 0.5, out)
    assert np.array_equal(out, theta + np.float32(-0.5) * CounterNoise(4, [(10,)]).get(9))
