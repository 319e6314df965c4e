"""NS-ES and NSR-ES (Conti et al. 2018): novelty against brute force, one update against the
paper's equations written out, resume, and through the runtime: behaviours from the workers,
worker-count independence, resume with the archive and the meta-population."""

from __future__ import annotations

import json

import numpy as np
import pytest

from es_ray.config import load_config
from es_ray.errors import ConfigError
from es_ray.optimizers.noise import NoiseTable, make_table
from es_ray.optimizers.novelty import NSES, NSRES, novelty
from es_ray.runs import checkpoint as ckpt
from es_ray.runtime.launch import run_training as train
from tests.helpers import bit_identity_runs, quiet, small_cartpole

D, LAM, M = 12, 10, 3


@pytest.mark.unit
def test_novelty_is_the_mean_distance_to_the_k_nearest():
    rng = np.random.default_rng(0)
    archive, queries = rng.normal(size=(15, 4)), rng.normal(size=(6, 4))
    for k in (1, 3, 10, 40):
        expected = [np.mean(sorted(np.linalg.norm(a - q) for a in archive)[: min(k, 15)]) for q in queries]
        assert np.allclose(novelty(queries, archive, k), expected, rtol=1e-9, atol=1e-12)
        # a member's own entry in the archive is not its neighbour
        own = [np.mean(sorted(np.linalg.norm(a - q) for a in archive)[1 : min(k, 14) + 1]) for q in archive[:4]]
        assert np.allclose(novelty(archive[:4], archive, k, exclude_self=True), own, rtol=1e-9, atol=1e-12)


def play(x: np.ndarray) -> tuple[float, np.ndarray]:
    """A toy episode: return −‖x − 1‖², behaviour the first two coordinates."""
    return -float(np.sum((x.astype(np.float64) - 1.0) ** 2)), x[:2].astype(np.float32)


def generation(opt, noise, rng):
    """The runtime's order: the pending parents' behaviour episodes, ask, play, tell."""
    search = opt.search_state()
    pending = opt.behaviour_candidates()
    if pending:
        played = [play(search.write(noise, p, np.empty(D, np.float32))) for p in pending]
        opt.tell_behaviours(pending, [r for r, _ in played], [b for _, b in played])
    offspring = opt.ask(rng)
    played = [play(search.write(noise, p, np.empty(D, np.float32))) for p in offspring]
    return offspring, [r for r, _ in played], [b for _, b in played]


@pytest.mark.unit
@pytest.mark.parametrize("cls,reward_weight", [(NSES, 0.0), (NSRES, 0.5)])
def test_one_update_follows_the_equations(cls, reward_weight):
    noise = NoiseTable(make_table(50_000, 1), D)
    opt = cls(np.zeros(D, np.float32), noise, lam=LAM, sigma=0.1, lr=0.05, meta_population=M, k=2)
    rng = np.random.default_rng(3)
    for _ in range(2):
        opt.tell(*generation(opt, noise, rng))
    before = opt.members.copy()
    offspring, returns, behaviours = generation(opt, noise, rng)
    archive = np.stack(opt.archive).astype(np.float64)  # with the behaviour of the member updated last
    assert len(opt.archive) == M + 2  # all M at first, then the one updated member per generation
    m = opt.selected
    assert all(p.parent == m for p in offspring)
    seen = []
    opt.steppers[m].step = lambda grad, f=opt.steppers[m].step: seen.append(grad.copy()) or f(grad)
    opt.tell(offspring, returns, behaviours)

    # the paper's equations, one offspring at a time
    def ranks(x):
        order = np.argsort(x, kind="stable")
        r = np.empty(len(x))
        r[order] = np.arange(len(x))
        return r / (len(x) - 1) - 0.5

    nov = [np.mean(sorted(np.linalg.norm(b - a) for a in archive)[:2]) for b in np.asarray(behaviours, np.float64)]
    w = (1 - reward_weight) * ranks(np.array(nov)) + reward_weight * ranks(np.array(returns))
    g = sum(w[i] * p.sign * noise.get(p.index).astype(np.float64) for i, p in enumerate(offspring)) / (0.1 * LAM)
    assert np.allclose(seen[0], -g, rtol=1e-5, atol=1e-6)
    changed = [j for j in range(M) if not np.array_equal(opt.members[j], before[j])]
    assert changed == [m] and opt.behaviour_candidates()[0].parent == m


