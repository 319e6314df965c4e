"""Low-rank perturbations (es_ray.optimizers.lowrank): the layout, updates from the factors against ε
materialised offspring by offspring, and Canonical / OpenAI ES steps written out by hand."""

import numpy as np
import pytest

from es_ray.config import load_config
from es_ray.optimizers.canonical import CanonicalES
from es_ray.optimizers.estimators import centered_ranks, log_weights
from es_ray.optimizers.lowrank import LowRankLayout, LowRankNoise, make_noise
from es_ray.optimizers.noise import NoiseTable, Perturbation, make_table
from es_ray.optimizers.openai import OpenAIES

pytestmark = pytest.mark.unit  # the fast tier: no Ray, no subprocess, no emulator

# A small net with every kind of block: a convolution, its VBN shift, a linear layer, a bias.
SHAPES = [(6, 3, 4, 4), (6,), (5, 24), (5,)]


def layout_and_noise(rank: int, size: int = 200_000):
    layout = LowRankLayout(SHAPES, rank)
    return layout, LowRankNoise(make_table(size, seed=3), layout)


def materialised(z: np.ndarray, rank: int) -> np.ndarray:
    """ε written out block by block from the slice z, in float64, without es_ray.optimizers.lowrank."""
    parts, at = [], 0
    for shape in SHAPES:
        if len(shape) == 1:
            parts.append(z[at : at + shape[0]].astype(np.float64))
            at += shape[0]
            continue
        rows, cols = shape[0], int(np.prod(shape[1:]))
        a = z[at : at + rows * rank].reshape(rows, rank).astype(np.float64)
        b = z[at + rows * rank : at + rank * (rows + cols)].reshape(cols, rank).astype(np.float64)
        parts.append((a @ b.T / np.sqrt(rank)).ravel())
        at += rank * (rows + cols)
    return np.concatenate(parts)


@pytest.mark.parametrize("rank", [1, 3])
def test_layout_reads_factors_and_vectors_from_one_slice(rank):
    layout, noise = layout_and_noise(rank)
    assert layout.dim == 6 * 48 + 6 + 5 * 24 + 5
    assert layout.noise_dim == rank * (6 + 48) + 6 + rank * (5 + 24) + 5
    assert noise.dim == layout.dim
    eps = noise.get(1234)
    np.testing.assert_allclose(eps, materialised(noise.slice(1234), rank), rtol=1e-5, atol=1e-6)
    conv = eps[: 6 * 48].reshape(6, 48)
    assert np.linalg.matrix_rank(conv.astype(np.float64), tol=1e-4) == rank  # float32 rounding aside
    assert np.array_equal(eps[6 * 48 : 6 * 48 + 6], noise.slice(1234)[rank * 54 : rank * 54 + 6])
    # indices are drawn so that a whole slice fits, not a whole d-vector
    idx = noise.sample_indices(np.random.default_rng(0), 10_000)
    assert idx.max() <= noise.table.size - layout.noise_dim


def test_the_nature_network_reads_a_slice_of_6354_numbers():
    from es_ray.policies.networks import NaturePolicy

    layout = LowRankLayout(NaturePolicy(4, 6).param_shapes(), rank=1)
    assert (layout.dim, layout.noise_dim) == (1_687_212, 6_354)
    assert [b.is_matrix for b in layout.blocks] == [True, False] * 5 + [False]  # the last VBN's scale


def test_lowrank_entries_have_unit_variance():
    layout = LowRankLayout([(512, 3136)], rank=1)
    noise = LowRankNoise(make_table(2_000_000, seed=0), layout)
    eps = np.concatenate([noise.get(int(i)) for i in (0, 50_000, 900_000)])
    assert abs(eps.mean()) < 0.01 and abs(eps.var() - 1) < 0.05


@pytest.mark.parametrize("rank", [1, 2])
def test_update_from_factors_equals_sum_of_materialised_noise(rank):
    _, noise = layout_and_noise(rank)
    rng = np.random.default_rng(1)
    indices = noise.sample_indices(rng, 17)
    coeffs = rng.standard_normal(17)
    expected = sum(c * materialised(noise.slice(int(i)), rank) for i, c in zip(indices, coeffs, strict=True))
    np.testing.assert_allclose(noise.weighted_sum(indices, coeffs), expected, rtol=1e-4, atol=1e-5)


def test_full_rank_noise_is_the_plain_table():
    table = make_table(10_000, seed=0)
    noise = make_noise(table, SHAPES, "full")
    assert type(noise) is NoiseTable and noise.dim == sum(int(np.prod(s)) for s in SHAPES)
    coeffs = [0.5, -0.25]
    expected = np.float32(0.5) * noise.get(7) + np.float32(-0.25) * noise.get(99)
    assert np.array_equal(noise.weighted_sum([7, 99], coeffs), expected)


def test_canonical_step_against_the_paper_with_lowrank_noise():
    _, noise = layout_and_noise(rank=2)
    theta0 = np.random.default_rng(2).standard_normal(noise.dim).astype(np.float32)
    opt = CanonicalES(theta0, noise, lam=8, mu=3, sigma=0.05, lr=0.7)
    offspring = opt.ask(np.random.default_rng(3))
    scores = np.random.default_rng(4).standard_normal(8)
    opt.tell(offspring, scores)
    best = np.argsort(-scores)[:3]
    z = sum(w * materialised(noise.slice(offspring[k].index), 2) for w, k in zip(log_weights(3), best, strict=True))
    np.testing.assert_allclose(opt.theta, theta0 + 0.7 * 0.05 * z, rtol=1e-5, atol=1e-6)


def test_openai_gradient_against_the_paper_with_lowrank_noise():
    _, noise = layout_and_noise(rank=1)
    theta0 = np.zeros(noise.dim, dtype=np.float32)
    opt = OpenAIES(theta0, noise, lam=10, sigma=0.1, lr=0.01, step="sgd", momentum=0.0, weight_decay=0.0)
    offspring = opt.ask(np.random.default_rng(5))
    scores = np.random.default_rng(6).standard_normal(10)
    opt.tell(offspring, scores)
    r = centered_ranks(scores)
    terms = [ri * p.sign * materialised(noise.slice(p.index), 1) for ri, p in zip(r, offspring, strict=True)]
    g = sum(terms) / (0.1 * 10)
    np.testing.assert_allclose(opt.theta, 0.01 * g, rtol=1e-4, atol=1e-7)  # SGD: θ_1 = θ_0 − lr·(−g)


def test_a_perturbed_candidate_is_theta_plus_sign_sigma_epsilon():
    _, noise = layout_and_noise(rank=1)
    theta = np.ones(noise.dim, dtype=np.float32)
    out = np.empty_like(theta)
    noise.perturb(theta, Perturbation(500, -1), 0.2, out)
    np.testing.assert_allclose(out, 1 - 0.2 * materialised(noise.slice(500), 1), rtol=1e-5, atol=1e-6)


def test_noise_and_rank_are_checked_config_keys():
    from es_ray.errors import ConfigError

    cfg = load_config(None, ["optimizer.noise=lowrank", "optimizer.rank=2"])
    assert cfg.optimizer.params.noise == "lowrank" and cfg.optimizer.params.rank == 2
    with pytest.raises(ConfigError, match="optimizer.noise"):
        load_config(None, ["optimizer.noise=sparse"])
    with pytest.raises(ConfigError, match="optimizer.rank"):
        load_config(None, ["optimizer.noise=lowrank", "optimizer.rank=0"])
