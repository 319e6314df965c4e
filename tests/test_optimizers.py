"""The optimizers as plain numpy libraries: formulas, exact updates, and convergence."""

import dataclasses

import numpy as np
import pytest

from es_ray.optimizers import SNES, CanonicalES, OpenAIES, SepCMAES, centered_ranks, log_weights
from es_ray.optimizers.noise import NoiseTable, Perturbation, make_table

pytestmark = pytest.mark.unit  # the fast tier: no Ray, no subprocess, no emulator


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
    step_norm = opt.tell(offspring, scores)  # θ is stepped in place, a block at a time: the norm comes back
    np.testing.assert_allclose(opt.theta, expected, rtol=1e-6)
    assert step_norm == pytest.approx(np.linalg.norm(expected - theta0), rel=1e-6)


def test_canonical_nan_scores_rank_worst():
    t = np.array([1, 0, 0, 2, 0, 1], dtype=np.float32)
    opt = CanonicalES(np.zeros(3, np.float32), NoiseTable(t, 3), lam=4, mu=1, sigma=1.0)
    opt.tell([Perturbation(i, +1) for i in range(4)], [np.nan, 0.5, np.inf, -3.0])
    np.testing.assert_allclose(opt.theta, [0, 0, 2])  # only ε(1) (score 0.5) is recombined


