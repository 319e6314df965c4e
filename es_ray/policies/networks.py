"""Policy networks whose parameters live in one flat float32 buffer.

ES moves a flat vector θ; `FlatPolicy` makes every torch parameter a view into one
buffer, so loading θ + σε into the network is a single in-place write (`flat_numpy`)
with no per-offspring rebuild or copy.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from es_ray.config import PolicyConfig
from es_ray.policies import obs_norm
from es_ray.policies.obs_norm import ObservationStatistic
from es_ray.registry import POLICIES

ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}
BOX_ACTIONS = ("clip", "tanh")  # how outputs become a Box action
ACTION_NOISE_STREAM = 0xAC7  # mixed into an episode's seed for its action noise
CONV_STRIDES = (4, 2, 1)  # the Nature network's three convolutions


class FlatPolicy(nn.Module):
    """Base class: call `_flatten()` at the end of `__init__` of a subclass."""

    def _flatten(self) -> None:
        params = list(self.parameters())
        self.num_params = sum(p.numel() for p in params)
        self.flat = torch.zeros(self.num_params, dtype=torch.float32)
        offset = 0
        for p in params:
            p.requires_grad_(False)
            p.data = self.flat[offset : offset + p.numel()].view_as(p)
            offset += p.numel()
        self.flat_numpy = self.flat.numpy()  # shares memory with every parameter

    def param_shapes(self) -> list[tuple[int, ...]]:
        """The shape of each parameter tensor, in the order of the flat buffer."""
        return [tuple(p.shape) for p in self.parameters()]

    def set_flat(self, theta: np.ndarray) -> None:
        np.copyto(self.flat_numpy, theta)

    def get_flat(self) -> np.ndarray:
        return self.flat_numpy.copy()

    def act(self, obs: np.ndarray):
        raise NotImplementedError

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


class MLPPolicy(FlatPolicy):
    """Vector observations → hidden layers → one output per action: the greedy argmax for a
    Discrete action space; for a Box one the outputs clipped to its bounds (`box_action: clip`,
    the OpenAI starter's continuous actions) or squashed into them by tanh (`tanh`). With
    `obs_norm` the observations are first normalised by the running moments of the policy state
    (es_ray.policies.obs_norm); with `action_noise` > 0, training episodes add N(0, action_noise²) to each
    Box action before the clip (the starter's ac_noise_std), drawn from the episode's seed."""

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
        super().__init__()
        out = self._init_io(obs_dim, action_space, obs_norm, obs_norm_prob, box_action, action_noise)
        layers, width = [], obs_dim
        for h in hidden:
            layers += [nn.Linear(width, h), ACTIVATIONS[activation]()]
            width = h
        layers.append(nn.Linear(width, out))
        self.net = nn.Sequential(*layers)
        self._flatten()

    def _init_io(self, obs_dim, action_space, obs_norm, obs_norm_prob, box_action, action_noise) -> int:
        """What comes before and after the network: the observation moments (declared as
        policy state with `obs_norm`) and the action mapping; returns the number of outputs."""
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
        self._obs = torch.zeros(1, obs_dim)
        return int(action_space.n) if self.discrete else int(np.prod(action_space.shape))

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

    def init_theta(self, rng: np.random.Generator) -> np.ndarray:
        """Weights N(0, 1/fan_in) so every layer starts near unit gain; biases 0."""
        parts = []
        for p in self.net.parameters():
            if p.dim() == 2:
                parts.append(rng.standard_normal(p.shape) / np.sqrt(p.shape[1]))
            else:
                parts.append(np.zeros(p.shape))
        return np.concatenate([x.ravel() for x in parts]).astype(np.float32)

    def initial_state(self, env, rng: np.random.Generator) -> dict[str, np.ndarray]:
        return obs_norm.initial_state(self._obs.shape[1:]) if self.obs_norm else {}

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

    @torch.inference_mode()
    def outputs(self, obs: np.ndarray) -> np.ndarray:
        """The network's outputs for one observation (before argmax, clip or tanh)."""
        self._obs[0].copy_(torch.from_numpy(self.normalise(obs)))
        return self.net(self._obs)[0].numpy()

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

    def lockstep(self, slots: int, layout):
        from es_ray.policies.lockstep_nets import MLPLockstep

        return MLPLockstep(self, slots, layout)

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


class LinearPolicy(MLPPolicy):
    """A linear map from (normalised) observations to actions, starting from θ = 0 (as ARS,
    Mania et al. 2018, and EvoTorch's GymNE start). It acts through numpy views of the flat
    buffer, a few times faster than torch for so small a map (tested equal)."""

    def __init__(self, obs_dim: int, action_space: gym.Space, **options):
        super().__init__(obs_dim, action_space, [], **options)
        layer = self.net[0]
        out, width = layer.weight.shape
        self._weight = self.flat_numpy[: out * width].reshape(out, width)  # nn.Linear: weight, then bias
        self._bias = self.flat_numpy[out * width :]

    @classmethod
    def from_config(cls, cfg: PolicyConfig, observation_space: gym.Space, action_space: gym.Space) -> LinearPolicy:
        if len(observation_space.shape) != 1:
            raise ValueError(f"linear needs vector observations, got shape {observation_space.shape}")
        return cls(observation_space.shape[0], action_space, **cls._options(cfg, observation_space, action_space))

    def init_theta(self, rng: np.random.Generator) -> np.ndarray:
        return np.zeros(self.num_params, dtype=np.float32)

    def outputs(self, obs: np.ndarray) -> np.ndarray:
        return self._weight @ self.normalise(obs) + self._bias


class ModulePolicy(MLPPolicy):
    """Any `torch.nn.Module` of the user's as a policy (`policy.name: package.module:MyNet`, a
    module class or a function returning a module): built as `MyNet(observation_space,
    action_space, **policy.kwargs)` and called on a batch of
    one observation (float32, shaped as the space), its outputs mapped to an action as the MLP's
    are (Discrete: argmax; Box: clip or tanh, with `obs_norm` and `action_noise` as for mlp).
    Its parameters become views into the one flat buffer; θ₀ is the module's own initialisation,
    drawn under a torch seed taken from the run's seed (the same on every machine)."""

    def __init__(self, module_class, observation_space: gym.Space, action_space: gym.Space, kwargs: dict, **io):
        FlatPolicy.__init__(self)
        self.module_class, self.kwargs = module_class, dict(kwargs)
        self.spaces = (observation_space, action_space)
        self.obs_shape = tuple(observation_space.shape)
        out = self._init_io(int(np.prod(self.obs_shape)), action_space, **io)
        self.module = self._build()
        self._flatten()
        if self.num_params == 0:
            raise ValueError(f"{module_class.__name__} has no parameters for ES to search")
        with torch.inference_mode():  # one call now: a wrong output size is named before any episode
            y = self.module(torch.zeros((1, *self.obs_shape)))
        y = y[0] if isinstance(y, (tuple, list)) else y
        if not isinstance(y, torch.Tensor) or y.numel() != out:
            got = tuple(y.shape) if isinstance(y, torch.Tensor) else type(y).__name__
            raise ValueError(
                f"{module_class.__name__} returned {got} for one observation; {action_space} needs {out} outputs"
            )

    def _build(self) -> nn.Module:
        module = self.module_class(*self.spaces, **self.kwargs)
        if not isinstance(module, nn.Module):
            raise TypeError(f"{self.module_class!r} made a {type(module).__name__}, not a torch.nn.Module")
        return module

    def init_theta(self, rng: np.random.Generator) -> np.ndarray:
        """The parameters of a module built afresh under torch seed ← `rng` (the run's INIT stream),
        in the order of the flat buffer, without touching the process's own torch random state."""
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(rng.integers(2**63)))
            fresh = self._build()
        return torch.cat([p.detach().reshape(-1).float() for p in fresh.parameters()]).numpy().copy()

    @torch.inference_mode()
    def outputs(self, obs: np.ndarray) -> np.ndarray:
        x = torch.from_numpy(self.normalise(obs)).reshape((1, *self.obs_shape))
        y = self.module(x)
        y = y[0] if isinstance(y, (tuple, list)) else y
        return y.reshape(-1).numpy()

    def lockstep(self, slots: int, layout):
        raise NotImplementedError(f"{self.module_class.__name__} (a torch.nn.Module policy) has no lockstep network")


def collect_reference_batch(env, size: int, keep_prob: float, rng: np.random.Generator) -> np.ndarray:
    """States seen while playing uniformly random actions, each kept with probability
    `keep_prob`, until `size` are kept (the paper: 128 states at 1%)."""
    env.action_space.seed(int(rng.integers(2**31)))
    kept = []
    obs, _ = env.reset(seed=int(rng.integers(2**31)))
    while len(kept) < size:
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if rng.random() < keep_prob:
            kept.append(np.array(obs))
        if terminated or truncated:
            obs, _ = env.reset(seed=int(rng.integers(2**31)))
    return np.stack(kept)


class VirtualBatchNorm(nn.Module):
    """Batch norm whose statistics come from a fixed reference batch (Salimans et al. 2016).

    `update_stats` normalises the reference batch by its own statistics and stores them;
    every other forward uses the stored ones, so an action never depends on what else is in
    a batch. The shift β is trainable; with `scale` the output is (1 + a)·x̂ + β, so that
    weight decay pulls the scale towards 1, as in the paper's code.
    """

    def __init__(self, channels: int, scale: bool = False, eps: float = 1e-8):
        super().__init__()
        self.eps = eps
        self.beta = nn.Parameter(torch.zeros(channels))
        self.scale = nn.Parameter(torch.zeros(channels)) if scale else None
        self.register_buffer("mean", torch.zeros(channels))
        self.register_buffer("var", torch.ones(channels))
        self.register_buffer("inv_std", torch.ones(channels))
        self.update_stats = False

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shape = (1, -1) + (1,) * (x.dim() - 2)  # per channel for conv maps, per unit for vectors
        if self.update_stats:
            # Two passes, mean then mean square of the centred batch: as exact as var_mean and,
            # on CPU, several times faster than its reduction over (N, H, W).
            dims = [0] + list(range(2, x.dim()))
            self.mean.copy_(x.mean(dim=dims))
            centred = x - self.mean.view(shape)
            self.var.copy_((centred * centred).mean(dim=dims))
            self.inv_std.copy_(torch.rsqrt(self.var + self.eps))
        else:
            centred = x - self.mean.view(shape)
        y = centred * self.inv_std.view(shape)
        if self.scale is not None:
            y = y * (1 + self.scale.view(shape))
        return y + self.beta.view(shape)


class NaturePolicy(FlatPolicy):
    """The DQN "Nature" network with ELU and virtual batch norm after every layer
    (Chrabaszcz et al. 2018, Fig. 3): conv 32×8×8/4 → conv 64×4×4/2 → conv 64×3×3/1 →
    fc 512 → fc |A|. Layers have no bias (each VBN's β shifts); the last VBN also scales.
    Input: uint8 frames (4, 84, 84) scaled to [0, 1] by /255."""

    state_names = ("reference_batch",)

    def __init__(
        self,
        in_channels: int,
        num_actions: int,
        init_std: float = 0.05,
        fast: bool = True,
        reference_size: int = 128,
        reference_prob: float = 0.01,
    ):
        super().__init__()
        self.init_std, self.fast = init_std, fast
        self.reference_size, self.reference_prob = reference_size, reference_prob
        self.fused: list[tuple] = []  # per layer: weight and F.batch_norm arguments
        self.features = nn.Sequential(
            nn.Conv2d(in_channels, 32, 8, stride=4, bias=False),
            VirtualBatchNorm(32),
            nn.ELU(),
            nn.Conv2d(32, 64, 4, stride=2, bias=False),
            VirtualBatchNorm(64),
            nn.ELU(),
            nn.Conv2d(64, 64, 3, stride=1, bias=False),
            VirtualBatchNorm(64),
            nn.ELU(),
            nn.Flatten(),
            nn.Linear(64 * 7 * 7, 512, bias=False),
            VirtualBatchNorm(512),
            nn.ELU(),
            nn.Linear(512, num_actions, bias=False),
            VirtualBatchNorm(num_actions, scale=True),
        )
        self.vbn = [m for m in self.features if isinstance(m, VirtualBatchNorm)]
        self.layers = [m for m in self.features if isinstance(m, (nn.Conv2d, nn.Linear))]
        self.reference: torch.Tensor | None = None
        self._reference_nhwc: torch.Tensor | None = None
        self._obs = torch.zeros(1, in_channels, 84, 84)
        self._flatten()

    @classmethod
    def from_config(cls, cfg: PolicyConfig, observation_space: gym.Space, action_space: gym.Space) -> NaturePolicy:
        shape = observation_space.shape
        if len(shape) != 3 or tuple(shape[1:]) != (84, 84):
            raise ValueError(f"nature needs stacked 84×84 frames, got shape {shape}")
        return cls(shape[0], int(action_space.n), cfg.init_std, cfg.fast, cfg.reference_size, cfg.reference_prob)

    def init_theta(self, rng: np.random.Generator) -> np.ndarray:
        """Weights from N(0, init_std) as in the paper; VBN shifts and scale offsets 0."""
        parts = []
        for p in self.parameters():
            is_weight = p.dim() > 1
            parts.append(rng.standard_normal(p.numel()) * self.init_std if is_weight else np.zeros(p.numel()))
        return np.concatenate(parts).astype(np.float32)

    def initial_state(self, env, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """The VBN reference batch, fixed for the whole run."""
        return {"reference_batch": collect_reference_batch(env, self.reference_size, self.reference_prob, rng)}

    def _install_state(self, state: dict[str, np.ndarray]) -> None:
        self.set_reference(state["reference_batch"])

    def has_state(self) -> bool:
        return self.reference is not None

    def set_reference(self, batch: np.ndarray) -> None:
        self.reference = torch.tensor(np.asarray(batch), dtype=torch.uint8)  # a private copy
        self._reference_nhwc = None  # the fused path's input (raw pixels, channels-last), made on first use

    @torch.inference_mode()
    def refresh(self) -> None:
        """Recompute the VBN statistics of the reference batch for the current θ."""
        if self.reference is None:
            raise RuntimeError("NaturePolicy needs a reference batch (set_reference) before use")
        if self.fast:
            self._refresh_fused()
            return
        for m in self.vbn:
            m.update_stats = True
        try:
            self.features(self.reference.float().div_(255.0))
        finally:
            for m in self.vbn:
                m.update_stats = False
        self._pack_fused()  # so that a fused forward never runs on copies of an older θ

    def _pack_fused(self) -> None:
        """Per layer, the weight and the VBN statistics as one fused batch-norm call; the
        subtraction of the mean stays before the scaling, so the result matches the plain path
        (folding the mean into a bias instead loses ~1e-5 to cancellation). Each convolution
        gets the memory format its fastest batch-1 kernel wants (measured, docs: Performance): oneDNN
        runs the first two 30–40 % faster in channels-last, while the 9×9 third one goes to
        torch's own kernel, which is fastest on plain NCHW."""
        self.fused = []
        for i, (layer, bn) in enumerate(zip(self.layers, self.vbn, strict=True)):
            w = layer.weight
            if i == 0:  # takes raw pixel values: the /255 of the input moves into the weight
                w = w * (1.0 / 255.0)
            if i < 2:
                w = w.contiguous(memory_format=torch.channels_last)
            scale = None if bn.scale is None else 1 + bn.scale
            self.fused.append((w, bn.mean, bn.var, scale, bn.beta, False, 0.0, bn.eps))

    @staticmethod
    def _linear_map(i: int, w: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        if i < 2:
            return F.conv2d(x, w, stride=CONV_STRIDES[i])
        if i == 2:  # NCHW in, so that the flatten below is a view and not a copy
            return F.conv2d(x.contiguous(), w, stride=CONV_STRIDES[i])
        return F.linear(x.flatten(1) if i == 3 else x, w)

    def _refresh_fused(self) -> None:
        """`VirtualBatchNorm.update_stats` for every layer (the same two-pass mean and variance),
        computed on the packed layers of the fast path; tests keep it equal to the module path."""
        self._pack_fused()  # its statistics tensors are the VBN buffers, filled in below
        if self._reference_nhwc is None:
            self._reference_nhwc = self.reference.float().contiguous(memory_format=torch.channels_last)
        x = self._reference_nhwc
        for i, ((w, mean, var, *rest), bn) in enumerate(zip(self.fused, self.vbn, strict=True)):
            y = self._linear_map(i, w, x)
            dims = [0] + list(range(2, y.dim()))
            shape = (1, -1) + (1,) * (y.dim() - 2)
            mean.copy_(y.mean(dim=dims))
            centred = y - mean.view(shape)
            var.copy_((centred * centred).mean(dim=dims))
            bn.inv_std.copy_(torch.rsqrt(var + bn.eps))
            if i < len(self.fused) - 1:
                x = F.elu(F.batch_norm(y, mean, var, *rest), inplace=True)

    def _forward_fused(self, x: torch.Tensor) -> torch.Tensor:
        """The network on raw pixel values 0–255 (as float), with the packed layers; written
        out layer by layer, which is a few per cent faster at batch 1 than a loop."""
        (w1, *n1), (w2, *n2), (w3, *n3), (w4, *n4), (w5, *n5) = self.fused
        x = F.elu(F.batch_norm(F.conv2d(x, w1, stride=4), *n1), inplace=True)
        x = F.elu(F.batch_norm(F.conv2d(x, w2, stride=2), *n2), inplace=True)
        x = F.elu(F.batch_norm(F.conv2d(x.contiguous(), w3, stride=1), *n3), inplace=True)
        x = F.elu(F.batch_norm(F.linear(x.flatten(1), w4), *n4), inplace=True)
        return F.batch_norm(F.linear(x, w5), *n5)

    @torch.inference_mode()
    def forward_batch(self, obs: np.ndarray, fused: bool = False) -> np.ndarray:
        """Outputs for a batch of uint8 states; row i equals the output for state i alone.
        `fused` uses the fast path of `act` (one fused batch-norm call per layer)."""
        x = torch.as_tensor(np.asarray(obs)).float()
        return (self._forward_fused(x) if fused else self.features(x.div_(255.0))).numpy()

    def lockstep(self, slots: int, layout):
        from es_ray.policies.lockstep_nets import NatureLockstep

        return NatureLockstep(self, slots, layout)

    def lockstep_input(self, obs) -> np.ndarray:
        return np.asarray(obs, dtype=np.uint8)  # raw pixels, as the fused path takes them

    @torch.inference_mode()
    def act(self, obs: np.ndarray) -> int:
        x = self._obs
        x[0].copy_(torch.as_tensor(np.asarray(obs)))
        if self.fast:  # raw pixels: the fused first layer carries the /255
            return int(self._forward_fused(x).numpy().argmax())
        return int(torch.argmax(self.features(x.div_(255.0))[0]))


def check_policy_class(obj) -> None:
    """What a policy plug-in must be (es_ray.registry's validator): a FlatPolicy subclass, or a
    torch.nn.Module subclass or a function returning a module (played through `ModulePolicy`)."""
    module_class = isinstance(obj, type) and issubclass(obj, nn.Module)
    factory = callable(obj) and not isinstance(obj, type)
    if not (module_class or factory):
        raise TypeError(
            f"{obj!r} is not a torch.nn.Module subclass or a function returning one "
            "(nor an es_ray.policies.networks.FlatPolicy)"
        )


def make_policy(cfg: PolicyConfig, observation_space: gym.Space, action_space: gym.Space) -> FlatPolicy:
    """The policy `cfg.name` names in es_ray.registry.POLICIES (auto: nature for stacked frames,
    mlp otherwise), built by its `from_config`; a plain torch.nn.Module through `ModulePolicy`."""
    name = cfg.name
    if name == "auto":
        name = "nature" if len(observation_space.shape) == 3 else "mlp"
    cls = POLICIES.get(name)
    if isinstance(cls, type) and issubclass(cls, FlatPolicy):
        return cls.from_config(cfg, observation_space, action_space)
    obs_norm = MLPPolicy._options(cfg, observation_space, action_space)
    return ModulePolicy(cls, observation_space, action_space, cfg.kwargs, **obs_norm)
