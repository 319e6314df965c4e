"""First-order steps used by OpenAI ES, as in the OpenAI ES starter code.

Each `step(grad)` takes the gradient of a loss to *minimise* and returns the change
to add to θ. All state is float32 numpy arrays plus a step count, so it fits in a
checkpoint as `.npz`.
"""

from __future__ import annotations

import numpy as np


class Adam:
    @classmethod
    def build(cls, dim: int, lr: float, momentum: float) -> Adam:  # momentum is SGD's; Adam has β1
        return cls(dim, lr)

    def __init__(self, dim: int, lr: float, beta1: float = 0.9, beta2: float = 0.999, eps: float = 1e-8):
        self.lr, self.beta1, self.beta2, self.eps = lr, beta1, beta2, eps
        self.m = np.zeros(dim, dtype=np.float32)
        self.v = np.zeros(dim, dtype=np.float32)
        self.t = 0

    def step(self, grad: np.ndarray) -> np.ndarray:
        self.t += 1
        # Bias correction folded into the step size, as in Kingma & Ba, Algorithm 1 (end of Sec. 2).
        a = self.lr * np.sqrt(1 - self.beta2**self.t) / (1 - self.beta1**self.t)
        self.m *= self.beta1
        self.m += (1 - self.beta1) * grad
        self.v *= self.beta2
        self.v += (1 - self.beta2) * (grad * grad)
        return (-a * self.m / (np.sqrt(self.v) + self.eps)).astype(np.float32)

    def state_dict(self) -> dict:
        return {"m": self.m.copy(), "v": self.v.copy(), "t": self.t}

    def load_state_dict(self, state: dict) -> None:
        self.m[:] = state["m"]
        self.v[:] = state["v"]
        self.t = int(state["t"])


class SGDMomentum:
    @classmethod
    def build(cls, dim: int, lr: float, momentum: float) -> SGDMomentum:
        return cls(dim, lr, momentum)

    def __init__(self, dim: int, lr: float, momentum: float = 0.9):
        self.lr, self.momentum = lr, momentum
        self.v = np.zeros(dim, dtype=np.float32)

    def step(self, grad: np.ndarray) -> np.ndarray:
        self.v *= self.momentum
        self.v += (1 - self.momentum) * grad
        return (-self.lr * self.v).astype(np.float32)

    def state_dict(self) -> dict:
        return {"v": self.v.copy()}

    def load_state_dict(self, state: dict) -> None:
        self.v[:] = state["v"]
