"""Canonical ES steps θ a block at a time (`accumulate`), so that its update holds no d-vector
besides θ: the same bits as the sum made whole, for every kind of noise, and as the update
written out step by step on whole arrays."""

import math

import numpy as np
import pytest

from es_ray.optimizers import noise as noise_module
from es_ray.optimizers.canonical import CanonicalES, path_norm
from es_ray.optimizers.counter_noise import CounterNoise
from es_ray.optimizers.estimators import log_weights
from es_ray.optimizers.lowrank import CounterLowRankNoise, LowRankLayout, LowRankNoise
from es_ray.optimizers.noise import NoiseTable, make_table

pytestmark = pytest.mark.unit

SHAPES = [(300, 7), (1000,), (5, 4, 3), (1,)]  # several layers, one wider than a block
DIM = sum(int(np.prod(s)) for s in SHAPES)


@pytest.fixture
def small_blocks(monkeypatch):
    """Blocks of 256 entries, so that layers span several and a block ends mid-layer."""
    monkeypatch.setattr(noise_module, "SUM_BLOCK", 256)
    import es_ray.optimizers.counter_noise as counter

    monkeypatch.setattr(counter, "SUM_BLOCK", 256)
    import es_ray.optimizers.lowrank as lowrank

    monkeypatch.setattr(lowrank, "SUM_BLOCK", 256)


def noises():
    table = make_table(DIM + 5000, 3)
    layout = LowRankLayout(SHAPES, 2)
    return {
        "table": NoiseTable(table, DIM),
        "counter": CounterNoise(11, SHAPES),
        "lowrank": LowRankNoise(table, layout),
        "counter lowrank": CounterLowRankNoise(11, layout),
    }


def gathered(noise, indices, coeffs) -> np.ndarray:
    out, seen = np.full(noise.dim, np.nan, np.float32), []

    def visit(lo, hi, z):
        seen.append((lo, hi))
        out[lo:hi] = z

    noise.accumulate(indices, coeffs, visit)
    spans = sorted(seen)
    assert spans[0][0] == 0 and spans[-1][1] == noise.dim
    assert all(a[1] == b[0] for a, b in zip(spans, spans[1:], strict=False))  # disjoint, no gap
    # a visit's temporaries are a block's, never a whole layer's (a language model's embedding)
    assert max(hi - lo for lo, hi in spans) <= noise_module.SUM_BLOCK
    return out


@pytest.mark.parametrize("kind", ["table", "counter", "lowrank", "counter lowrank"])
def test_the_blocks_are_the_whole_sum_to_the_bit(kind, small_blocks, monkeypatch):
    import es_ray.optimizers.counter_noise as counter

    monkeypatch.setattr(counter, "SUM_THREADED_FROM", 1)  # the layers over threads, as at a large θ
    noise = noises()[kind]
    rng = np.random.default_rng(0)
    indices = noise.sample_indices(rng, 5)
    coeffs = rng.standard_normal(5)
    whole = noise.weighted_sum(indices, coeffs)
    assert np.array_equal(gathered(noise, indices, coeffs).view(np.uint32), whole.view(np.uint32))


@pytest.mark.parametrize("kind", ["table", "counter"])
@pytest.mark.parametrize("csa", [False, True])
def test_canonical_steps_as_the_update_written_on_whole_arrays(kind, csa, small_blocks):
    """Three generations against Algorithm 2 written out by hand on whole arrays (ε made whole,
    the CSA path and σ as Hansen & Ostermeier's rule reads): θ to the bit, σ and the returned
    step norm to float precision."""
    noise = noises()[kind]
    theta0 = np.random.default_rng(1).standard_normal(DIM).astype(np.float32)
    opt = CanonicalES(theta0.copy(), noise, lam=6, mu=3, sigma=0.1, lr=0.5, csa=csa)
    theta, path, sigma = theta0.copy(), np.zeros(DIM, np.float32), 0.1
    w = log_weights(3)
    mu_eff = 1 / np.sum(w**2)
    c = (mu_eff + 2) / (DIM + mu_eff + 5)
    damp = 1 + 2 * max(0.0, np.sqrt((mu_eff - 1) / (DIM + 1)) - 1) + c
    chi = np.sqrt(DIM) * (1 - 1 / (4 * DIM) + 1 / (21 * DIM * DIM))
    rng, scores = np.random.default_rng(2), np.random.default_rng(3)
    for _ in range(3):
        offspring = opt.ask(rng)
        s = scores.standard_normal(len(offspring))
        best = np.argsort(-s, kind="stable")[:3]
        z = np.zeros(DIM, np.float32)
        for wj, k in zip(w, best, strict=True):
            z += np.float32(wj * offspring[k].sign) * noise.get(offspring[k].index)
        if csa:
            path = path * np.float32(1 - c) + np.float32(np.sqrt(c * (2 - c) * mu_eff)) * z
        step = z * np.float32(0.5 * sigma)
        theta = theta + step
        norm = opt.tell(offspring, s)
        if csa:
            sigma *= math.exp(c / damp * (np.linalg.norm(path.astype(np.float64)) / chi - 1))
        assert np.array_equal(opt.theta.view(np.uint32), theta.view(np.uint32))
        assert norm == pytest.approx(float(np.linalg.norm(step.astype(np.float64))), rel=1e-5)
        assert opt.sigma == pytest.approx(sigma, rel=1e-12)
    assert path_norm(opt.path) == pytest.approx(float(np.linalg.norm(path.astype(np.float64))), rel=1e-12)


@pytest.mark.parametrize("kind", ["table", "counter", "lowrank"])
@pytest.mark.parametrize("rule", ["adam", "sgd"])
def test_openai_es_one_term_at_a_time_steps_as_on_whole_arrays(kind, rule, small_blocks):
    """OpenAI ES with batch_size 1 (the Countdown config's) steps θ a block at a time: θ and the
    rule's state to the bit against the whole-array rule (its sum made by `weighted_sum`)."""
    from es_ray.optimizers.openai import OpenAIES

    noise = noises()[kind]
    theta0 = np.random.default_rng(4).standard_normal(DIM).astype(np.float32)
    opt = OpenAIES(theta0.copy(), noise, lam=6, sigma=0.05, lr=0.01, step=rule, momentum=0.8, batch_size=1)
    theta, m, v = theta0.copy(), np.zeros(DIM, np.float32), np.zeros(DIM, np.float32)
    rng, scores = np.random.default_rng(5), np.random.default_rng(6)
    for t in range(1, 4):
        offspring = opt.ask(rng)
        plan = opt.plan(offspring, scores.standard_normal(len(offspring)), t)
        g = noise.weighted_sum(plan.indices, plan.coeffs, 1) / np.float32(plan.scale)
        grad = -g + np.float32(0.005) * theta
        if rule == "adam":
            a = 0.01 * np.sqrt(1 - 0.999**t) / (1 - 0.9**t)
            m = m * np.float32(0.9) + (1 - 0.9) * grad
            v = v * np.float32(0.999) + (1 - 0.999) * (grad * grad)
            change = (-a * m / (np.sqrt(v) + 1e-8)).astype(np.float32)
        else:
            v = v * np.float32(0.8) + (1 - 0.8) * grad
            change = (-0.01 * v).astype(np.float32)
        theta = theta + change
        norm = opt.apply(plan)
        assert np.array_equal(opt.theta.view(np.uint32), theta.view(np.uint32))
        assert norm == pytest.approx(float(np.linalg.norm(change.astype(np.float64))), rel=1e-5)
