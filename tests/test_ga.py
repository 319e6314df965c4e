"""Deep GA (Such et al. 2017): selection against a step-by-step loop, the genome encoding, resume,
and through the runtime: worker-count independence, resume and the checkpointed genomes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from es_ray.config import load_config
from es_ray.errors import ConfigError
from es_ray.optimizers.ga import DeepGA, theta_of
from es_ray.optimizers.noise import NoiseTable, Perturbation, make_table
from es_ray.optimizers.search import ParentSearch
from es_ray.runs import checkpoint as ckpt
from es_ray.runtime.launch import run_training as train
from tests.helpers import bit_identity_runs, quiet, small_cartpole

D, LAM, T, SIGMA, V, E = 30, 16, 4, 0.1, 3, 2


def noisy_sphere(x: np.ndarray, rng: np.random.Generator) -> float:
    return -float(np.sum((x.astype(np.float64) - 0.5) ** 2)) + float(rng.normal(0, 0.3))


def run_strategy(generations: int, noise: NoiseTable, opt: DeepGA | None = None, seed: int = 0):
    """The runtime's loop in one process: ask, score, validation candidates' extra episodes, tell."""
    opt = opt or DeepGA(np.zeros(D, np.float32), noise, LAM, T, SIGMA, V, E)
    rng, score_rng = np.random.default_rng(seed), np.random.default_rng(seed + 100)
    for _ in range(generations):
        offspring = opt.ask(rng)
        search = opt.search_state()
        play = lambda p, s=search: noisy_sphere(s.write(noise, p, np.empty(D, np.float32)), score_rng)  # noqa: E731
        scores = [play(p) for p in offspring]
        candidates = opt.validation_candidates(offspring, scores)
        validation = [np.mean([play(p) for _ in range(E)]) for p in candidates]
        opt.tell(offspring, scores, validation)
    return opt


def reference_ga(generations: int, noise: NoiseTable, seed: int = 0):
    """Such et al.'s loop written out with θ vectors (no genomes): the same draws in the same
    order as DeepGA.ask, uber-research's selection (validate the top V, the old elite in place
    of the V-th; the elite is the best validation mean; parents are the elite and the best
    others, T in all), the elite listed first."""
    rng, score_rng = np.random.default_rng(seed), np.random.default_rng(seed + 100)
    table, sigma = noise.table, np.float32(SIGMA)
    parents, elite = [np.zeros(D, np.float32)], None
    for _ in range(generations):
        ks = rng.integers(0, len(parents), size=LAM)
        idx = rng.integers(0, table.size - D + 1, size=LAM)
        children = [table[i : i + D] * sigma + parents[k] for k, i in zip(ks, idx, strict=True)]
        scores = [noisy_sphere(c, score_rng) for c in children]
        order = sorted(range(LAM), key=lambda j: -scores[j])  # stable: ties keep the earlier
        pool = [("child", j) for j in order[:V]]
        if elite is not None:
            pool = [("elite", None)] + pool[: V - 1]
        thetas = {("elite", None): elite, **{("child", j): children[j] for j in range(LAM)}}
        means = [np.mean([noisy_sphere(thetas[c], score_rng) for _ in range(E)]) for c in pool]
        best = pool[int(np.argmax(means))]
        others = [("child", j) for j in order if ("child", j) != best][: T - 1]
        parents = [thetas[c] for c in [best, *others]]
        elite = parents[0]
    return parents


@pytest.mark.unit
def test_selection_equals_the_step_by_step_loop():
    noise = NoiseTable(make_table(20_000, 3), D)
    opt = run_strategy(40, noise)
    ref = reference_ga(40, noise)
    assert len(opt.parents) == len(ref) == T
    for ours, theirs in zip(opt.parents, ref, strict=True):
        assert ours.tobytes() == theirs.tobytes()
    assert opt.theta.tobytes() == ref[0].tobytes()
    # it optimises: the elite is far better than θ_0 on the noiseless objective
    assert np.sum((opt.theta - 0.5) ** 2) < 0.6 * np.sum((np.zeros(D) - 0.5) ** 2)


@pytest.mark.unit
def test_genomes_rebuild_every_parent_bit_identically():
    noise = NoiseTable(make_table(20_000, 4), D)
    opt = run_strategy(15, noise)
    assert all(len(g) >= 1 for g in opt.genomes) and max(len(g) for g in opt.genomes) <= 15
    for genome, parent in zip(opt.genomes, opt.parents, strict=True):
        assert theta_of(opt.theta0, genome, noise).tobytes() == parent.tobytes()


@pytest.mark.unit
def test_the_old_elite_can_stay_and_then_keeps_its_genome():
    """With the old elite far better than every child (σ huge), it wins validation and stays
    the first parent, unchanged, generation after generation."""
    noise = NoiseTable(make_table(20_000, 5), D)
    opt = run_strategy(1, noise)
    elite, genome = opt.theta.copy(), opt.genomes[0]
    opt.sigma = 50.0
    run_strategy(2, noise, opt, seed=9)
    assert opt.theta.tobytes() == elite.tobytes() and opt.genomes[0] == genome


@pytest.mark.unit
def test_resume_from_state_dict_through_npz_is_exact(tmp_path):
    noise = NoiseTable(make_table(20_000, 6), D)
    full = run_strategy(8, noise)
    part = run_strategy(5, noise)
    np.savez(tmp_path / "ga.npz", **part.state_dict())
    loaded = dict(np.load(tmp_path / "ga.npz", allow_pickle=False))
    fresh = DeepGA(np.zeros(D, np.float32), noise, LAM, T, SIGMA, V, E)
    fresh.load_state_dict(loaded)
    assert [p.tobytes() for p in fresh.parents] == [p.tobytes() for p in part.parents]
    # continue 3 generations with the same draws the uninterrupted run made after generation 5
    rng, score_rng = np.random.default_rng(0), np.random.default_rng(100)
    replay = DeepGA(np.zeros(D, np.float32), noise, LAM, T, SIGMA, V, E)
    for g in range(8):
        opt = replay if g < 5 else fresh
        offspring = opt.ask(rng) if g < 5 else fresh.ask(rng)
        search = opt.search_state()
        play = lambda p, s=search: noisy_sphere(s.write(noise, p, np.empty(D, np.float32)), score_rng)  # noqa: E731
        scores = [play(p) for p in offspring]
        validation = [np.mean([play(p) for _ in range(E)]) for p in opt.validation_candidates(offspring, scores)]
        opt.tell(offspring, scores, validation)
    assert fresh.theta.tobytes() == full.theta.tobytes()
    with pytest.raises(ValueError, match="does not rebuild"):
        DeepGA(np.ones(D, np.float32), noise, LAM, T, SIGMA, V, E).load_state_dict(loaded)


@pytest.mark.unit
def test_a_changed_sigma_keeps_the_parents_and_mutates_at_the_new_one(tmp_path):
    """A fork (or a PBT explore) of σ: the genomes carry each mutation's σ, so the parents rebuild
    bit for bit under the new σ, and only the next mutations use it."""
    noise = NoiseTable(make_table(20_000, 6), D)
    part = run_strategy(4, noise)
    np.savez(tmp_path / "ga.npz", **{**part.state_dict(), "sigma": 4 * SIGMA})  # what es_ray.runs.fork writes
    loaded = dict(np.load(tmp_path / "ga.npz", allow_pickle=False))
    forked = DeepGA(np.zeros(D, np.float32), noise, LAM, T, 4 * SIGMA, V, E)
    forked.load_state_dict(loaded)
    assert [p.tobytes() for p in forked.parents] == [p.tobytes() for p in part.parents]
    run_strategy(1, noise, forked, seed=3)
    new = [g[-1] for g in forked.genomes if g and g[-1][1] == 4 * SIGMA]
    assert new and all(s in (SIGMA, 4 * SIGMA) for g in forked.genomes for _, s in g)
    for genome, parent in zip(forked.genomes, forked.parents, strict=True):
        assert theta_of(forked.theta0, genome, noise).tobytes() == parent.tobytes()


@pytest.mark.unit
def test_parent_search_writes_the_named_parent():
    noise = NoiseTable(make_table(1_000, 7), 5)
    parents = np.arange(15, dtype=np.float32).reshape(3, 5)
    search = ParentSearch(parents, 0.5)
    out = np.empty(5, np.float32)
    assert search.write(noise, Perturbation(0, 0, 2), out).tobytes() == parents[2].tobytes()
    expected = parents[1] + np.float32(0.5) * noise.get(10)
    assert search.write(noise, Perturbation(10, +1, 1), out).tobytes() == expected.tobytes()


@pytest.mark.unit
def test_tell_needs_the_validation_returns():
    noise = NoiseTable(make_table(20_000, 8), D)
    opt = DeepGA(np.zeros(D, np.float32), noise, LAM, T, SIGMA, V, E)
    offspring = opt.ask(np.random.default_rng(0))
    with pytest.raises(ValueError, match="validation returns"):
        opt.tell(offspring, list(range(LAM)))


@pytest.mark.unit
@pytest.mark.parametrize(
    "sets,key",
    [
        (["optimizer.truncation=0"], "optimizer.truncation"),
        (["optimizer.lam=10", "optimizer.truncation=11"], "optimizer.truncation"),
        (["optimizer.validate=0"], "optimizer.validate"),
        (["optimizer.validation_episodes=0"], "optimizer.validation_episodes"),
    ],
)
def test_bad_ga_parameters_name_their_key(sets, key):
    with pytest.raises(ConfigError, match=key):
        load_config(None, ["optimizer.name=ga", *sets])


# ---------------------------------------------------------------- through the runtime


def cartpole_ga(workers: int, generations: int, *extra: str):
    strategy = ["optimizer.name=ga", "optimizer.lam=12", "optimizer.truncation=3", "optimizer.sigma=0.05"]
    strategy += ["optimizer.validate=3", "optimizer.validation_episodes=2"]
    return small_cartpole(strategy, workers, generations, *extra)


def test_ga_runtime_is_worker_count_independent_and_resumes(kept_actors, tmp_path):
    silent = dict(echo=quiet, actors=kept_actors)
    runs = bit_identity_runs(
        lambda out, n, generations, resume: train(cartpole_ga(n, generations), out, resume=resume, **silent),
        tmp_path,
        workers=(1, 2, 3),
        generations=4,
        stop_after=2,
        stop_on=2,
    )
    part = runs["resumed"]
    rows = [json.loads(line) for line in (tmp_path / "w1" / "metrics.jsonl").read_text().splitlines()]
    assert all(r["episodes"] == 12 + 3 * 2 for r in rows)  # λ training episodes + the validation ones
    # the checkpoint holds the T genomes, not the T × d parents; resuming rebuilt the parents
    # from them (DeepGA.load_state_dict refuses a genome that does not rebuild the saved θ)
    state = ckpt.latest_valid(part).optimizer
    assert set(state) >= {"genomes", "genome_lengths"} and "parents" not in state
    assert len(state["genome_lengths"]) == 3 and state["genomes"].size == state["genome_lengths"].sum() <= 3 * 4
