"""Low-rank candidates of a causal language model in one batched forward (`llm:` with
`optimizer.noise: lowrank` and `workers.lockstep: K`).

θ_t's weights are held once, in the model (es_ray.policies.causal_lm); the batch's sequences
belong to K candidates, P = `llm.problems` consecutive sequences each, and every layer adds its
candidate's term to its output in the forward, so that θ_t + σε is never written (EGGROLL,
Sarkar et al. 2025, eq. 4 and its batched forward). A weight's ε_W = A Bᵀ/√r (the factors of
es_ray.optimizers.lowrank.LowRankLayout, A: rows × r, B: cols × r) and a vector's ε_v enter as

    nn.Linear     W: out × in,  y = x Wᵀ + b      y += c_m · (x B) Aᵀ + c · ε_b
    Conv1D        W: in × out,  y = x W + b       y += c_m · (x A) Bᵀ + c · ε_b      (GPT-2)
    nn.Embedding  W: n × dim,   y = W[ids]        y += c_m · A[ids] Bᵀ
    nn.LayerNorm  y = n(x) · w + b                y += c · (n(x) · ε_w + ε_b)
    …RMSNorm      y = w · x / rms(x)              y += c · ε_w · x / rms(x)          (Llama, Qwen2)

with c = sign · σ for the candidate and c_m = c/√r; n(x) is x normalised without the affine
part, recomputed from the layer's input. Every one of these layers is linear in its
parameters, so its output is that of the same layer at θ_t + cε, up to rounding. A tensor used
by two layers (GPT-2's embedding and its tied output layer) gets its term in both. A model with
a parameter in any other kind of layer is refused (`unsupported_layers`), before Ray starts.

No K × d array exists: a candidate's factors are its noise slice (Σ r·(rows + cols) + Σ |v|
numbers), as torch tensors of K × rows × r at most per layer.
"""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import contextmanager

import numpy as np

from es_ray.optimizers.lowrank import LowRankLayout


def _layer_kind(module) -> str | None:
    """How a layer uses its parameters, as this module's table names it; None: not supported.
    A subclass with a forward of its own (OPT's positions: offsets from the attention mask;
    Gemma's scaled embedding) computes something else, so it is not one of them."""
    from torch import nn
    from transformers.pytorch_utils import Conv1D

    for base, kind in (
        (nn.Linear, "linear"),
        (Conv1D, "conv1d"),
        (nn.Embedding, "embedding"),
        (nn.LayerNorm, "layernorm"),
    ):
        if isinstance(module, base):
            return kind if type(module).forward is base.forward else None
    eps = getattr(module, "variance_epsilon", getattr(module, "eps", None))
    names = {n for n, _ in module.named_parameters(recurse=False)}
    if type(module).__name__.endswith("RMSNorm") and names == {"weight"} and isinstance(eps, float):
        return "rmsnorm"
    return None


SUPPORTED = "Linear, Conv1D, Embedding, LayerNorm or RMSNorm"


def unsupported_layers(model) -> list[str]:
    """'name (Class)' of every layer that holds a parameter and is not one of the kinds above."""
    return [
        f"{name or 'the model'} ({type(m).__name__})"
        for name, m in model.named_modules()
        if any(True for _ in m.parameters(recurse=False)) and _layer_kind(m) is None
    ]