def test_openai_nan_and_inf_rank_worst():
    """An OpenAIES told NaN and ±inf scores steps exactly as if those offspring had scored
    worst: ranks by hand, g by hand, one SGD step without momentum or decay."""
    t = np.array([1, 0, 0, 2, 0, 1], dtype=np.float32)  # ε(0) = [1, 0, 0], ε(3) = [2, 0, 1]
    noise = NoiseTable(t, 3)
    opt = OpenAIES(np.zeros(3, np.float32), noise, lam=4, sigma=0.5, lr=1.0, step="sgd", momentum=0.0, weight_decay=0.0)
    offspring = [Perturbation(0, +1), Perturbation(0, -1), Perturbation(3, +1), Perturbation(3, -1)]
    opt.tell(offspring, [1.0, np.nan, np.inf, -5.0])
    # worst first: NaN (position 1), inf (position 2, ties keep position order), -5, then 1.0
    ranks = np.array([3, 0, 1, 2]) / 3 - 0.5
    g = ((ranks[0] - ranks[1]) * np.array([1, 0, 0]) + (ranks[2] - ranks[3]) * np.array([2, 0, 1])) / (0.5 * 4)
    np.testing.assert_allclose(opt.theta, g, rtol=1e-6)  # SGD(momentum 0): θ ← θ − lr·(−g)
    assert opt.theta[0] > 0 > opt.theta[2]  # towards the finite best (+ε(0)), away from +ε(3)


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
    opt = OpenAIES(
        np.zeros(dim, np.float32), noise, lam=lam, sigma=0.1, lr=0.01, step="sgd", momentum=0.0, weight_decay=0.0
    )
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
        opt = OpenAIES(
            np.zeros(dim, np.float32),
            noise,
            lam=50,
            sigma=0.1,
            step="sgd",
            momentum=0.0,
            weight_decay=0.0,
            lr=1.0,
            batch_size=batch,
        )
        opt.tell(offspring, scores)
        results.append(opt.theta.copy())  # θ₀ = 0 and lr 1: θ is the step (batch 1 returns only its norm)
    r = centered_ranks(scores)
    plain = sum(r[k] * p.sign * noise.get(p.index) for k, p in enumerate(offspring)) / (0.1 * 50)
    for step in results:
        np.testing.assert_allclose(step, plain, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("step", ["adam", "sgd"])
def test_openai_steps_theta_in_slices_with_the_whole_arrays_bits(step):
    """θ is stepped one slice at a time (es_ray.optimizers.openai.SLICE entries) to keep the
    update's temporaries small: over 3 steps it equals, to the bit, the rule written on whole
    arrays (here by hand), with weight decay, across 3 slices and a partial one."""
    from es_ray.optimizers.counter_noise import CounterNoise
    from es_ray.optimizers.openai import SLICE

    shapes = [(SLICE + 1000,), (SLICE, 2), (7,)]
    dim = sum(int(np.prod(s)) for s in shapes)
    theta0 = np.random.default_rng(0).standard_normal(dim).astype(np.float32)
    noise = CounterNoise(5, shapes)
    opt = OpenAIES(theta0, noise, lam=6, sigma=0.05, lr=0.01, step=step, weight_decay=0.005, momentum=0.8)
    theta, m, v = theta0.copy(), np.zeros(dim, np.float32), np.zeros(dim, np.float32)
    rng, scores_rng = np.random.default_rng(1), np.random.default_rng(2)
    for t in range(1, 4):
        offspring = opt.ask(rng)
        plan = opt.plan(offspring, scores_rng.standard_normal(len(offspring)), t)
        g = noise.weighted_sum(plan.indices, plan.coeffs, 32) / np.float32(plan.scale)
        grad = -g + np.float32(0.005) * theta
        if step == "adam":
            a = 0.01 * np.sqrt(1 - 0.999**t) / (1 - 0.9**t)
            m = m * np.float32(0.9) + (1 - 0.9) * grad
            v = v * np.float32(0.999) + (1 - 0.999) * (grad * grad)
            change = (-a * m / (np.sqrt(v) + 1e-8)).astype(np.float32)
        else:
            v = v * np.float32(0.8) + (1 - 0.8) * grad
            change = (-0.01 * v).astype(np.float32)
        theta = theta + change
        returned = opt.apply(plan)
        assert np.array_equal(returned.view(np.uint32), change.view(np.uint32))
        assert np.array_equal(opt.theta.view(np.uint32), theta.view(np.uint32))


def test_openai_steps_theta_whole_with_a_rule_that_has_only_step():
    """A step rule that declares elementwise = False and has only `step(grad)` (a plug-in's, or
    ClipUp, which needs the whole gradient's norm) gets the whole gradient −g + c·θ at once, and
    θ moves by what it returns."""
    from es_ray.optimizers.openai import SLICE

    seen = []

    class WholeRule:
        elementwise = False

        def step(self, grad):
            seen.append(grad.copy())
            return np.float32(-0.5) * grad

    dim = SLICE + 10
    noise = table(dim, size=dim + 1000)
    theta0 = np.random.default_rng(0).standard_normal(dim).astype(np.float32)
    opt = OpenAIES(theta0, noise, lam=4, sigma=0.1, weight_decay=0.01)
    opt.stepper = WholeRule()
    offspring = opt.ask(np.random.default_rng(1))
    plan = opt.plan(offspring, [3.0, 1.0, 0.0, 2.0], 0)
    g = noise.weighted_sum(plan.indices, plan.coeffs, 32) / np.float32(plan.scale)
    expected_grad = -g + np.float32(0.01) * theta0
    step = opt.apply(plan)
    assert len(seen) == 1 and np.array_equal(seen[0], expected_grad)
    assert np.array_equal(step, np.float32(-0.5) * expected_grad)
    assert np.array_equal(opt.theta, theta0 + step)


def starter_update_by_hand(theta0, eps, returns, sigma, stepsize, l2coeff, generations):
    """The OpenAI ES starter's update written out (es_distributed/es.py and optimizers.py):
    centered ranks over all 2n returns, g = Σ (r⁺ − r⁻) ε / (2n) with no 1/σ, then its Adam
    on −g + l2coeff·θ. `eps[t]` is (n, d), `returns(t, θ, eps)` is (n, 2) = [F(θ+σε), F(θ−σε)]."""
    theta = theta0.astype(np.float32).copy()
    m = np.zeros_like(theta)
    v = np.zeros_like(theta)
    beta1, beta2, epsilon = 0.9, 0.999, 1e-8
    for t in range(generations):
        r = returns(t, theta, eps[t])
        ranks = np.empty(r.size, dtype=int)
        ranks[r.ravel().argsort(kind="stable")] = np.arange(r.size)
        proc = (ranks.reshape(r.shape) / (r.size - 1) - 0.5).astype(np.float32)
        g = np.dot(proc[:, 0] - proc[:, 1], eps[t]).astype(np.float32) / r.size
        globalg = -g + l2coeff * theta
        a = stepsize * np.sqrt(1 - beta2 ** (t + 1)) / (1 - beta1 ** (t + 1))
        m = beta1 * m + (1 - beta1) * globalg
        v = beta2 * v + (1 - beta2) * (globalg * globalg)
        theta = theta + (-a * m / (np.sqrt(v) + epsilon))
    return theta


def test_paper_openai_configs_make_the_starter_update():
    """Every configs/paper/*_openai.yaml builds the starter's update: 20 generations on a toy
    problem with θ of order 1 against the starter's formulas computed by hand."""
    from pathlib import Path

    from es_ray.config import OptimizerConfig, load_config
    from es_ray.optimizers import make_optimizer

    dim, generations = 6, 20
    target = np.linspace(-1, 2, dim)

    def f(x):
        return -float(np.sum((np.asarray(x, np.float64) - target) ** 2))

    paths = sorted((Path(__file__).resolve().parents[1] / "configs" / "paper").glob("*_openai.yaml"))
    assert len(paths) == 8
    for path in paths:
        cfg = load_config(path, ["optimizer.lam=10"]).optimizer  # λ 798 → 10 for a toy problem
        keys = cfg.params
        assert (keys.sigma, keys.lr, keys.step, keys.weight_decay) == (0.02, 0.01, "adam", 0.005)
        theta0 = np.ones(dim, np.float32)
        noise = table(dim, size=10_000)
        opt = make_optimizer(cfg, theta0, noise)
        rng = np.random.default_rng(0)
        eps = []
        for _ in range(generations):
            offspring = opt.ask(rng)
            eps.append(np.stack([noise.get(p.index) for p in offspring[::2]]))
            opt.tell(offspring, [f(opt.candidate(p)) for p in offspring])

        def returns(t, theta, e, sigma=keys.sigma):  # F at the hand-computed θ ± σε
            return np.array([[f(theta + np.float32(sigma) * x), f(theta - np.float32(sigma) * x)] for x in e])

        expected = starter_update_by_hand(theta0, eps, returns, keys.sigma, keys.lr, keys.weight_decay, generations)
        np.testing.assert_allclose(opt.theta, expected, rtol=1e-5, atol=1e-6)
        assert np.abs(opt.theta - theta0).max() > 0.1  # it moved: the comparison is not vacuous
    # The paper's 1/σ instead changes θ visibly: the decay is 50× weaker relative to g.
    paper = OptimizerConfig("openai", dataclasses.replace(cfg.params, divide_by_sigma=True))
    opt = make_optimizer(paper, theta0, noise)
    rng = np.random.default_rng(0)
    for _ in range(generations):
        offspring = opt.ask(rng)
        opt.tell(offspring, [f(opt.candidate(p)) for p in offspring])
    assert np.abs(opt.theta - expected).max() > 1e-3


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


@pytest.mark.parametrize(
    "make",
    [
        lambda x0, nt: SepCMAES(x0, nt, lam=10, sigma=0.2),
        lambda x0, nt: SNES(x0, nt, lam=10, sigma=0.2),
        lambda x0, nt: CanonicalES(x0, nt, lam=10, mu=3, sigma=0.2, csa=True),
        lambda x0, nt: OpenAIES(x0, nt, lam=10, sigma=0.2, step="adam"),
        lambda x0, nt: OpenAIES(x0, nt, lam=10, sigma=0.2, step="sgd"),
    ],
)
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


# ----------------------------------------------------------------------------- per-coordinate strategies
def test_diagonal_search_writes_mean_plus_scaled_noise():
    from es_ray.optimizers.search import DiagonalSearch

    noise = NoiseTable(np.array([1, -2, 3, 0.5, 4], dtype=np.float32), 3)
    search = DiagonalSearch(np.array([1, 1, 1], np.float32), np.array([0.1, 0.2, 0.3], np.float32))
    out = np.empty(3, np.float32)
    np.testing.assert_allclose(search.write(noise, Perturbation(1, +1), out), [1 - 0.2, 1 + 0.6, 1 + 0.15], rtol=1e-6)
    np.testing.assert_allclose(search.write(noise, Perturbation(1, -1), out), [1 + 0.2, 1 - 0.6, 1 - 0.15], rtol=1e-6)
    assert search.write(noise, Perturbation(0, 0), out).tolist() == [1, 1, 1]


def test_snes_one_update_by_hand():
    """Utilities, ∇μ, ∇σ and the two updates of Schaul et al. (2011) written out for λ = 4."""
    t = np.array([1, 0, 0, 2, 0, 1, -1], dtype=np.float32)  # ε(i) = t[i : i + 2]
    noise = NoiseTable(t, 2)
    opt = SNES(np.array([0.5, -0.5], np.float32), noise, lam=4, sigma=0.3, lr_sigma=0.2)
    offspring = [Perturbation(i, +1) for i in (0, 2, 3, 5)]
    opt.tell(offspring, [1.0, 4.0, 2.0, 3.0])  # best first: 2, 5, 3, 0
    raw = np.maximum(0, np.log(3) - np.log([1, 2, 3, 4]))
    u = raw / raw.sum() - 0.25
    eps = {i: t[i : i + 2].astype(np.float64) for i in (0, 2, 3, 5)}
    order = [2, 5, 3, 0]
    grad_mu = sum(u[k] * eps[i] for k, i in enumerate(order))
    grad_sigma = sum(u[k] * (eps[i] ** 2 - 1) for k, i in enumerate(order))
    np.testing.assert_allclose(opt.theta, np.array([0.5, -0.5]) + 0.3 * grad_mu, rtol=1e-6)
    np.testing.assert_allclose(opt.scale, 0.3 * np.exp(0.2 / 2 * grad_sigma), rtol=1e-6)


def test_sep_cma_one_update_by_hand():
    """Mean, paths, diagonal covariance and σ of Ros & Hansen (2008) after one generation."""
    d, lam, mu = 3, 6, 3
    noise = table(d, size=1000)
    opt = SepCMAES(np.zeros(d, np.float32), noise, lam=lam, sigma=0.5)
    offspring = opt.ask(np.random.default_rng(0))
    scores = [-float(np.sum((opt.candidate(p) - 1.0) ** 2)) for p in offspring]
    opt.tell(offspring, scores)
    w = np.log(mu + 0.5) - np.log(np.arange(1, mu + 1))
    w /= w.sum()
    mu_eff = 1 / np.sum(w**2)
    best = np.argsort(-np.array(scores), kind="stable")[:mu]
    z = np.stack([noise.get(offspring[k].index).astype(np.float64) for k in best])
    z_w, z2_w = w @ z, w @ z**2
    cs = (mu_eff + 2) / (d + mu_eff + 5)
    ds = 1 + 2 * max(0, np.sqrt((mu_eff - 1) / (d + 1)) - 1) + cs
    cc = (4 + mu_eff / d) / (d + 4 + 2 * mu_eff / d)
    c1 = 2 / ((d + 1.3) ** 2 + mu_eff) * (d + 2) / 3
    cmu = min(1 - c1, 2 * (mu_eff - 2 + 1 / mu_eff) / ((d + 2) ** 2 + mu_eff) * (d + 2) / 3)
    chi = np.sqrt(d) * (1 - 1 / (4 * d) + 1 / (21 * d * d))
    p_sigma = np.sqrt(cs * (2 - cs) * mu_eff) * z_w
    h = np.linalg.norm(p_sigma) / np.sqrt(1 - (1 - cs) ** 2) < (1.4 + 2 / (d + 1)) * chi
    p_c = h * np.sqrt(cc * (2 - cc) * mu_eff) * z_w
    cov = (1 - c1 - cmu + (1 - h) * c1 * cc * (2 - cc)) + c1 * p_c**2 + cmu * z2_w
    np.testing.assert_allclose(opt.theta, 0.5 * z_w, rtol=1e-5)
    np.testing.assert_allclose(opt.path_sigma, p_sigma, rtol=1e-5)
    np.testing.assert_allclose(opt.cov, cov, rtol=1e-5)
    assert opt.sigma == pytest.approx(0.5 * np.exp(cs / ds * (np.linalg.norm(p_sigma) / chi - 1)), rel=1e-6)


D = 20
ELLIPSOID_WEIGHTS = 10 ** (6 * np.arange(D) / (D - 1))


def ellipsoid(x):
    return float(np.sum(ELLIPSOID_WEIGHTS * np.asarray(x, np.float64) ** 2))


def evaluations_to(opt, f, target=1e-8, seed=0, budget=30_000):
    """Function evaluations until the best offspring of a generation is below `target`."""
    rng, evals = np.random.default_rng(seed), 0
    while evals < budget:
        offspring = opt.ask(rng)
        scores = [-f(opt.candidate(p)) for p in offspring]
        evals += len(offspring)
        opt.tell(offspring, scores)
        if -max(scores) < target:
            return evals
    return budget


POPSIZE = 4 + int(3 * np.log(D))  # the default of both references at d = 20: 12


@pytest.mark.parametrize("f", [sphere, ellipsoid])
def test_sep_cma_es_matches_pycma_diagonal(f):
    """Evaluations to 1e-8 on 20-D sphere and ellipsoid: es_ray's sep-CMA-ES within 25 % of pycma
    with CMA_diagonal=True, from the same start, σ_0 and λ (medians of 3 seeds)."""
    import cma

    noise = table(D, size=2_000_000)
    ours = [evaluations_to(SepCMAES(np.ones(D, np.float32), noise, POPSIZE, 0.5), f, seed=s) for s in range(3)]
    theirs = []
    for s in range(3):
        es = cma.CMAEvolutionStrategy(
            np.ones(D),
            0.5,
            {
                "CMA_diagonal": True,
                "seed": s + 1,
                "verbose": -9,
                "popsize": POPSIZE,
                "ftarget": 1e-8,
                "maxfevals": 30_000,
            },
        )
        while not es.stop():
            x = es.ask()
            es.tell(x, [f(v) for v in x])
        assert es.result.fbest < 1e-8
        theirs.append(es.result.evaluations)
    assert np.median(ours) <= 1.25 * np.median(theirs), (ours, theirs)


@pytest.mark.parametrize("f", [sphere, ellipsoid])
def test_snes_matches_evotorch(f):
    """Evaluations to 1e-8 on 20-D sphere and ellipsoid: es_ray's SNES within 25 % of EvoTorch's
    SNES with the same start, σ_0 and λ and both libraries' default learning rates."""
    import torch
    from evotorch import Problem
    from evotorch.algorithms import SNES as EvoTorchSNES

    noise = table(D, size=2_000_000)
    ours = [evaluations_to(SNES(np.ones(D, np.float32), noise, POPSIZE, 0.5), f, seed=s) for s in range(3)]
    theirs = []
    for s in range(3):
        torch.manual_seed(s)
        problem = Problem(
            "min",
            lambda x: torch.tensor(f(x.numpy())),
            solution_length=D,
            initial_bounds=(-1, 1),
            dtype=torch.float64,
            vectorized=False,
        )
        searcher = EvoTorchSNES(
            problem, stdev_init=0.5, popsize=POPSIZE, center_init=torch.ones(D, dtype=torch.float64)
        )
        evals = 0
        while evals < 30_000:
            searcher.step()
            evals += POPSIZE
            if float(searcher.status["pop_best_eval"]) < 1e-8:
                break
        theirs.append(evals)
    assert max(theirs) < 30_000
    assert np.median(ours) <= 1.25 * np.median(theirs), (ours, theirs)


@pytest.mark.unit
def test_shared_math_lives_in_estimators_and_the_old_paths_still_import_it():
    """A strategy imports shared math from es_ray.optimizers.estimators, never from a sibling
    strategy; the names stay importable where es_ray 0.2 had them."""
    import ast
    from pathlib import Path

    from es_ray.optimizers import canonical, estimators, openai, sep_cma

    assert canonical.log_weights is estimators.log_weights is sep_cma.log_weights
    assert openai.centered_ranks is estimators.centered_ranks and openai.mirrored_sum is estimators.mirrored_sum
    assert sep_cma.weighted_sums is estimators.weighted_sums
    folder = Path(estimators.__file__).parent
    strategies = {"ars", "canonical", "ga", "novelty", "openai", "pgpe", "sep_cma", "snes"}
    for name in strategies:
        tree = ast.parse((folder / f"{name}.py").read_text())
        imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
        siblings = {m for m in imported if m.removeprefix("es_ray.optimizers.") in strategies}
        assert not siblings, f"{name}.py imports from a sibling strategy: {siblings}"


@pytest.mark.unit
def test_every_hook_the_runtime_calls_on_a_strategy_is_declared_on_esoptimizer_with_a_docstring():
    """The whole strategy protocol is one class: each `self.opt.<name>` in the runtime is a method
    of ESOptimizer with a docstring, or an attribute it declares with a default and a docstring."""
    import ast
    from pathlib import Path

    from es_ray.optimizers.base import ESOptimizer

    root = Path(__file__).resolve().parents[1] / "es_ray"
    used = set()
    for path in (root / "runtime").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Attribute):
                if (
                    node.value.attr == "opt"
                    and isinstance(node.value.value, ast.Name)
                    and node.value.value.id == "self"
                ):
                    used.add(node.attr)
    assert {"ask", "tell", "search_state", "behaviour_candidates", "validation_episodes", "theta_parent"} <= used
    body = next(
        n for n in ast.parse((root / "optimizers/base.py").read_text()).body if getattr(n, "name", "") == "ESOptimizer"
    )
    documented = set()
    for before, after in zip(body.body, body.body[1:], strict=False):
        if isinstance(before, ast.AnnAssign) and before.value is not None and isinstance(after, ast.Expr):
            documented.add(before.target.id)
    for name in sorted(used - {"theta", "sigma"}):  # those two: set by __init__, documented there
        value = getattr(ESOptimizer, name, None)
        assert value is not None or name in documented, (
            f"the runtime calls opt.{name}, which ESOptimizer does not declare"
        )
        if callable(value):
            assert value.__doc__, f"ESOptimizer.{name} has no docstring"
        else:
            assert name in documented, f"ESOptimizer.{name} has no default with a docstring"
