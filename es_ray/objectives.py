"""Black-box objectives: a function es_ray maximises instead of an environment's return.

An objective is any callable `fitness(params, seed, **kwargs) -> float`: `params` the candidate
as a float32 array (read-only: the worker's one buffer, written in place for each candidate),
`seed` an integer that is the same for the same candidate on any worker (use it for whatever the
function draws at random), the result a number to maximise. The config names it
(`objective.function`); these two are built in, others come as plug-ins (es_ray.registry).
"""

from __future__ import annotations

import inspect

import numpy as np


def sphere(params: np.ndarray, seed: int) -> float:
    """−Σ x²: one optimum, at 0."""
    x = params.astype(np.float64)
    return -float(x @ x)


def rastrigin(params: np.ndarray, seed: int, a: float = 10.0) -> float:
    """−(a·n + Σ (x² − a·cos 2πx)) (Rastrigin 1974): a grid of local optima, the global one at 0."""
    x = params.astype(np.float64)
    return -float(a * x.size + np.sum(x * x - a * np.cos(2 * np.pi * x)))


def check_objective(obj) -> None:
    """What an objective plug-in must be (es_ray.registry's validator): a callable taking
    (params, seed) positionally."""
    if not callable(obj) or isinstance(obj, type):
        raise TypeError(f"{obj!r} is not a function fitness(params, seed) -> float")
    try:
        inspect.signature(obj).bind(np.zeros(1, np.float32), 0)
    except TypeError:
        raise TypeError(f"{getattr(obj, '__name__', obj)!r} cannot be called as fitness(params, seed)") from None
    except ValueError:  # a builtin without a signature: it is tried on the first candidate
        pass
