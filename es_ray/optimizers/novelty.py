"""NS-ES and NSR-ES — Conti et al. 2018, "Improving Exploration in Evolution Strategies for Deep
Reinforcement Learning via a Population of Novelty-Seeking Agents", Algorithms 1 and 2.

    M parameter vectors θ^1 … θ^M (the meta-population); archive A ← {b(θ^m)}     behaviour_candidates
    for t = 0, 1, ...
        p_m = N(θ^m, A) / Σ_j N(θ^j, A); pick m ~ p                               ask
        for i = 1 ... λ/2: ε_i; play θ^m ± σ ε_i → return R_i, behaviour b_i       the runtime
        N_i = N(b_i, A), the mean distance from b_i to its k nearest in A          novelty
        NS-ES:  w_i = rank(N_i);  NSR-ES: w_i = (rank(R_i) + rank(N_i)) / 2       tell
        θ^m ← θ^m + step(g), g = 1/(λσ) Σ_i w_i ε_i (the OpenAI ES step rule)      tell
        play θ^m once: add b(θ^m) to A                                            behaviour_candidates

Ranks are centered ranks in [−0.5, 0.5] as in OpenAI ES. A behaviour is a short float vector per
episode, computed by the worker from the registered function `behaviour` names
(es_ray.envs.behaviour: the Atari RAM at the episode's end, else its final observation). Each θ^m
has its own Adam state. The strategy's θ (what is evaluated and saved) is the member with the
best return seen in its behaviour episode; the M parents are put once per generation.

Departure, on purpose: the M members start as θ_0 and θ_0 + `init_spread`·ε (one fixed noise
slice each) rather than M independent initialisations, so that the policy's own init is used.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from es_ray.optimizers.base import ESOptimizer, param, require, sanitize
from es_ray.optimizers.estimators import centered_ranks, mirrored_sum
from es_ray.optimizers.noise import NoiseTable, Perturbation
from es_ray.optimizers.search import ParentSearch
from es_ray.registry import BEHAVIOURS, STEP_RULES


@dataclass(frozen=True)
class NoveltyParams:
    lam: int = param(50, "λ, offspring per generation (even: λ/2 mirrored pairs)")
    sigma: float = param(0.02, "σ, mutation step size (> 0)")
    lr: float = param(0.01, "step size of the step rule (Adam, as the OpenAI starter)")
    step: str = param("adam", "step rule: " + " | ".join(STEP_RULES.names()))
    meta_population: int = param(5, "M, parameter vectors searched in turn (the paper: 5)")
    k: int = param(10, "novelty is the mean distance to the k nearest behaviours in the archive")
    init_spread: float = param(0.05, "members 2 … M start at θ_0 + init_spread · ε (> 0)")
    behaviour: str = param("auto", "behaviour characterisation: auto (Atari: ram, else final_obs) or registered")
    batch_size: int = param(32, "noise slices stacked per matrix product when summing g")

    def check(self) -> None:
        odd = self.lam % 2 == 1
        require(self.lam >= 2 and not odd, "lam", f"λ = {self.lam} must be even and >= 2", "an even integer >= 2")
        require(self.sigma > 0, "sigma", f"σ = {self.sigma} is not positive", "a number > 0")
        require(self.lr > 0, "lr", f"{self.lr} is not positive", "a number > 0")
        STEP_RULES.check(self.step)
        require(self.meta_population >= 1, "meta_population", f"{self.meta_population}", "an integer >= 1")
        require(self.k >= 1, "k", f"{self.k} is below 1", "an integer >= 1")
        require(self.init_spread > 0, "init_spread", f"{self.init_spread} is not positive", "a number > 0")
        if self.behaviour != "auto":
            BEHAVIOURS.check(self.behaviour)
        require(self.batch_size >= 1, "batch_size", f"{self.batch_size} is below 1", "an integer >= 1")


def novelty(behaviours: np.ndarray, archive: np.ndarray, k: int, exclude_self: bool = False) -> np.ndarray:
    """For each row of `behaviours`, the mean Euclidean distance to its k nearest archive rows;
    `exclude_self` skips the nearest one (a member's own entry, at distance 0)."""
    b, a = np.asarray(behaviours, np.float64), np.asarray(archive, np.float64)
    # ‖b − a‖² = ‖b‖² + ‖a‖² − 2 b·a: one matrix product, |b| × |A| floats (never |b| × |A| × width)
    d = np.sqrt(np.maximum((b * b).sum(1)[:, None] + (a * a).sum(1)[None, :] - 2.0 * b @ a.T, 0.0))
    skip = 1 if exclude_self else 0
    kk = max(1, min(k, a.shape[0] - skip))
    return np.sort(d, axis=1)[:, skip : skip + kk].mean(axis=1)


class NoveltySearchES(ESOptimizer):
    """The shared machinery; `reward_weight` 0 is NS-ES, 0.5 NSR-ES."""

    Params = NoveltyParams
    reward_weight = 0.0

    def __init__(
        self,
        theta0: np.ndarray,
        noise: NoiseTable,
        lam: int = 50,
        sigma: float = 0.02,
        lr: float = 0.01,
        step: str = "adam",
        meta_population: int = 5,
        k: int = 10,
        init_spread: float = 0.05,
        behaviour: str = "auto",
        batch_size: int = 32,
    ):
        super().__init__(theta0, noise, lam, sigma)
        self.k, self.behaviour, self.batch_size, self.meta_population = k, behaviour, batch_size, meta_population
        # members 2 … M: fixed noise slices, the same for a given table and d on any machine
        starts = noise.sample_indices(np.random.default_rng([0x4E53, theta0.size]), meta_population)
        members = [self.theta.copy()]
        members += [self.theta + np.float32(init_spread) * noise.get(int(i)) for i in starts[1:]]
        self.members = np.stack(members)  # M × d, put once per generation
        self.steppers = [STEP_RULES.get(step).build(theta0.size, lr, momentum=0.9) for _ in range(meta_population)]
        self.member_behaviour: list[np.ndarray | None] = [None] * meta_population  # b(θ^m), once played
        self.member_return = np.full(meta_population, -np.inf)
        self.archive: list[np.ndarray] = []
        self.selected = 0  # the member this generation's offspring perturb
        self.theta_parent = 0  # θ is this member: the best return of the behaviour episodes

    # ---------------------------------------------------------------- the behaviour episodes
    def behaviour_candidates(self) -> list[Perturbation]:
        """Members whose current θ has not been played yet (all at first, then the one updated)."""
        return [Perturbation(0, 0, m) for m, b in enumerate(self.member_behaviour) if b is None]

    def tell_behaviours(
        self, candidates: Sequence[Perturbation], returns: Sequence[float], behaviours: Sequence[np.ndarray]
    ) -> None:
        """Each candidate's behaviour goes into the archive, in candidate order."""
        for p, ret, b in zip(candidates, sanitize(returns), behaviours, strict=True):
            self.member_behaviour[p.parent] = np.asarray(b, np.float32)
            self.member_return[p.parent] = ret
            self.archive.append(np.asarray(b, np.float32))
        self.theta_parent = int(np.argmax(self.member_return))
        self.theta = self.members[self.theta_parent].copy()

    # ---------------------------------------------------------------- one generation
    def ask(self, rng: np.random.Generator) -> list[Perturbation]:
        archive = np.stack(self.archive)
        member_novelty = novelty(np.stack(self.member_behaviour), archive, self.k, exclude_self=True)
        total = member_novelty.sum()
        p = member_novelty / total if total > 0 else np.full(len(member_novelty), 1 / len(member_novelty))
        self.selected = int(rng.choice(len(p), p=p))
        indices = self.noise.sample_indices(rng, self.lam // 2)
        return [Perturbation(int(i), sign, self.selected) for i in indices for sign in (+1, -1)]

    def search_state(self) -> ParentSearch:
        return ParentSearch(self.members, self.sigma)

    def tell(
        self, offspring: Sequence[Perturbation], scores: Sequence[float], behaviours: Sequence[np.ndarray] = ()
    ) -> np.ndarray:
        s = self._check_told(offspring, scores)
        if len(behaviours) != self.lam:
            raise ValueError(f"tell needs the behaviour of each of the λ = {self.lam} offspring")
        n = novelty(np.stack(behaviours), np.stack(self.archive), self.k)
        w = (1 - self.reward_weight) * centered_ranks(n) + self.reward_weight * centered_ranks(s)
        g = mirrored_sum(self.noise, offspring, w, self.batch_size) / np.float32(self.sigma * self.lam)
        m = self.selected
        step = self.steppers[m].step(-g)
        self.members[m] += step
        self.member_behaviour[m] = None  # played again at the start of the next generation
        return step

    # ---------------------------------------------------------------- checkpoints
    def state_dict(self) -> dict:
        played = np.array([b is not None for b in self.member_behaviour])
        width = len(self.archive[0]) if self.archive else 0
        behaviours = np.stack([b if b is not None else np.zeros(width, np.float32) for b in self.member_behaviour])
        out = {
            **super().state_dict(),
            "members": self.members.copy(),
            "member_played": played,
            "member_behaviour": behaviours,
            "member_return": self.member_return.copy(),
            "archive": np.stack(self.archive) if self.archive else np.zeros((0, 0), np.float32),
            "selected": self.selected,
            "theta_parent": self.theta_parent,
        }
        for m, stepper in enumerate(self.steppers):
            out.update({f"step{m}_{k}": v for k, v in stepper.state_dict().items()})
        return out

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.members[:] = state["members"]
        self.member_return[:] = state["member_return"]
        self.member_behaviour = [
            np.array(b, np.float32) if played else None
            for b, played in zip(state["member_behaviour"], state["member_played"], strict=True)
        ]
        self.archive = [np.array(row, np.float32) for row in state["archive"]]
        self.selected = int(state["selected"])
        self.theta_parent = int(state["theta_parent"])
        for m, stepper in enumerate(self.steppers):
            prefix = f"step{m}_"
            stepper.load_state_dict({k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)})


class NSES(NoveltySearchES):
    """NS-ES: the update follows novelty alone."""

    reward_weight = 0.0


class NSRES(NoveltySearchES):
    """NSR-ES: the update follows the mean of the reward rank and the novelty rank."""

    reward_weight = 0.5
