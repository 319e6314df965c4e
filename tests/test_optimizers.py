"""The optimizers as plain numpy libraries: formulas, exact updates, and convergence."""
import numpy as np
import pytest

from es_ray.noise import NoiseTable, Perturbation, make_table
from es_ray.optimizers import CanonicalES, OpenAIES, centered_ranks, log_weights


def table(dim, size=1_000_000, seed=0):
    return NoiseTable(make_table(size, seed), dim)


def test_log_weights_formula():
    mu = 5
    w = log_weights(mu)
    raw = [np.log(mu + 0.5) - np.log(i) for i in range(1, mu + 1)]
    np.testing.assert_allclose(w, np.array(raw) / sum(raw))
    assert w.sum() == pytest.approx(1.0)
    assert np.all(np.diff(w) < 0) and np.all(w > 0)
    np.testing.assert_allclose(log_weights(1), [1.0])


def test_canonical_exact_update_by_hand():
    # A 3-D table whose slices are known: ε(0) = [1, 0, 0], ε(1) = [0, 0, 2], ε(2) = [0, 2, 0], ε(3) = [2, 0, 1]
    t = np.array([1, 0, 0, 2, 0, 1], dtype=np.float32)
    noise = NoiseTable(t, 3)
    theta0 = np.array([1.0, 2.0, 3.0], dtype=np.float32)
    opt = CanonicalES(theta0, noise, lam=4, mu=2, sigma=0.5, lr=1.0)
    offspring = [Perturbation(i, +1) for i in range(4)]
    scores = [1.0, 4.0, 3.0, 2.0]  # best: ε(1), then ε(2)
    w1 = (np.log(2.5) - np.log(1)) / ((np.log(2.5) - np.log(1)) + (np.log(2.5) - np.log(2)))
    w2 = 1 - w1
    expected = theta0 + 0.5 * (w1 * np.array([0, 0, 2]) + w2 * np.array([0, 2, 0]))
    step = opt.tell(offspring, scores)
    np.testing.assert_allclose(opt.theta, expected, rtol=1e-6)
    np.testing.assert_allclose(step, expected - theta0, rtol=1e-6)


def test_canonical_nan_scores_rank_worst():
    t = np.array([1, 0, 0, 2, 0, 1], dtype=np.float32)
    opt = CanonicalES(np.zeros(3, np.float32), NoiseTable(t, 3), lam=4, mu=1, sigma=1.0)
    opt.tell([Perturbation(i, +1) for i in range(4)], [np.nan, 0.5, np.inf, -3.0])
    np.testing.assert_allclose(opt.theta, [0, 0, 2])  # only ε(1) (score 0.5) is recombined


def test_openai_nan_and_inf_rank_worst():
    from es_ray.optimizers.base import sanitize

    s = sanitize([1.0, np.nan, np.inf, -np.inf, -5.0])
    r = centered_ranks(s)
    assert r[0] == 0.5 and r[4] == 0.25 and max(r[1], r[2], r[3]) < 0.25


def test_centered_ranks():
    r = centered_ranks(np.array([3.0, -1.0, 10.0, 0.0]))
    np.testing.assert_allclose(r, [1 / 6, -0.5, 0.5, -1 / 6])
    assert r.min() == -0.5 and r.max() == 0.5


def test_openai_mirrored_sampling():
    opt = OpenAIES(np.zeros(10, np.float32), table(10), lam=6, sigma=0.1)
    offspring = opt.ask(np.random.default_rng(0))
    assert [p.sign for p in offspring] == [1, -1] * 3
    assert [p.index for p in offspring[::2]] == [p.index for p in offspring[1::2]]


def test_openai_gradient_aligns_with_true_gradient():
    dim, lam = 20, 1000  # ranks lose some information: cosine ≈ 0.98 at d = 20, ≈ 0.91 at d = 100
    a = np.random.default_rng(1).standard_normal(dim)  # F(x) = a·x, ∇F = a
    noise = table(dim, size=5_000_000)
    opt = OpenAIES(np.zeros(dim, np.float32), noise, lam=lam, sigma=0.1, lr=0.01, step="sgd",
                   momentum=0.0, weight_decay=0.0)
    offspring = opt.ask(np.random.default_rng(2))
    step = opt.tell(offspring, [float(a @ opt.candidate(p)) for p in offspring])
    # SGD without momentum: step = lr · (1 − 0) · g, so the step is the gradient estimate.
    cosine = step @ a / (np.linalg.norm(step) * np.linalg.norm(a))
    assert cosine > 0.95


