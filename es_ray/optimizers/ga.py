"""Deep GA — Such et al. 2017, "Deep Neuroevolution", Algorithm 1, run as uber-research's ga.py.

    P_0 = (θ_0)                                   one parent: every genome starts from θ_0
    for g = 0, 1, ...
        for i = 1 ... N: k_i ~ U{1 ... |P_g|}; θ_i = P_g[k_i] + σ ε_i             ask
        s_i = F(θ_i)                                                             the runtime
        V = the top `validate` by s, the elite of g − 1 in place of the last     validation_candidates
        each of V plays `validation_episodes` more episodes; elite = argmax mean  the runtime, then tell
        P_{g+1} = (elite, then the top T by s without it, T in all)              tell

Truncation selection and mutation only, no crossover and no σ adaptation. An individual is its
genome, the list of (noise index, σ) pairs that made it from θ_0, as in uber-research's
compressed encoding, so θ(genome) = θ_0 + σ_1 ε_1 + σ_2 ε_2 + … in float32, in order
(`theta_of`): workers make an offspring as parent + σ ε with the same float32 operations, so a
θ rebuilt from its genome is bit-identical to the one that was played (tested), and checkpoints
hold the T genomes, not the T × d parents. Each mutation keeps its own σ, so a run forked (or a
PBT trial explored) with another σ still rebuilds its parents.

Departures from the paper, on purpose: generation 0 mutates the one θ_0 of the run's seed
instead of drawing N independent initialisations (so that every genome is a list of noise
indices from θ_0, and the policy's own init is used); the elite is the first parent, so θ (what
is evaluated, saved and resumed) is the elite.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from es_ray.optimizers.base import ESOptimizer, param, require, sanitize
from es_ray.optimizers.noise import NoiseTable, Perturbation
from es_ray.optimizers.search import ParentSearch


@dataclass(frozen=True)
class GAParams:
    lam: int = param(1000, "N, offspring per generation (the paper's population size, >= 2)")
    truncation: int = param(20, "T, the top T become the next generation's parents (1 <= T <= λ)")
    sigma: float = param(0.002, "σ, the mutation power (> 0)")
    validate: int = param(10, "candidates for the elite: the top ones, re-evaluated (1 <= this <= λ)")
    validation_episodes: int = param(30, "extra episodes of each elite candidate (>= 1)")

    def check(self) -> None:
        require(self.lam >= 2, "lam", f"λ = {self.lam} is below 2", "an integer >= 2")
        require(
            1 <= self.truncation <= self.lam,
            "truncation",
            f"T = {self.truncation} is not in [1, λ = {self.lam}]",
            f"an integer in [1, {self.lam}]",
        )
        require(self.sigma > 0, "sigma", f"σ = {self.sigma} is not positive", "a number > 0")
        require(
            1 <= self.validate <= self.lam,
            "validate",
            f"{self.validate} is not in [1, λ = {self.lam}]",
            f"an integer in [1, {self.lam}]",
        )
        require(self.validation_episodes >= 1, "validation_episodes", f"{self.validation_episodes}", "an integer >= 1")


Genome = tuple[tuple[int, float], ...]  # (noise index, σ) per mutation, from θ_0


def theta_of(theta0: np.ndarray, genome: Genome, noise: NoiseTable) -> np.ndarray:
    """θ_0 + σ_1 ε_1 + σ_2 ε_2 + … in float32, one mutation after the other, as workers apply them."""
    theta = np.array(theta0, dtype=np.float32)
    for index, sigma in genome:
        theta += np.float32(sigma) * noise.get(int(index))
    return theta


class DeepGA(ESOptimizer):
    Params = GAParams

    def __init__(
        self,
        theta0: np.ndarray,
        noise: NoiseTable,
        lam: int = 1000,
        truncation: int = 20,
        sigma: float = 0.002,
        validate: int = 10,
        validation_episodes: int = 30,
    ):
        super().__init__(theta0, noise, lam, sigma)
        self.truncation, self.validate, self.validation_episodes = truncation, validate, validation_episodes
        self.theta0 = self.theta.copy()
        self.genomes: list[Genome] = [()]  # P_g's genomes; P_g[0] is the elite (θ)
        self.parents = self.theta[None, :].copy()  # P_g's θs, |P_g| × d, put once per generation
        self.has_elite = False  # generation 0's one parent was not chosen by validation

    def ask(self, rng: np.random.Generator) -> list[Perturbation]:
        parents = rng.integers(0, len(self.genomes), size=self.lam)
        indices = self.noise.sample_indices(rng, self.lam)
        return [Perturbation(int(i), +1, int(k)) for i, k in zip(indices, parents, strict=True)]

    def search_state(self) -> ParentSearch:
        return ParentSearch(self.parents, self.sigma)

    def validation_candidates(self, offspring: Sequence[Perturbation], scores: Sequence[float]) -> list[Perturbation]:
        """The top `validate` offspring by score (ties: the earlier first), with the current elite
        (θ itself, sign 0) in place of the last one after generation 0."""
        return [offspring[k] if k is not None else Perturbation(0, 0, 0) for k in self._candidates(scores)]

    def _candidates(self, scores: Sequence[float]) -> list[int | None]:
        """`validation_candidates` as positions in the generation; None is the current elite."""
        top = [int(k) for k in np.argsort(-sanitize(scores), kind="stable")[: self.validate]]
        return [None, *top[: self.validate - 1]] if self.has_elite else top

    def tell(
        self, offspring: Sequence[Perturbation], scores: Sequence[float], validation: Sequence[float] | None = None
    ) -> np.ndarray:
        """Select the next parents; `validation` is the mean return of each of
        `validation_candidates(offspring, scores)`, in that order."""
        s = self._check_told(offspring, scores)
        candidates = self._candidates(s)
        if validation is None or len(validation) != len(candidates):
            raise ValueError(f"tell needs the {len(candidates)} validation returns of validation_candidates")
        elite = candidates[int(np.argmax(sanitize(validation)))]  # ties: the earlier candidate
        ranked = [int(k) for k in np.argsort(-s, kind="stable")]
        chosen = [elite, *[k for k in ranked if k != elite][: self.truncation - 1]]
        picks = [offspring[k] if k is not None else Perturbation(0, 0, 0) for k in chosen]
        genomes = [self._genome(p) for p in picks]
        parents = np.stack([self.search_state().write(self.noise, p, np.empty_like(self.theta)) for p in picks])
        step = parents[0] - self.theta
        self.genomes, self.parents, self.has_elite = genomes, parents, True
        self.theta = self.parents[0].copy()
        return step

    def _genome(self, p: Perturbation) -> Genome:
        parent = self.genomes[p.parent]
        return parent if p.sign == 0 else (*parent, (p.index, self.sigma))

    def state_dict(self) -> dict:
        lengths = np.array([len(g) for g in self.genomes], dtype=np.int64)
        flat = np.array([i for g in self.genomes for i, _ in g], dtype=np.int64)
        sigmas = np.array([s for g in self.genomes for _, s in g], dtype=np.float64)
        state = {"genome_lengths": lengths, "genomes": flat, "genome_sigmas": sigmas, "has_elite": self.has_elite}
        return {**super().state_dict(), **state}

    def load_state_dict(self, state: dict) -> None:
        """The parents are rebuilt from θ_0 and their genomes (bit-identical to those played)."""
        super().load_state_dict(state)
        lengths, flat = np.asarray(state["genome_lengths"]), np.asarray(state["genomes"])
        # Checkpoints from before σ was kept per mutation made every mutation at the saved σ.
        sigmas = np.asarray(state["genome_sigmas"]) if "genome_sigmas" in state else np.full(flat.size, self.sigma)
        ends = np.cumsum(lengths)
        self.genomes = [
            tuple((int(i), float(s)) for i, s in zip(flat[end - n : end], sigmas[end - n : end], strict=True))
            for n, end in zip(lengths, ends, strict=True)
        ]
        self.parents = np.stack([theta_of(self.theta0, g, self.noise) for g in self.genomes])
        self.has_elite = bool(state["has_elite"])
        if not np.array_equal(self.parents[0], self.theta):
            raise ValueError("the elite's genome does not rebuild the saved θ (another θ_0 or noise table?)")
