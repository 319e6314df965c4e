"""Networks that play K offspring at once, each θ_t plus its own low-rank perturbation.

With `optimizer.noise: lowrank` (es_ray.optimizers.lowrank) slot k's weight matrix is W + c_k·A_k B_kᵀ/√r
(c_k = sign·σ), so one agent step of all K slots is

    linear:      y_k = W x_k + Â_k (B_kᵀ x_k),                Â_k = c_k A_k / √r
    convolution: y_k = W ∗ x_k + Σ_j Â_k[:, j] ⊗ (B_k[:, j] ∗ x_k)   (B_k's r columns as filters)

The convolutions' first term is one batched convolution for all K slots, which reads W once
instead of K times; every slot's B_kᵀ x_k comes out of that same convolution, every slot's B_k
stacked into the weight as extra output channels. The linear layers' products run one slot at a
time. Each slot then adds Â_k times its own r numbers per position. Vectors (biases, VBN shifts
and scales) are θ_v + c_k ε_v per slot. `time` splits a forward into the shared products
("shared", stacked outputs included), the per-slot corrections ("corrections") and VBN with ELU
("vbn"); "reference" is the slots' VBN statistics, made when an offspring enters a slot.

An offspring's outputs are the same bit for bit in any slot beside any companions
(tests/test_lockstep.py, under each of oneDNN's and ATen's instruction-set limits); that keeps θ
identical whatever the number of workers. What makes it so, operation by operation:
- a convolution (oneDNN) computes every image of the batch with the same kernel, and a slot's
  B_k is one more output channel of it;
- a matrix product (MKL) does not: sgemm blocks the rows of a product and a row's bits depend on
  its place in the blocking, so every product whose rows are slots (the Nature network's linear
  layers, each MLP layer) runs one slot at a time on a fresh copy of the slot's row, and a
  batched correction Â_k (B_kᵀ x_k) is elementwise multiplies and adds instead of torch.baddbmm;
- an elementwise function (ELU, tanh) may compute a vectorised body and a scalar tail apart
  (libm against SLEEF), so a batched call must not put one slot in the tail: the Nature
  network's layers hold a multiple of 64 numbers per slot (one thread, as a Ray worker has), and
  the MLP calls its activation per slot.
The outputs are not bit-equal to the one-offspring path (another order of float operations),
only close: a run with `workers.lockstep: K` is reproducible with the same K. Across CPUs of other
instruction sets the bits may differ (docs: Running, "Bit-identity across machines").
"""

from __future__ import annotations

import time

import numpy as np
import torch
from torch.nn import functional as F

from es_ray.optimizers.lowrank import LowRankLayout

ACTIVATIONS = {"tanh": torch.tanh, "relu": F.relu, "elu": F.elu}  # what torch.nn's Tanh, ReLU, ELU call