class LowRankCandidates:
    """Forward hooks on every layer of `model` (whose parameters, in `model.parameters()` order,
    are `layout`'s blocks) that add the loaded candidates' terms while `playing`."""

    def __init__(self, model, layout: LowRankLayout):
        import torch

        bad = unsupported_layers(model)
        if bad:
            raise ValueError(f"low-rank candidates need {SUPPORTED} layers, not {bad[0]}")
        self.layout = layout
        block_of = {id(p): i for i, p in enumerate(model.parameters())}
        if len(block_of) != len(layout.blocks):
            raise ValueError(f"the model has {len(block_of)} parameter tensors, the layout {len(layout.blocks)}")
        self.factors: list = [None] * len(layout.blocks)  # block -> (A, B) (K × rows × r, K × cols × r) or V (K × rows)
        self.loaded = 0  # K of the loaded batch
        self.candidates = 0  # K while `playing`; 0: no terms (θ_t itself)
        self.sequences = 0  # the batch's sequences, K · P
        self.handles = []
        for module in model.modules():
            kind = _layer_kind(module)
            params = dict(module.named_parameters(recurse=False))
            if kind is None or not params:
                continue
            weight = block_of[id(params["weight"])]
            bias = block_of[id(params["bias"])] if params.get("bias") is not None else None
            hook = getattr(self, f"_{kind}")
            self.handles.append(module.register_forward_hook(self._hook(hook, weight, bias)))
        self._torch = torch

    def load(self, slices: Sequence[np.ndarray | None], coefficients: Sequence[float], per_candidate: int) -> None:
        """The batch's K candidates: each one's noise slice (None: θ_t itself) and c = sign · σ;
        each has `per_candidate` consecutive sequences of the batch."""
        torch = self._torch
        k, r = len(slices), self.layout.rank
        zero = np.zeros(self.layout.noise_dim, dtype=np.float32)
        z = torch.from_numpy(np.stack([zero if s is None else s for s in slices]).astype(np.float32, copy=False))
        c = torch.tensor([0.0 if s is None else float(x) for s, x in zip(slices, coefficients, strict=True)])
        cm = c * float(self.layout.inv_sqrt_rank)
        for i, (block, start) in enumerate(zip(self.layout.blocks, self.layout.noise_offsets, strict=True)):
            if not block.is_matrix:
                self.factors[i] = z[:, start : start + block.rows] * c[:, None]
                continue
            a = z[:, start : start + block.rows * r].reshape(k, block.rows, r) * cm[:, None, None]
            b = z[:, start + block.rows * r : start + r * (block.rows + block.cols)].reshape(k, block.cols, r)
            self.factors[i] = (a, b)
        self.loaded, self.sequences = k, k * per_candidate

    @contextmanager
    def playing(self):
        """The loaded candidates' terms in every forward inside the block, none after."""
        self.candidates = self.loaded
        try:
            yield self
        finally:
            self.candidates = 0

    def _hook(self, term, weight: int, bias: int | None):
        def hook(module, args, output):
            if not self.candidates:
                return None
            k, x = self.candidates, args[0]
            if output.shape[0] == 1 and self.sequences > 1:  # one row for the whole batch (positions)
                output = output.expand(self.sequences, *output.shape[1:]).contiguous()
                x = x.expand(self.sequences, *x.shape[1:])
            elif not output.is_contiguous():
                output = output.contiguous()
            # the batch is candidate-major: sequence s belongs to candidate s // P; the layer's
            # output is its own new tensor, so the term is added into it, allocating nothing more
            term(module, x, output.view(k, -1, output.shape[-1]), weight, bias, k)
            return output

        return hook

    @staticmethod
    def _rows(x, k: int):
        return x.reshape(k, -1, x.shape[-1])

    def _add_vector(self, out, block: int | None) -> None:
        if block is not None:
            out.add_(self.factors[block][:, None, :])

    def _linear(self, module, x, out, weight, bias, k):
        a, b = self.factors[weight]
        out.baddbmm_(self._rows(x, k) @ b, a.transpose(1, 2))
        self._add_vector(out, bias)

    def _conv1d(self, module, x, out, weight, bias, k):
        a, b = self.factors[weight]
        out.baddbmm_(self._rows(x, k) @ a, b.transpose(1, 2))
        self._add_vector(out, bias)

    def _embedding(self, module, ids, out, weight, bias, k):
        a, b = self.factors[weight]
        ids = ids.reshape(k, -1)
        picked = self._torch.gather(a, 1, ids.unsqueeze(-1).expand(-1, -1, a.shape[-1]))
        out.baddbmm_(picked, b.transpose(1, 2))

    def _layernorm(self, module, x, out, weight, bias, k):
        n = self._torch.nn.functional.layer_norm(x, module.normalized_shape, None, None, module.eps)
        out.addcmul_(self._rows(n, k), self.factors[weight][:, None, :])
        self._add_vector(out, bias)

    def _rmsnorm(self, module, x, out, weight, bias, k):
        eps = getattr(module, "variance_epsilon", getattr(module, "eps", None))
        x = x.float()
        n = x * self._torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + eps)
        out.addcmul_(self._rows(n, k), self.factors[weight][:, None, :])
