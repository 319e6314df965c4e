"""Policies on vector observations, computed in numpy: `mlp` and `linear`. No torch here.

At batch 1 a small network is all call overhead in torch (~10 op dispatches per layer); its
numpy forward is one BLAS product and one elementwise call per layer, several times faster
(`python -m es_ray.bench --parts g`), and a worker that plays it never imports torch
(seconds of CPU per process). `policy.backend: torch` plays the MLP through torch.nn layers
instead (es_ray.policies.torch_policy.TorchMLPPolicy), as es_ray 0.2 did: its outputs differ from
these in the last bits, so a run saved by 0.2 resumes with it (es_ray.config.upgrade_saved).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from es_ray.config import PolicyConfig
from es_ray.policies import obs_norm
from es_ray.policies.base import Policy
from es_ray.policies.obs_norm import ObservationStatistic

ACTION_NOISE_STREAM = 0xAC7  # mixed into an episode's seed for its action noise


def relu(y: np.ndarray) -> np.ndarray:
    return np.maximum(y, np.float32(0))


def elu(y: np.ndarray) -> np.ndarray:
    return np.where(y > 0, y, np.expm1(np.minimum(y, np.float32(0))))  # the minimum: no overflow in expm1


ACTIVATIONS = {"tanh": np.tanh, "relu": relu, "elu": elu}  # torch.nn's Tanh, ReLU, ELU (alpha 1)


def mlp_shapes(obs_dim: int, hidden: list[int], outputs: int) -> list[tuple[int, ...]]:
    """Weight (out × in), then bias, for each layer: torch.nn.Linear's order in the flat buffer."""
    shapes, width = [], obs_dim
    for h in [*hidden, outputs]:
        shapes += [(h, width), (h,)]
        width = h
    return shapes


