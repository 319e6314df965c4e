"""The ask/tell interface shared by all ES optimizers.

An optimizer knows θ, σ and the noise table, and nothing of Ray or environments:

    opt = CanonicalES(theta0, NoiseTable(make_table(10**6, seed=0), theta0.size), lam=20, mu=5, sigma=0.1)
    for generation in range(100):
        offspring = opt.ask(rng)                                    # list[Perturbation]
        scores = [objective(opt.candidate(p)) for p in offspring]   # higher is better
        opt.tell(offspring, scores)                                 # updates opt.theta

The runtime (`es_ray.runtime.driver`) does the same with the candidates evaluated on workers.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import field

import numpy as np

from es_ray.errors import ConfigError
from es_ray.optimizers.noise import NoiseTable, Perturbation
from es_ray.optimizers.plan import StepPlan
from es_ray.optimizers.search import IsotropicSearch


def param(default, doc: str):
    """A strategy parameter: its default and the one line that documents it (config, --help)."""
    return field(default=default, metadata={"doc": doc})


# Keys of a strategy's Params that say how the runtime reads the noise table (es_ray.optimizers.lowrank):
# the runtime builds the strategy's `noise` from them, so they are not constructor keywords.
NOISE_KEYS = ("noise", "rank")


def noise_param():
    return param("full", "full: ε is d numbers of the table (the paper) | lowrank: A·Bᵀ/√r per weight matrix")


def rank_param():
    return param(1, "noise lowrank: r, the rank of every weight matrix's perturbation (>= 1)")


def check_noise(params) -> None:
    from es_ray.optimizers.lowrank import NOISE_KINDS

    require(params.noise in NOISE_KINDS, "noise", f"unknown noise {params.noise!r}", " | ".join(NOISE_KINDS))
    require(params.rank >= 1, "rank", f"r = {params.rank} is below 1", "an integer >= 1")


def check_strategy_class(obj) -> None:
    """What a strategy plug-in must be (es_ray.registry's validator): an ESOptimizer subclass
    whose `Params` is a frozen dataclass with `lam` and a `check()`, and which has what its
    declared capabilities (`lowrank_noise`, `theta_on_node`, `sets_obs_norm`) need."""
    if not (isinstance(obj, type) and issubclass(obj, ESOptimizer)):
        raise TypeError(f"{obj!r} is not a subclass of es_ray.optimizers.ESOptimizer")
    params = _inherited(obj, "Params")
    if not (isinstance(params, type) and dataclasses.is_dataclass(params)):
        raise TypeError(f"{obj.__name__} has no Params dataclass (its parameters, one field each)")
    fields = {f.name for f in dataclasses.fields(params)}
    if "lam" not in fields or not callable(_inherited(params, "check")):
        raise TypeError(f"{obj.__name__}.Params needs a field lam and a check() method")
    if obj.lowrank_noise and not set(NOISE_KEYS) <= fields:
        raise TypeError(f"{obj.__name__} declares lowrank_noise, so its Params need the fields noise and rank")
    if obj.theta_on_node and (obj.plan is ESOptimizer.plan or obj.apply is ESOptimizer.apply):
        raise TypeError(f"{obj.__name__} declares theta_on_node, so it needs plan() and apply()")
    if obj.sets_obs_norm and not ("version" in fields and _inherited(params, "obs_norm") is not None):
        raise TypeError(f"{obj.__name__} declares sets_obs_norm, so its Params need a field version and obs_norm")


def _inherited(cls: type, name: str):
    """`name` as defined by `cls` or a base class (None where none defines it)."""
    return next((c.__dict__[name] for c in cls.__mro__ if name in c.__dict__), None)


def require(ok: bool, key: str, problem: str, allowed: str) -> None:
    """A bad strategy parameter is a one-line config error on `optimizer.<key>`."""
    if not ok:
        raise ConfigError(f"optimizer.{key}", problem, allowed)


def sanitize(scores: Sequence[float]) -> np.ndarray:
    """Scores as float64 with NaN and ±inf mapped to -inf, so a broken episode ranks worst."""
    s = np.asarray(scores, dtype=np.float64).copy()
    s[~np.isfinite(s)] = -np.inf
    return s


class ESOptimizer:
    """θ, σ and the noise table; subclasses implement `ask` and `tell`, and declare their
    parameters as a frozen `Params` dataclass whose fields are the constructor's keywords.

    This class is the whole protocol between a strategy and the runtime (es_ray.runtime.training):
    each generation the runtime calls `search_state`, plays `behaviour_candidates` (if the
    strategy names a `behaviour`), `ask`s, plays the offspring and θ itself (parent
    `theta_parent`), plays `validation_candidates` (if `validation_episodes`), then `tell`s;
    checkpoints go through `state_dict` / `load_state_dict`. Every hook has a default here that a
    strategy needing none of them keeps."""

    Params: type

    # What the strategy supports, declared: the config's checks and the runtime read these
    # (es_ray.config, es_ray.optimizers.lowrank) and never probe a strategy for them.
    lowrank_noise: bool = False
    """Its Params have `noise` (full | lowrank) and `rank`: it reads the table low-rank (EGGROLL)
    with optimizer.noise: lowrank, and so plays in lockstep (workers.lockstep K >= 2)."""

    theta_on_node: bool = False
    """It has `plan` and `apply` (its step is one weighted sum of perturbations), so the nodes
    can hold θ and apply the driver's step plans (workers.theta: node)."""

    sets_obs_norm: bool = False
    """Its Params' `obs_norm` (True or False) says whether the policy plays normalised
    observations, and its `version` names that way of playing (ARS V1 and V2);
    policy.obs_norm must agree."""

    behaviour: str | None = None
    """The behaviour characterisation (an es_ray.registry.BEHAVIOURS name, or "auto") that each
    episode returns with its score, for novelty search; None: episodes return none."""

    theta_parent: int = 0
    """Which parent of the search state θ is (strategies with several parents): the evaluation
    worker plays that parent."""

    validation_episodes: int = 0
    """Extra episodes of each of `validation_candidates` (the Deep GA's elite); 0: none."""

    @classmethod
    def from_params(cls, params, theta0: np.ndarray, noise: NoiseTable) -> ESOptimizer:
        keywords = {k: v for k, v in dataclasses.asdict(params).items() if k not in NOISE_KEYS}
        return cls(theta0, noise, **keywords)

    def __init__(self, theta0: np.ndarray, noise: NoiseTable, lam: int, sigma: float):
        """`theta` (float32, the search's mean θ_t, which `tell` moves), `noise` (the shared table),
        `lam` (offspring per generation) and `sigma` (the mutation scale, which a strategy may adapt)."""
        if theta0.ndim != 1 or theta0.size != noise.dim:
            raise ValueError(f"θ has shape {theta0.shape}, the noise table serves dim {noise.dim}")
        self.theta = np.array(theta0, dtype=np.float32)
        self.noise, self.lam, self.sigma = noise, lam, float(sigma)

    def ask(self, rng: np.random.Generator) -> list[Perturbation]:
        """This generation's λ offspring, each (noise index, sign, parent), drawn from `rng` (the
        run's noise-index stream: the same on any number of workers)."""
        raise NotImplementedError

    def tell(
        self,
        offspring: Sequence[Perturbation],
        scores: Sequence[float],
        *,
        validation: Sequence[float] | None = None,
        behaviours: Sequence[np.ndarray] | None = None,
    ) -> np.ndarray:
        """Update θ from the scores of `offspring` (as returned by `ask`); return the step. The
        runtime also passes, as keywords and only where the strategy asks for them, `validation`
        (with `validation_episodes`: each validation candidate's mean return, in their order)
        and `behaviours` (with a `behaviour`: each offspring's, in offspring order)."""
        raise NotImplementedError

    def plan(self, offspring: Sequence[Perturbation], scores: Sequence[float], generation: int = 0) -> StepPlan:
        """For a strategy whose step is one weighted sum of perturbations (`replicable`): what
        `tell` would do with these scores of `generation`, as a `StepPlan` (noise indices,
        their coefficients, one scalar), leaving θ as it is. `tell` is then
        `apply(plan(offspring, scores))`."""
        raise NotImplementedError(f"{type(self).__name__}'s step is not one weighted sum of perturbations")

    def apply(self, plan: StepPlan) -> np.ndarray:
        """Move θ and the strategy's own state by `plan` (from this strategy's `plan`, here or in
        another process holding the same state); return the step."""
        raise NotImplementedError(f"{type(self).__name__}'s step is not one weighted sum of perturbations")

    @classmethod
    def replicable(cls) -> bool:
        """`theta_on_node`: its update can be made wherever a copy of its state is, from a few
        numbers per offspring (`workers.theta: node`)."""
        return cls.theta_on_node

    def behaviour_candidates(self) -> list[Perturbation]:
        """With a `behaviour`: the parents whose behaviour must be played before `ask` (one
        episode each), as Perturbation(0, 0, parent). Default: none."""
        return []

    def tell_behaviours(
        self, candidates: Sequence[Perturbation], returns: Sequence[float], behaviours: Sequence[np.ndarray]
    ) -> None:
        """The returns and behaviours of the `behaviour_candidates` episodes, in their order."""

    def validation_candidates(self, offspring: Sequence[Perturbation], scores: Sequence[float]) -> list[Perturbation]:
        """With `validation_episodes`: after the generation's scores, the candidates that play
        `validation_episodes` more episodes each. Default: none."""
        return []

    def search_state(self):
        """What workers need to make this generation's candidates (see `search.py`); strategies
        with a per-coordinate scale return a `DiagonalSearch`."""
        return IsotropicSearch(self.theta, self.sigma)

    def candidate(self, p: Perturbation) -> np.ndarray:
        """The parameter vector that offspring `p` plays (for use as a library: a worker writes it
        into its policy's buffer instead)."""
        return self.search_state().write(self.noise, p, out=np.empty_like(self.theta))

    def _check_told(self, offspring: Sequence[Perturbation], scores: Sequence[float]) -> np.ndarray:
        if len(offspring) != self.lam or len(scores) != self.lam:
            raise ValueError(f"tell needs λ = {self.lam} offspring and scores, got {len(offspring)} and {len(scores)}")
        return sanitize(scores)

    def state_dict(self) -> dict:
        """Everything `tell` changes, as numpy arrays and numbers (a checkpoint's optimizer.npz):
        the strategy's own arrays, not copies (a θ-sized copy each is what a large model cannot
        spare), so write or put them before the next `tell`."""
        return {"theta": self.theta, "sigma": self.sigma}

    def load_state_dict(self, state: dict) -> None:
        """Back to a `state_dict` (a resume): the next `tell` is the one the saved run would have made."""
        theta = np.asarray(state["theta"], dtype=np.float32)
        if theta.shape != self.theta.shape:
            raise ValueError(f"state θ has shape {theta.shape}, expected {self.theta.shape}")
        self.theta[:] = theta
        self.sigma = float(state["sigma"])