@pytest.mark.unit
def test_selection_favours_the_novel_member():
    noise = NoiseTable(make_table(50_000, 2), D)
    opt = NSES(np.zeros(D, np.float32), noise, lam=LAM, sigma=0.1, meta_population=M, k=1)
    far = np.array([100.0, 100.0], np.float32)
    opt.tell_behaviours(opt.behaviour_candidates(), [0.0] * M, [np.zeros(2, np.float32)] * (M - 1) + [far])
    opt.archive += [np.zeros(2, np.float32)] * 5  # the crowd is at the origin
    picks = [(opt.ask(np.random.default_rng(s)), opt.selected)[1] for s in range(30)]
    assert picks.count(M - 1) == 30  # every other member's novelty is 0


@pytest.mark.unit
def test_resume_through_npz_is_exact(tmp_path):
    noise = NoiseTable(make_table(50_000, 3), D)

    def run(opt, rng, generations):
        for _ in range(generations):
            opt.tell(*generation(opt, noise, rng))
        return opt

    def fresh():
        return NSRES(np.zeros(D, np.float32), noise, lam=LAM, sigma=0.1, meta_population=M, k=3)

    rng = np.random.default_rng(5)
    full = run(fresh(), rng, 6)
    rng = np.random.default_rng(5)
    part = run(fresh(), rng, 3)
    np.savez(tmp_path / "ns.npz", **part.state_dict())
    resumed = fresh()
    resumed.load_state_dict(dict(np.load(tmp_path / "ns.npz", allow_pickle=False)))
    run(resumed, rng, 3)
    assert resumed.members.tobytes() == full.members.tobytes() and len(resumed.archive) == len(full.archive)
    assert resumed.theta.tobytes() == full.theta.tobytes()


@pytest.mark.unit
def test_bad_novelty_parameters_name_their_key():
    with pytest.raises(ConfigError, match="optimizer.behaviour"):
        load_config(None, ["optimizer.name=ns_es", "optimizer.behaviour=pixels"])
    with pytest.raises(ConfigError, match="optimizer.lam"):
        load_config(None, ["optimizer.name=nsr_es", "optimizer.lam=9"])


# ---------------------------------------------------------------- through the runtime


def cartpole_ns(workers: int, generations: int, name: str = "nsr_es"):
    strategy = [f"optimizer.name={name}", "optimizer.lam=10", "optimizer.sigma=0.1", "optimizer.meta_population=3"]
    return small_cartpole([*strategy, "optimizer.k=3"], workers, generations)


def test_novelty_runtime_is_worker_count_independent_and_resumes(kept_actors, tmp_path):
    silent = dict(echo=quiet, actors=kept_actors)
    bit_identity_runs(
        lambda out, n, generations, resume: train(cartpole_ns(n, generations), out, resume=resume, **silent),
        tmp_path,
        workers=(1, 2, 3),
        generations=4,
        stop_after=2,
        stop_on=2,
        resume_on=3,
    )
    rows = [json.loads(line) for line in (tmp_path / "w1" / "metrics.jsonl").read_text().splitlines()]
    assert [r["episodes"] for r in rows] == [10 + 3, 10 + 1, 10 + 1, 10 + 1]  # λ + the parents' behaviour episodes
    state = ckpt.latest_valid(tmp_path / "w1").optimizer
    assert state["archive"].shape == (3 + 3, 4)  # CartPole's final observations: M, then one per generation
    assert state["members"].shape[0] == 3
