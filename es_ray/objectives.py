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

BLOCK = 1 << 16  # entries summed in float64 at a time: a large candidate is never copied whole


def _blocks(params: np.ndarray):
    """`params` in float64, BLOCK entries at a time (one block, the whole of it, up to BLOCK)."""
    for start in range(0, params.size, BLOCK):
        yield params[start : start + BLOCK].astype(np.float64)


def sphere(params: np.ndarray, seed: int) -> float:
    """−Σ x²: one optimum, at 0."""
    return -float(sum(x @ x for x in _blocks(params)))


def rastrigin(params: np.ndarray, seed: int, a: float = 10.0) -> float:
    """−(a·n + Σ (x² − a·cos 2πx)) (Rastrigin 1974): a grid of local optima, the global one at 0."""
    return -float(a * params.size + sum(np.sum(x * x - a * np.cos(2 * np.pi * x)) for x in _blocks(params)))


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
