"""What every policy is: a flat float32 parameter buffer θ and the calls a worker makes on it.
No torch here: a policy computed in numpy (es_ray.policies.mlp) plays without it.

ES moves a flat vector θ; a policy keeps its parameters as views into one buffer
(`flat_numpy`), so loading θ + σε into it is a single in-place write with no per-offspring
rebuild or copy. `es_ray.policies.torch_policy.FlatPolicy` is this interface over torch parameters.
"""

from __future__ import annotations

import numpy as np


class Policy:
    """The interface of a policy. A subclass sets `num_params` and `flat_numpy` (the buffer
    that every parameter is a view of) and implements `from_config`, `init_theta` and `act`."""

    num_params: int
    flat_numpy: np.ndarray

    def param_shapes(self) -> list[tuple[int, ...]]:
        """The shape of each parameter, in the order of the flat buffer."""
        raise NotImplementedError

    def set_flat(self, theta: np.ndarray) -> None:
        np.copyto(self.flat_numpy, theta)

    def get_flat(self) -> np.ndarray:
        return self.flat_numpy.copy()

    def act(self, obs: np.ndarray):
        raise NotImplementedError

    def outputs(self, obs: np.ndarray) -> np.ndarray:
        """The raw numbers `act` maps to an action, for one observation, computed as an episode
        computes them; the numeric fingerprint hashes them (es_ray.play.numerics). A subclass
        whose `act` hides its outputs overrides this; the default is the action itself."""
        return np.asarray(self.act(obs))

    def refresh(self) -> None:
        """Called after new parameters were written into `flat_numpy`."""

    def episode_act(self, seed: int, training: bool):
        """What plays the episode from `seed`: `act`, or for a training episode of a policy with
        exploration noise, `act` with the episode's own noise draws."""
        return self.act

    def action_noise_rng(self, seed: int, training: bool) -> np.random.Generator | None:
        return None

    def lockstep(self, slots: int, layout):
        """A network playing `slots` offspring at once under low-rank noise (es_ray.policies.lockstep_nets)."""
        raise NotImplementedError(f"{type(self).__name__} has no lockstep network")

    def lockstep_input(self, obs) -> np.ndarray:
        """One observation as a row of the lockstep batch (float32)."""
        return np.asarray(obs, dtype=np.float32)

    def action_of(self, y: np.ndarray, noise_rng: np.random.Generator | None = None):
        """The action for the network's outputs `y` (one row): the greedy argmax."""
        return int(np.argmax(y))

    # Policy state besides θ (see es_ray.policies.state): a subclass that needs some declares
    # the entries it needs, how the fixed ones are made and what episodes accumulate.
    state_names: tuple[str, ...] = ()  # the entries `set_state` needs
    statistic = None  # an es_ray.policies.state.EpisodeStatistic accumulated from training episodes

    def initial_state(self, env, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """The state a run starts from, made once by the driver (may play `env`, draw from `rng`)."""
        return {}

    def probe_state(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """A made-up state of the right shapes, drawn from `rng` and playing nothing, for the
        numeric fingerprint (es_ray.play.numerics); a policy that declares state and does not
        implement this is fingerprinted by numpy's kernels alone."""
        if self.state_names:
            raise NotImplementedError(f"{type(self).__name__} makes no probe state")
        return {}

    def set_state(self, state: dict[str, np.ndarray]) -> None:
        """Install a state (`initial_state`'s, or a later one folded from episodes)."""
        missing = [k for k in self.state_names if k not in state]
        if missing:
            raise ValueError(f"{type(self).__name__} needs policy state {missing}; got {sorted(state)}")
        self._install_state(state)

    def _install_state(self, state: dict[str, np.ndarray]) -> None:
        pass

    def has_state(self) -> bool:
        """Whether `set_state` has been given what the policy needs to act."""
        return not self.state_names