def test_openai_batched_sum_equals_plain_sum():
    dim = 37
    noise = table(dim)
    offspring = OpenAIES(np.zeros(dim, np.float32), noise, lam=50, sigma=0.1).ask(np.random.default_rng(3))
    scores = np.random.default_rng(4).standard_normal(50)
    results = []
    for batch in (1, 7, 1000):
        opt = OpenAIES(np.zeros(dim, np.float32), noise, lam=50, sigma=0.1, step="sgd", momentum=0.0,
                       weight_decay=0.0, lr=1.0, batch_size=batch)
        results.append(opt.tell(offspring, scores))
    r = centered_ranks(scores)
    plain = sum(r[k] * p.sign * noise.get(p.index) for k, p in enumerate(offspring)) / (0.1 * 50)
    for step in results:
        np.testing.assert_allclose(step, plain, rtol=1e-4, atol=1e-6)


def sphere(x):
    return float(np.sum(np.asarray(x, np.float64) ** 2))


def rosenbrock(x):
    x = np.asarray(x, np.float64)
    return float(np.sum(100 * (x[1:] - x[:-1] ** 2) ** 2 + (1 - x[:-1]) ** 2))


def minimise(opt, f, generations, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(generations):
        offspring = opt.ask(rng)
        opt.tell(offspring, [-f(opt.candidate(p)) for p in offspring])
    return f(opt.theta)


@pytest.mark.parametrize("csa", [False, True])
def test_canonical_minimises_sphere_50d(csa):
    x0 = np.ones(50, np.float32)
    opt = CanonicalES(x0, table(50), lam=40, mu=10, sigma=0.05, csa=csa)
    final = minimise(opt, sphere, 600)
    assert final < 1e-2 * sphere(x0)
    if csa:
        assert final < 1e-8  # σ shrinks with the distance, so the convergence is linear
        assert opt.sigma < 0.05


def test_canonical_minimises_rosenbrock_10d():
    x0 = np.zeros(10, np.float32)
    opt = CanonicalES(x0, table(10), lam=40, mu=10, sigma=0.3, csa=True)
    assert minimise(opt, rosenbrock, 1500) < 0.1  # from f(0) = 9


def test_openai_minimises_sphere_50d():
    x0 = np.ones(50, np.float32)
    opt = OpenAIES(x0, table(50), lam=40, sigma=0.05, lr=0.05, weight_decay=0.0)
    assert minimise(opt, sphere, 600) < 1e-2 * sphere(x0)


def test_openai_minimises_rosenbrock_10d():
    x0 = np.zeros(10, np.float32)
    opt = OpenAIES(x0, table(10), lam=40, sigma=0.02, lr=0.01, weight_decay=0.0)
    assert minimise(opt, rosenbrock, 1500) < 3.0  # from f(0) = 9, along the curved valley


@pytest.mark.parametrize("make", [
    lambda x0, nt: CanonicalES(x0, nt, lam=10, mu=3, sigma=0.2, csa=True),
    lambda x0, nt: OpenAIES(x0, nt, lam=10, sigma=0.2, step="adam"),
    lambda x0, nt: OpenAIES(x0, nt, lam=10, sigma=0.2, step="sgd"),
])
def test_state_dict_round_trip_continues_identically(make):
    nt = table(8)
    a = make(np.ones(8, np.float32), nt)
    minimise(a, sphere, 5)
    b = make(np.zeros(8, np.float32), nt)
    b.load_state_dict(a.state_dict())
    minimise(a, sphere, 5, seed=9)
    minimise(b, sphere, 5, seed=9)
    assert a.theta.tobytes() == b.theta.tobytes() and a.sigma == b.sigma


def test_tell_checks_population_size():
    opt = CanonicalES(np.zeros(4, np.float32), table(4), lam=4, mu=2, sigma=0.1)
    with pytest.raises(ValueError, match="λ = 4"):
        opt.tell([Perturbation(0, 1)], [1.0])