def one_row_products(x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """x @ w one row at a time, each row a fresh (so equally aligned) copy. MKL's sgemm blocks the
    rows of a product, and a row's bits depend on its place in the blocking, so one product over
    the slots would tie a slot's output to its position; a one-row product depends on the row alone."""
    return torch.cat([x[k : k + 1].clone() @ w for k in range(x.shape[0])])


def add_low_rank(y: torch.Tensor, own: torch.Tensor, a_hat: torch.Tensor) -> torch.Tensor:
    """y + own_k Â_kᵀ for every slot k (y: K × positions × out, own: K × positions × r, a_hat:
    K × out × r) as a fresh tensor, in elementwise multiplies and adds, one rank term after the
    other: every element gets the same operations wherever it sits (a batched matrix product,
    torch.baddbmm, is again blocked by position)."""
    acc = own[:, :, 0:1] * a_hat[:, None, :, 0]
    for j in range(1, own.shape[2]):
        acc += own[:, :, j : j + 1] * a_hat[:, None, :, j]
    return acc.add_(y)


class LowRankSlots:
    """Per slot, every matrix block's Â (K × rows × r) and B (linear: K × cols × r; convolution:
    K × r × cols, so that it is r filters per slot), and every vector block's θ_v + c_k ε_v."""

    def __init__(self, slots: int, layout: LowRankLayout, convs: dict[int, tuple[int, ...]]):
        self.slots, self.layout, self.convs = slots, layout, convs
        self.theta: np.ndarray | None = None  # θ_t, set by `set_theta` (the search state's own array)
        r = layout.rank
        self.a_hat: dict[int, torch.Tensor] = {}
        self.b: dict[int, torch.Tensor] = {}
        self.vec: dict[int, torch.Tensor] = {}
        for i, block in enumerate(layout.blocks):
            if not block.is_matrix:
                self.vec[i] = torch.zeros(slots, block.rows)
                continue
            self.a_hat[i] = torch.zeros(slots, block.rows, r)
            self.b[i] = torch.zeros(slots, r, block.cols) if i in convs else torch.zeros(slots, block.cols, r)
        self.a_scale = dict.fromkeys(self.a_hat, 1.0)  # a factor folded into Â (the Nature net's 1/255)

    def weight(self, i: int) -> torch.Tensor:
        """θ_t's block i as its rows × cols matrix (a copy: θ_t is read-only, and the policy's
        own buffer may be overwritten by a one-offspring episode meanwhile)."""
        block = self.layout.blocks[i]
        return torch.tensor(self.theta[block.offset : block.offset + block.size]).view(block.rows, block.cols)

    def load(self, slot: int, coef: float, z: np.ndarray | None) -> None:
        """Slot `slot` now plays θ_t + coef·ε(z) (coef = sign·σ; z None or coef 0: θ_t itself)."""
        layout = self.layout  # written through numpy views: the noise table is read-only memory
        for i, block in enumerate(layout.blocks):
            theta_v = self.theta[block.offset : block.offset + block.size]
            if not block.is_matrix:
                v = theta_v if z is None or coef == 0 else np.float32(coef) * layout.factors(z, i) + theta_v
                self.vec[i][slot].numpy()[:] = v
                continue
            if z is None or coef == 0:
                self.a_hat[i][slot].zero_()
                continue
            a, b = layout.factors(z, i)
            scale = np.float32(coef) * layout.inv_sqrt_rank * np.float32(self.a_scale[i])
            np.multiply(a, scale, out=self.a_hat[i][slot].numpy())
            self.b[i][slot].numpy()[:] = b.T if i in self.convs else b


class NatureLockstep(LowRankSlots):
    """The Nature network (es_ray.policies.NaturePolicy) on K slots: its five layers with per-slot
    low-rank corrections and per-slot VBN statistics, computed on the reference batch through
    the slot's own perturbed network when an offspring enters the slot.

    Each layer's weight is stacked with every slot's B_kᵀ (K·r more output channels or columns:
    +25 % of the first convolution's work at K = 8, r = 1, +1.6 % of the 3136 → 512 layer's),
    so one convolution gives both θ_t's outputs and each slot's B_kᵀ x for all slots, and a
    linear layer's one-slot product gives θ_t's outputs with every slot's B_kᵀ x; a slot uses
    the r of its own. That is K² r instead of K r correction outputs, but through the kernel of
    the shared product, far faster here than a grouped convolution per slot."""

    WEIGHTS, SHIFTS, SCALE = (0, 2, 4, 6, 8), (1, 3, 5, 7, 9), 10
    STRIDES = (4, 2, 1)

    def __init__(self, policy, slots: int, layout: LowRankLayout):
        shapes = policy.param_shapes()
        convs = {i: shapes[i][1:] for i in self.WEIGHTS[:3]}  # (channels, kh, kw)
        super().__init__(slots, layout, convs)
        self.policy = policy
        self.a_scale[0] = 1.0 / 255.0  # the first layer takes raw pixel values, as the fused path
        self.eps = [bn.eps for bn in policy.vbn]
        self.outs = [shapes[i][0] for i in self.WEIGHTS]
        self.mean = [torch.zeros(slots, out) for out in self.outs]
        self.inv_std = [torch.zeros(slots, out) for out in self.outs]
        # The stacked weights: θ_t's outputs first, then slot k's B_kᵀ at outputs out + k·r …;
        # convolutions channels last, linear layers stored in × out.
        r = layout.rank
        self.stacked = []
        for n, i in enumerate(self.WEIGHTS):
            if n < 3:
                w = torch.zeros(self.outs[n] + slots * r, *convs[i])
                self.stacked.append(w.contiguous(memory_format=torch.channels_last))
            else:
                self.stacked.append(torch.zeros(shapes[i][1], self.outs[n] + slots * r))
        self.time = {"shared": 0.0, "corrections": 0.0, "vbn": 0.0, "reference": 0.0}

    @torch.inference_mode()
    def set_theta(self, theta: np.ndarray) -> None:
        """A new θ_t: the shared weights, and the first convolution of the reference batch,
        which is θ_t's alone and so common to every slot."""
        self.theta = theta
        if self.policy.reference is None:
            raise RuntimeError("NaturePolicy needs a reference batch (set_reference) before use")
        self.w = []
        for n, i in enumerate(self.WEIGHTS):
            w = self.weight(i)
            if n < 3:
                w = w.view(w.shape[0], *self.convs[i])
            w = w * (1.0 / 255.0) if n == 0 else w
            self.w.append(w)
            if n < 3:
                self.stacked[n][: self.outs[n]].copy_(w)
            else:
                self.stacked[n][:, : self.outs[n]].copy_(w.T)
        self.reference = self.policy.reference.float()
        self.reference_first = F.conv2d(self.reference, self.w[0], stride=4)

    @torch.inference_mode()
    def load(self, slot: int, coef: float, z: np.ndarray | None) -> None:
        t0 = time.perf_counter()
        super().load(slot, coef, z)
        r = self.layout.rank
        for n, i in enumerate(self.WEIGHTS):
            own = slice(self.outs[n] + slot * r, self.outs[n] + (slot + 1) * r)
            b = self.b[i][slot]  # conv: r × cols; linear: cols × r
            if n < 3:
                self.stacked[n][own].copy_(b.view(r, *self.convs[i]))
            else:
                self.stacked[n][:, own].copy_(b)
        x = self.reference
        for n in range(5):  # the reference batch through this slot's network: its VBN statistics
            y = self._reference_linear(n, slot, x)
            dims = [0] + list(range(2, y.dim()))
            shape = (1, -1) + (1,) * (y.dim() - 2)
            mean = y.mean(dim=dims)
            centred = y - mean.view(shape)
            var = (centred * centred).mean(dim=dims)
            self.mean[n][slot].copy_(mean)
            self.inv_std[n][slot].copy_(torch.rsqrt(var + self.eps[n]))
            if n < 4:
                x = F.elu(self._normalise_reference(n, y, slot), inplace=True)
        self.time["reference"] += time.perf_counter() - t0

    def _reference_linear(self, n: int, slot: int, x: torch.Tensor) -> torch.Tensor:
        i, r = self.WEIGHTS[n], self.layout.rank
        a_hat = self.a_hat[i][slot]
        if n < 3:
            y = self.reference_first if n == 0 else F.conv2d(x, self.w[n], stride=self.STRIDES[n])
            c = F.conv2d(x, self.b[i][slot].view(r, *self.convs[i]), stride=self.STRIDES[n])
            return y + torch.matmul(a_hat, c.flatten(2)).view_as(y)
        x = x.flatten(1)
        return F.linear(x, self.w[n]) + (x @ self.b[i][slot]) @ a_hat.T

    def _normalise_reference(self, n: int, y: torch.Tensor, slot: int) -> torch.Tensor:
        shape = (1, -1) + (1,) * (y.dim() - 2)
        y = (y - self.mean[n][slot].view(shape)) * self.inv_std[n][slot].view(shape)
        if n == 4:
            y = y * (1 + self.vec[self.SCALE][slot].view(shape))
        return y + self.vec[self.SHIFTS[n]][slot].view(shape)

    def _normalise(self, n: int, y: torch.Tensor) -> torch.Tensor:
        """VBN of every slot at once, in place, y with the channel last (K × … × C): row k, slot k's."""
        shape = (self.slots,) + (1,) * (y.dim() - 2) + (-1,)
        y.sub_(self.mean[n].view(shape)).mul_(self.inv_std[n].view(shape))
        if n == 4:
            y.mul_(1 + self.vec[self.SCALE].view(shape))
        return y.add_(self.vec[self.SHIFTS[n]].view(shape))

    @torch.inference_mode()
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Outputs (K × actions) for K stacked observations (raw pixels as float), row k slot k's."""
        k, r = self.slots, self.layout.rank
        x = x.contiguous(memory_format=torch.channels_last)
        for n in range(5):
            i, out = self.WEIGHTS[n], self.outs[n]
            t0 = time.perf_counter()
            if n < 3:  # oneDNN's convolution: every image through the same kernel
                y = F.conv2d(x, self.stacked[n], stride=self.STRIDES[n])  # K × (out + K·r) × H × W
                y = y.permute(0, 2, 3, 1)  # channels last: a view of the kernel's NHWC output
                if not y.is_contiguous():
                    y = y.contiguous()
                h, w = y.shape[1], y.shape[2]
                y = y.reshape(k, h * w, -1)
            else:  # a matrix product per slot (see the module's docstring)
                y = one_row_products(x.flatten(1), self.stacked[n]).unsqueeze(1)  # K × 1 × (out + K·r)
            t1 = time.perf_counter()
            own = y[:, :, out:].reshape(k, y.shape[1], k, r).diagonal(dim1=0, dim2=2)  # … × r × K
            own = own.permute(2, 0, 1)  # K × positions × r: each slot's B_kᵀ x_k
            y = add_low_rank(y[:, :, :out], own, self.a_hat[i])  # a fresh tensor
            t2 = time.perf_counter()
            y = self._normalise(n, y)
            if n < 4:
                y = F.elu(y, inplace=True)
            if n < 3:  # back to a logical K × C × H × W, stored channels last
                y = y.view(k, h, w, out).permute(0, 3, 1, 2)
                if n == 2:  # NCHW order, so that the flatten before the linear layer is torch's
                    y = y.contiguous()
            x = y.squeeze(1) if n >= 3 else y
            t3 = time.perf_counter()
            self.time["shared"] += t1 - t0
            self.time["corrections"] += t2 - t1
            self.time["vbn"] += t3 - t2
        return x


class MLPLockstep(LowRankSlots):
    """The MLP (and the linear policy) on K slots: per layer the shared product, each slot's
    low-rank correction and its own bias, then the activation (none after the last layer)."""

    def __init__(self, policy, slots: int, layout: LowRankLayout):
        super().__init__(slots, layout, convs={})
        self.policy = policy
        self.layers = len(policy.param_shapes()) // 2  # each nn.Linear: weight, then bias
        self.activation = ACTIVATIONS[policy.activation] if self.layers > 1 else None
        self.time = {"shared": 0.0, "corrections": 0.0, "vbn": 0.0, "reference": 0.0}
        # per slot and layer, B_k (cols × r) and Â_kᵀ (r × rows) as tensors of their own: a
        # product's bits may depend on its operands' alignment, which views into one K × … tensor vary
        # (zero until an offspring enters: a slot left idle computes with them, its outputs unused)
        self.own: list[dict[int, tuple[torch.Tensor, torch.Tensor]]] = [self._own(k) for k in range(slots)]

    def _own(self, slot: int) -> dict[int, tuple[torch.Tensor, torch.Tensor]]:
        return {i: (self.b[i][slot].clone(), self.a_hat[i][slot].T.contiguous()) for i in self.a_hat}

    def load(self, slot: int, coef: float, z: np.ndarray | None) -> None:
        super().load(slot, coef, z)
        self.own[slot] = self._own(slot)

    def set_theta(self, theta: np.ndarray) -> None:
        self.theta = theta
        self.w_t = [self.weight(2 * n).T.contiguous() for n in range(self.layers)]  # in × out

    @torch.inference_mode()
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Outputs (K × outputs) for K stacked (normalised) observations, row k slot k's: each slot
        through its own products and its own activation call (see the module's docstring)."""
        rows = []
        for slot in range(self.slots):
            h = x[slot : slot + 1].clone()  # a row of its own: the same alignment in every slot
            for n in range(self.layers):
                i = 2 * n
                b, a_hat_t = self.own[slot][i]
                y = h @ self.w_t[n]
                y += (h @ b) @ a_hat_t
                y += self.vec[i + 1][slot]
                h = self.activation(y) if n < self.layers - 1 else y
            rows.append(h)
        return torch.cat(rows)