class VectorPolicy(Policy):
    """What comes before and after the network of a policy on vector observations: with
    `obs_norm` the observations are first normalised by the running moments of the policy
    state (es_ray.policies.obs_norm); the outputs become the greedy argmax for a Discrete
    action space, and for a Box one are clipped to its bounds (`box_action: clip`, the OpenAI
    starter's continuous actions) or squashed into them by tanh (`tanh`); with `action_noise`
    > 0, training episodes add N(0, action_noise²) to each Box action before the clip (the
    starter's ac_noise_std), drawn from the episode's seed. A subclass computes `outputs`."""

    def _init_io(self, obs_dim, action_space, obs_norm, obs_norm_prob, box_action, action_noise) -> int:
        """The observation moments (declared as policy state with `obs_norm`) and the action
        mapping; returns the number of outputs."""
        self.obs_dim = obs_dim
        self.obs_norm, self.box_action, self.action_noise = obs_norm, box_action, action_noise
        if obs_norm:  # declared: the running moments, accumulated from training episodes
            self.state_names = ("obs_count", "obs_mean", "obs_m2")
            self.statistic = ObservationStatistic(obs_norm_prob)
            self._obs_mean: np.ndarray | None = None
            self._obs_inv_std: np.ndarray | None = None
        self.discrete = isinstance(action_space, gym.spaces.Discrete)
        if not self.discrete:
            self.low, self.high = action_space.low, action_space.high
            self.action_shape = action_space.shape
        return int(action_space.n) if self.discrete else int(np.prod(action_space.shape))

    @staticmethod
    def _options(cfg: PolicyConfig, observation_space: gym.Space, action_space: gym.Space) -> dict:
        obs_norm = cfg.obs_norm
        if obs_norm is None:  # on by default where observations and actions are continuous
            obs_norm = isinstance(observation_space, gym.spaces.Box) and isinstance(action_space, gym.spaces.Box)
        return {
            "obs_norm": obs_norm,
            "obs_norm_prob": cfg.obs_norm_prob,
            "box_action": cfg.box_action,
            "action_noise": cfg.action_noise,
        }

    def initial_state(self, env, rng: np.random.Generator) -> dict[str, np.ndarray]:
        return obs_norm.initial_state((self.obs_dim,)) if self.obs_norm else {}

    def probe_state(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        if not self.obs_norm:
            return {}
        mean = rng.standard_normal(self.obs_dim)
        return obs_norm.Moments(100.0, mean, 100.0 * rng.uniform(0.5, 2.0, self.obs_dim)).as_state()

    def _install_state(self, state: dict[str, np.ndarray]) -> None:
        if self.obs_norm:
            self._obs_mean, self._obs_inv_std = obs_norm.Moments.from_state(state).mean_and_inv_std()

    def has_state(self) -> bool:
        return not self.obs_norm or self._obs_mean is not None

    def normalise(self, obs: np.ndarray) -> np.ndarray:
        """What the network sees: the observation as float32, normalised and clipped with `obs_norm`."""
        x = np.asarray(obs, dtype=np.float32).ravel()
        if self.obs_norm:
            x = np.clip((x - self._obs_mean) * self._obs_inv_std, -obs_norm.CLIP, obs_norm.CLIP)
        return x

    def outputs(self, obs: np.ndarray) -> np.ndarray:
        """The network's outputs for one observation (before argmax, clip or tanh)."""
        raise NotImplementedError

    def act(self, obs: np.ndarray, noise_rng: np.random.Generator | None = None):
        return self.action_of(self.outputs(obs), noise_rng)

    def action_of(self, y: np.ndarray, noise_rng: np.random.Generator | None = None):
        """The action for the network's outputs y: argmax, or the Box action (with its noise)."""
        if self.discrete:
            return int(np.argmax(y))
        y = y.reshape(self.action_shape)
        a = self.low + (np.tanh(y) + 1) * 0.5 * (self.high - self.low) if self.box_action == "tanh" else y
        if noise_rng is not None:
            a = a + self.action_noise * noise_rng.standard_normal(self.action_shape)
        return np.clip(a, self.low, self.high).astype(np.float32)

    def lockstep_input(self, obs) -> np.ndarray:
        return self.normalise(obs)

    def action_noise_rng(self, seed: int, training: bool) -> np.random.Generator | None:
        """The episode's own action-noise draws (the same on any worker), or None: no noise."""
        if not (training and self.action_noise > 0 and not self.discrete):
            return None
        return np.random.default_rng([ACTION_NOISE_STREAM, seed])

    def episode_act(self, seed: int, training: bool):
        rng = self.action_noise_rng(seed, training)
        return self.act if rng is None else (lambda obs: self.act(obs, rng))


class MLPPolicy(VectorPolicy):
    """Vector observations → hidden layers (tanh, relu or elu) → one output per action, each
    layer y = W x + b in float32 on numpy views of the flat buffer (see VectorPolicy for the
    observations and actions around it)."""

    def __init__(
        self,
        obs_dim: int,
        action_space: gym.Space,
        hidden: list[int],
        activation: str = "tanh",
        obs_norm: bool = False,
        obs_norm_prob: float = 0.01,
        box_action: str = "clip",
        action_noise: float = 0.0,
    ):
        out = self._init_io(obs_dim, action_space, obs_norm, obs_norm_prob, box_action, action_noise)
        self.activation = activation
        self.shapes = mlp_shapes(obs_dim, list(hidden), out)
        self.num_params = sum(int(np.prod(s)) for s in self.shapes)
        self.flat_numpy = np.zeros(self.num_params, dtype=np.float32)
        views, offset = [], 0
        for shape in self.shapes:
            size = int(np.prod(shape))
            views.append(self.flat_numpy[offset : offset + size].reshape(shape))
            offset += size
        self._layers = list(zip(views[0::2], views[1::2], strict=True))  # (W, b) per layer
        self._activation = ACTIVATIONS[activation]

    @classmethod
    def from_config(cls, cfg: PolicyConfig, observation_space: gym.Space, action_space: gym.Space) -> MLPPolicy:
        if len(observation_space.shape) != 1:
            raise ValueError(f"mlp needs vector observations, got shape {observation_space.shape}")
        return cls(
            observation_space.shape[0],
            action_space,
            cfg.hidden,
            cfg.activation,
            **cls._options(cfg, observation_space, action_space),
        )

    def param_shapes(self) -> list[tuple[int, ...]]:
        return list(self.shapes)

    def init_theta(self, rng: np.random.Generator) -> np.ndarray:
        """Weights N(0, 1/fan_in) so every layer starts near unit gain; biases 0."""
        parts = []
        for shape in self.param_shapes():
            parts.append(rng.standard_normal(shape) / np.sqrt(shape[1]) if len(shape) == 2 else np.zeros(shape))
        return np.concatenate([x.ravel() for x in parts]).astype(np.float32)

    def outputs(self, obs: np.ndarray) -> np.ndarray:
        x = self.normalise(obs)
        for weight, bias in self._layers[:-1]:
            x = self._activation(weight @ x + bias)
        weight, bias = self._layers[-1]
        return weight @ x + bias

    def lockstep(self, slots: int, layout):
        from es_ray.policies.lockstep_nets import MLPLockstep

        return MLPLockstep(self, slots, layout)


class LinearPolicy(MLPPolicy):
    """A linear map from (normalised) observations to actions, starting from θ = 0 (as ARS,
    Mania et al. 2018, and EvoTorch's GymNE start): the MLP without hidden layers."""

    def __init__(self, obs_dim: int, action_space: gym.Space, **options):
        super().__init__(obs_dim, action_space, [], **options)

    @classmethod
    def from_config(cls, cfg: PolicyConfig, observation_space: gym.Space, action_space: gym.Space) -> LinearPolicy:
        if len(observation_space.shape) != 1:
            raise ValueError(f"linear needs vector observations, got shape {observation_space.shape}")
        return cls(observation_space.shape[0], action_space, **cls._options(cfg, observation_space, action_space))

    def init_theta(self, rng: np.random.Generator) -> np.ndarray:
        return np.zeros(self.num_params, dtype=np.float32)
