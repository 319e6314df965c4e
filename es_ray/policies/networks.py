"""The paper's policy network: the DQN "Nature" network with ELU and virtual batch norm, on
torch (`policy.name: nature`), and the reference batch its normalisation is computed from.

The other policies live beside it: `Policy`, the interface (es_ray.policies.base); `mlp` and
`linear` in numpy (es_ray.policies.mlp); the policies on torch.nn modules, `FlatPolicy`
among them (es_ray.policies.torch_policy); `make_policy` (es_ray.policies.make). Their names
are also importable from here, where es_ray 0.2 had them.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from es_ray.config import PolicyConfig
from es_ray.policies.make import check_policy_class, make_policy
from es_ray.policies.mlp import LinearPolicy, MLPPolicy
from es_ray.policies.torch_policy import FlatPolicy, ModulePolicy, TorchMLPPolicy

# Where es_ray 0.2 had them (and the API reference lists them): import paths that keep working.
__all__ = [
    "CONV_STRIDES",
    "FlatPolicy",
    "LinearPolicy",
    "MLPPolicy",
    "ModulePolicy",
    "NaturePolicy",
    "TorchMLPPolicy",
    "VirtualBatchNorm",
    "check_policy_class",
    "collect_reference_batch",
    "make_policy",
]

CONV_STRIDES = (4, 2, 1)  # the Nature network's three convolutions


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

    def probe_state(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """16 uniform random frames as the reference batch (its statistics are what the probe needs)."""
        return {"reference_batch": rng.integers(0, 256, (16, *self._obs.shape[1:]), dtype=np.uint8)}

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
        """Outputs for a batch of uint8 states; row i is state i's output up to float rounding, not
        bit for bit: a batched kernel may sum in another order than one state's (which `act`
        computes). `fused` uses the fast path of `act` (one fused batch-norm call per layer)."""
        x = torch.as_tensor(np.asarray(obs)).float()
        return (self._forward_fused(x) if fused else self.features(x.div_(255.0))).numpy()

    def lockstep(self, slots: int, layout):
        from es_ray.policies.lockstep_nets import NatureLockstep

        return NatureLockstep(self, slots, layout)

    def lockstep_input(self, obs) -> np.ndarray:
        return np.asarray(obs, dtype=np.uint8)  # raw pixels, as the fused path takes them

    @torch.inference_mode()
    def outputs(self, obs: np.ndarray) -> np.ndarray:
        """The network's outputs for one state, through the path `act` takes."""
        x = self._obs
        x[0].copy_(torch.as_tensor(np.asarray(obs)))
        if self.fast:
            return self._forward_fused(x).numpy()[0].copy()
        return self.features(x.div_(255.0))[0].numpy().copy()

    @torch.inference_mode()
    def act(self, obs: np.ndarray) -> int:
        x = self._obs
        x[0].copy_(torch.as_tensor(np.asarray(obs)))
        if self.fast:  # raw pixels: the fused first layer carries the /255
            return int(self._forward_fused(x).numpy().argmax())
        return int(torch.argmax(self.features(x.div_(255.0))[0]))
