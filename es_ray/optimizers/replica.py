"""A copy of the search held away from the driver (`workers.theta: node`): the strategy at θ_t
and its own state, moved each generation by the driver's `StepPlan` instead of receiving θ.

    replica = Replica(make_optimizer(cfg, state.theta, noise), state)   # once, from the driver's state
    state = sent.with_theta(search.mean)   # sent = state.without_theta(): θ went apart, as a search state
    replica.apply(plan)                                                 # each generation: θ_{t+1}
    replica.checksum == theta_checksum(driver.theta)                    # the same bits, or the run stops
    replica.keep(stored)                   # θ_t held once per node: the search state read back from its store

The driver's strategy and every replica run the same `apply` on the same numbers, so they hold
the same θ to the bit; `theta_checksum` lets the driver check that each generation for the
price of one pass over θ. The state crosses the network only when a replica is made (a run's
start, a new node, a resume). No Ray here.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from es_ray.optimizers.base import ESOptimizer
from es_ray.optimizers.plan import StepPlan


def theta_checksum(theta: np.ndarray) -> int:
    """θ's float32 words summed as integers modulo 2⁶⁴: exact and in no particular order, so the
    same bits give the same number on any machine, and one flipped bit changes it."""
    words = np.ascontiguousarray(theta, dtype=np.float32).view(np.uint32)
    return int(np.add.reduce(words, dtype=np.uint64))


@dataclass(frozen=True)
class ReplicaState:
    """What a replica starts from: the generation θ is at (θ_generation), the strategy's
    `state_dict` (θ, σ, moments, paths) and the shapes of the policy's parameter arrays (for
    the noise)."""

    generation: int
    optimizer: dict
    param_shapes: tuple[tuple[int, ...], ...]

    @property
    def theta(self) -> np.ndarray:
        return self.optimizer["theta"]

    @staticmethod
    def of(opt: ESOptimizer, generation: int, param_shapes) -> ReplicaState:
        shapes = tuple(tuple(int(n) for n in shape) for shape in param_shapes)
        return ReplicaState(int(generation), opt.state_dict(), shapes)

    def without_theta(self) -> ReplicaState:
        """This state less θ, for a caller that hands θ over apart (as the mean of a search state
        its workers read anyway: one θ sent, not two), and with each array that is all zeros
        (Canonical ES's path without CSA, a θ of zeros) sent as its shape alone; `with_theta`
        puts both back."""
        return replace(self, optimizer={k: _zeros_as_shape(v) for k, v in self.optimizer.items() if k != "theta"})

    def with_theta(self, theta: np.ndarray) -> ReplicaState:
        """The whole state again from `without_theta`'s and θ (zeros made as untouched pages)."""
        optimizer = {k: v.make() if isinstance(v, Zeros) else v for k, v in self.optimizer.items()}
        return replace(self, optimizer={**optimizer, "theta": theta})


@dataclass(frozen=True)
class Zeros:
    """An array of zeros, by its shape and dtype: what crosses instead of its bytes."""

    shape: tuple[int, ...]
    dtype: str

    def make(self) -> np.ndarray:
        return np.zeros(self.shape, self.dtype)  # calloc'd: no page is touched until written


def _zeros_as_shape(value):
    if isinstance(value, np.ndarray) and value.size > 1 and not value.any():
        return Zeros(tuple(int(n) for n in value.shape), value.dtype.str)
    return value


class PlanOutOfOrder(RuntimeError):
    """A plan for another generation than the one the replica is at."""


class Replica:
    """A strategy (built by the caller at `state.theta`, on the run's noise) brought to `state`,
    then moved one `StepPlan` at a time."""

    def __init__(self, opt: ESOptimizer, state: ReplicaState):
        if not opt.replicable():
            raise ValueError(f"{type(opt).__name__} has no plan and apply: it cannot be replicated")
        opt.load_state_dict(state.optimizer)
        self.opt, self.generation = opt, state.generation
        self.checksum = theta_checksum(opt.theta)  # of θ as it stands: apply and keep are all that move it

    def apply(self, plan: StepPlan) -> int:
        """θ_{g+1} from the plan of generation g (the generation the replica is at); its checksum."""
        if plan.generation != self.generation:
            raise PlanOutOfOrder(f"a plan of generation {plan.generation} for a replica at θ_{self.generation}")
        if not self.opt.theta.flags.writeable:  # θ_t is the node's stored copy (`keep`)
            self.opt.theta = self.opt.theta.copy()
        self.opt.apply(plan)
        self.generation += 1
        self.checksum = theta_checksum(self.opt.theta)
        return self.checksum

    def keep(self, stored) -> None:
        """Hold θ as `stored`'s mean (the search state just put, read back from this node's object
        store: a read-only view of the same bits) instead of an own copy, so that between
        generations the node holds θ once, where its workers map it. The next `apply` copies it
        out to move it."""
        if stored.mean.shape != self.opt.theta.shape or theta_checksum(stored.mean) != self.checksum:
            raise ValueError("the stored search state is not this replica's θ")
        self.opt.theta = stored.mean

    def search_state(self):
        return self.opt.search_state()
