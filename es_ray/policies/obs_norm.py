"""Observation normalisation: a running mean and variance of what the policy sees.

The policy acts on clip((o − mean) / std, ±5) (Salimans et al. 2017; the starter's `ObStat`
and `needs_ob_stat`). The moments live in the policy state (es_ray.policies.state) as
(count, mean, M2) in float64; every episode of a generation uses those fixed at its start.
Each training episode keeps each observation it acts on with probability `keep_prob` (drawn
from the episode's seed, so the same episode keeps the same steps on any worker), and returns
the moments of what it kept; the driver merges them in offspring order with the pairwise
update of Chan, Golub & LeVeque (1979), which stays accurate where sum and sum of squares lose
everything to cancellation (large offsets, millions of samples), and folds the total into the
state.

The starter records whole episodes with its `calc_obstat_prob`; keeping single steps with the
same probability gives the same expected count from far more episodes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

CLIP = 5.0  # normalised observations are clipped to ±CLIP
MIN_VAR = 1e-2  # the starter's floor on the variance: std >= 0.1, so a constant input stays finite
KEEP_STREAM = 0x0B5  # mixed into an episode's seed for its keep draws, apart from the env's own


@dataclass(frozen=True)
class Moments:
    count: float
    mean: np.ndarray  # float64, the observation's shape
    m2: np.ndarray  # float64: Σ (o − mean)², the observation's shape

    @staticmethod
    def of(samples: np.ndarray) -> Moments:
        """Moments of samples stacked on axis 0 (two passes: mean, then the centred squares)."""
        x = np.asarray(samples, dtype=np.float64)
        mean = x.mean(axis=0)
        return Moments(float(len(x)), mean, ((x - mean) ** 2).sum(axis=0))

    def merge(self, other: Moments) -> Moments:
        """Chan et al.'s pairwise update: the moments of both sample sets together."""
        if other.count == 0:
            return self
        if self.count == 0:
            return other
        n = self.count + other.count
        delta = other.mean - self.mean
        mean = self.mean + delta * (other.count / n)
        m2 = self.m2 + other.m2 + delta * delta * (self.count * other.count / n)
        return Moments(n, mean, m2)

    def as_state(self) -> dict[str, np.ndarray]:
        return {"obs_count": np.float64(self.count), "obs_mean": self.mean, "obs_m2": self.m2}

    @staticmethod
    def from_state(state: dict[str, np.ndarray]) -> Moments:
        return Moments(float(state["obs_count"]), np.asarray(state["obs_mean"]), np.asarray(state["obs_m2"]))

    def mean_and_inv_std(self) -> tuple[np.ndarray, np.ndarray]:
        """float32 (mean, 1/std) as the policy applies them; mean 0 and std 1 before any sample."""
        var = self.m2 / self.count if self.count > 0 else np.ones_like(self.m2)
        inv_std = 1.0 / np.sqrt(np.maximum(var, MIN_VAR))
        return self.mean.astype(np.float32), inv_std.astype(np.float32)


def initial_state(shape: tuple[int, ...]) -> dict[str, np.ndarray]:
    return Moments(0.0, np.zeros(shape), np.zeros(shape)).as_state()


class KeptObservations:
    """The recorder of one training episode: each observation kept with probability `keep_prob`."""

    def __init__(self, keep_prob: float, seed: int):
        self.keep_prob, self.rng, self.kept = keep_prob, np.random.default_rng([KEEP_STREAM, seed]), []

    def observe(self, obs: np.ndarray) -> None:
        if self.rng.random() < self.keep_prob:
            self.kept.append(np.array(obs, dtype=np.float64))

    def result(self) -> dict[str, np.ndarray] | None:
        if not self.kept:
            return None  # nothing kept: the episode adds nothing to the statistics
        return Moments.of(np.stack(self.kept)).as_state()


@dataclass(frozen=True)
class ObservationStatistic:
    """The es_ray.policies.state.EpisodeStatistic of observation normalisation."""

    keep_prob: float

    def recorder(self, seed: int) -> KeptObservations:
        return KeptObservations(self.keep_prob, seed)

    def merge(self, statistics: Sequence[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
        total = Moments.from_state(statistics[0])
        for s in statistics[1:]:
            total = total.merge(Moments.from_state(s))
        return total.as_state()

    def fold(self, state: dict[str, np.ndarray], total: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        folded = Moments.from_state(state).merge(Moments.from_state(total))
        return {**state, **folded.as_state()}
