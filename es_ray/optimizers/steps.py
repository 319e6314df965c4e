"""First-order step rules: Adam and SGD with momentum (the OpenAI ES starter's), and ClipUp
(Toklu et al. 2020, PGPE's in EvoTorch).

Each `step(grad)` takes the gradient of a loss to *minimise* and returns the change to add to θ.
An elementwise rule (Adam, SGD; it declares `elementwise = True`) also has `begin()` and
`step_slice(grad, part)`, so that a
strategy can step θ one slice at a time with a slice's temporaries, the same bits. All state is
float32 numpy arrays plus a step count, so it fits in a checkpoint as `.npz`. `build(dim, lr,
momentum, max_speed)` makes one from a strategy's parameters; a rule ignores those it has no use
for.
"""

from __future__ import annotations

import numpy as np


def check_step_rule(obj) -> None:
    """What a step-rule plug-in must be (es_ray.registry's validator): a class with `build` and
    `step`, declaring `elementwise` (True: it also has `begin` and `step_slice`)."""
    if not (isinstance(obj, type) and hasattr(obj, "build") and hasattr(obj, "step")):
        raise TypeError(f"{obj!r} is not a step-rule class with build() and step()")
    if not (hasattr(obj, "elementwise") and isinstance(obj.elementwise, bool)):
        raise TypeError(f"{obj.__name__} does not declare elementwise = True or False")
    if obj.elementwise and not (hasattr(obj, "begin") and hasattr(obj, "step_slice")):
        raise TypeError(f"{obj.__name__} declares elementwise, so it needs begin() and step_slice()")


class Adam:
    elementwise = True  # step_slice: θ one slice at a time

    @classmethod
    def build(cls, dim: int, lr: float, momentum: float, max_speed: float | None = None) -> Adam:
        return cls(dim, lr)  # momentum is SGD's and ClipUp's (Adam has β1), max_speed ClipUp's

    def __init__(self, dim: int, lr: float, beta1: float = 0.9, beta2: float = 0.999, eps: float = 1e-8):
        self.lr, self.beta1, self.beta2, self.eps = lr, beta1, beta2, eps
        self.m = np.zeros(dim, dtype=np.float32)
        self.v = np.zeros(dim, dtype=np.float32)
        self.t = 0

    def step(self, grad: np.ndarray) -> np.ndarray:
        self.begin()
        return self.step_slice(grad, slice(None))

    def begin(self) -> None:
        """A new step; then `step_slice` for each slice of θ (an elementwise rule)."""
        self.t += 1
        # Bias correction folded into the step size, as in Kingma & Ba, Algorithm 1 (end of Sec. 2).
        self._a = self.lr * np.sqrt(1 - self.beta2**self.t) / (1 - self.beta1**self.t)

    def step_slice(self, grad: np.ndarray, part: slice) -> np.ndarray:
        """The step of the entries `part` of θ, given their gradient: per entry the same arithmetic
        as a whole-array step."""
        m, v = self.m[part], self.v[part]
        m *= self.beta1
        m += (1 - self.beta1) * grad
        v *= self.beta2
        v += (1 - self.beta2) * (grad * grad)
        return (-self._a * m / (np.sqrt(v) + self.eps)).astype(np.float32)

    def state_dict(self) -> dict:
        return {"m": self.m, "v": self.v, "t": self.t}

    def load_state_dict(self, state: dict) -> None:
        self.m[:] = state["m"]
        self.v[:] = state["v"]
        self.t = int(state["t"])


class SGDMomentum:
    elementwise = True  # step_slice: θ one slice at a time

    @classmethod
    def build(cls, dim: int, lr: float, momentum: float, max_speed: float | None = None) -> SGDMomentum:
        return cls(dim, lr, momentum)

    def __init__(self, dim: int, lr: float, momentum: float = 0.9):
        self.lr, self.momentum = lr, momentum
        # momentum 0 is the plain step −lr·grad: no velocity to hold (a θ-sized array at a large θ)
        self.v = np.zeros(dim, dtype=np.float32) if momentum else None

    def step(self, grad: np.ndarray) -> np.ndarray:
        return self.step_slice(grad, slice(None))

    def begin(self) -> None:
        """A new step; then `step_slice` for each slice of θ (an elementwise rule)."""

    def step_slice(self, grad: np.ndarray, part: slice) -> np.ndarray:
        if self.v is None:
            return (-self.lr * grad).astype(np.float32)
        v = self.v[part]
        v *= self.momentum
        v += (1 - self.momentum) * grad
        return (-self.lr * v).astype(np.float32)

    def state_dict(self) -> dict:
        return {} if self.v is None else {"v": self.v}

    def load_state_dict(self, state: dict) -> None:
        if self.v is not None:  # momentum 0 has none (an older checkpoint's is its last gradient)
            self.v[:] = state["v"]


class ClipUp:
    elementwise = False  # needs the whole gradient (its norms)

    """Toklu, Liskowski & Srivastava 2020, "ClipUp: a simple and powerful optimizer for
    distribution-based policy evolution", Algorithm 1:

        v ← m·v + α · g/‖g‖;   if ‖v‖ > v_max: v ← v_max · v/‖v‖;   θ ← θ + v

    (g is the ascent direction: the negated gradient `step` is given). The paper sets
    α = v_max / 2; `build` does so when no max_speed is given."""

    @classmethod
    def build(cls, dim: int, lr: float, momentum: float, max_speed: float | None = None) -> ClipUp:
        return cls(dim, lr, 2 * lr if max_speed is None else max_speed, momentum)

    def __init__(self, dim: int, lr: float, max_speed: float, momentum: float = 0.9):
        self.lr, self.max_speed, self.momentum = lr, max_speed, momentum
        self.v = np.zeros(dim, dtype=np.float32)

    def step(self, grad: np.ndarray) -> np.ndarray:
        ascent = -np.asarray(grad, dtype=np.float64)
        norm = np.linalg.norm(ascent)
        v = self.momentum * self.v.astype(np.float64)
        if norm > 0:
            v += self.lr * ascent / norm
        speed = np.linalg.norm(v)
        if speed > self.max_speed:
            v *= self.max_speed / speed
        self.v[:] = v
        return self.v.copy()

    def state_dict(self) -> dict:
        return {"v": self.v}

    def load_state_dict(self, state: dict) -> None:
        self.v[:] = state["v"]
