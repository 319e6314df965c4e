"""A worker's numeric fingerprint: the bits its kernels give for fixed inputs, so that a run can
tell whether every node computes the same numbers. No Ray here.

The same config and seed give a bit-identical θ only if every worker computes an offspring's
episode to the same bits. A node of another instruction set (AVX-512 against AVX2, Intel against
AMD) may not: oneDNN, MKL, OpenBLAS and numpy's SIMD loops each pick their kernels by CPU, and
kernels of different vector widths sum in different orders. So each worker, as it starts,
computes

    numpy:    a float32 matrix product, a matrix-vector product and tanh / exp / expm1 on fixed
              numbers (the BLAS and SIMD paths of a numpy policy, and of an objective);
    policy:   the run's policy's raw outputs for fixed observations at a fixed θ (and a fixed
              policy state, `Policy.probe_state`), through the path an episode uses;
    lockstep: with `workers.lockstep: K`, the K-slot network's outputs for fixed low-rank
              perturbations;

and hashes each part. The driver compares the workers' fingerprints (es_ray.runtime.training,
`workers.require_identical_numerics`). The policy probed is a fresh one, built beside the
worker's own, so that nothing of it (θ, state) reaches an episode.
"""

from __future__ import annotations

import hashlib
import os
import platform
import sys
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

PROBE_SEED = 0x5EED_F1A9  # the fixed inputs: the same numbers on every machine (numpy's PCG64)
PROBE_OBSERVATIONS = 4
# The variables that choose kernels (cluster/README.md, "The same numbers on every node").
NUMERIC_VARIABLES = (
    "ONEDNN_MAX_CPU_ISA",
    "ATEN_CPU_CAPABILITY",
    "MKL_ENABLE_INSTRUCTIONS",
    "MKL_CBWR",
    "OPENBLAS_CORETYPE",
    "NPY_DISABLE_CPU_FEATURES",
    "OMP_NUM_THREADS",
)


@dataclass(frozen=True)
class Numerics:
    """A worker's fingerprint: a digest per part (`parts`: name → 16 hex digits, in a fixed
    order) and, for the line that names a difference, the machine in words."""

    parts: tuple[tuple[str, str], ...]
    machine: str

    @property
    def digest(self) -> str:
        return hashlib.sha256(repr(self.parts).encode()).hexdigest()[:16]

    def differing(self, other: Numerics) -> list[str]:
        """The parts whose bits differ from `other`'s (a part only one of them has counts too)."""
        mine, theirs = dict(self.parts), dict(other.parts)
        return [name for name in dict.fromkeys([*mine, *theirs]) if mine.get(name) != theirs.get(name)]


def _hash(arrays: Sequence[np.ndarray]) -> str:
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str(a.dtype).encode() + str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def numpy_probe(rng: np.random.Generator) -> list[np.ndarray]:
    """numpy's float32 BLAS (a 33 × 257 · 257 × 65 product, a 257-vector times that matrix) and
    its SIMD transcendental loops, on sizes with tails for every vector width."""
    a = rng.standard_normal((33, 257)).astype(np.float32)
    b = rng.standard_normal((257, 65)).astype(np.float32)
    v = rng.standard_normal(1031).astype(np.float32)
    return [a @ b, a[0] @ b, np.tanh(v), np.exp(v), np.expm1(v), b.T @ a[1]]


def policy_probe(policy, observation_space, rng: np.random.Generator) -> list[np.ndarray] | None:
    """The policy's raw outputs for PROBE_OBSERVATIONS fixed observations at a fixed θ; None when
    it declares state that it cannot make up (`probe_state` not implemented)."""
    try:
        state = policy.probe_state(rng)
    except NotImplementedError:
        return None
    theta = policy.init_theta(rng)
    theta = theta + np.float32(0.01) * rng.standard_normal(theta.size).astype(np.float32)  # biases ≠ 0 too
    if state:
        policy.set_state(state)
    policy.set_flat(theta)
    policy.refresh()
    observations = probe_observations(observation_space, rng)
    return [np.asarray(policy.outputs(obs)) for obs in observations]


def probe_observations(observation_space, rng: np.random.Generator) -> list[np.ndarray]:
    """Fixed observations of the space: uniform integers for a bounded integer Box (frames),
    standard normal numbers clipped to the bounds otherwise."""
    shape, dtype = observation_space.shape, observation_space.dtype
    out = []
    for _ in range(PROBE_OBSERVATIONS):
        if np.issubdtype(dtype, np.integer):
            low, high = int(np.min(observation_space.low)), int(np.max(observation_space.high))
            out.append(rng.integers(low, high + 1, size=shape).astype(dtype))
        else:
            x = rng.standard_normal(shape)
            out.append(np.clip(x, observation_space.low, observation_space.high).astype(dtype))
    return out


def lockstep_probe(policy, observation_space, slots: int, rank: int, rng: np.random.Generator) -> list[np.ndarray]:
    """The `slots`-slot lockstep network at the probed policy's θ, every slot with its own
    fixed low-rank perturbation (one slot plays θ itself), on fixed observations."""
    import torch

    from es_ray.optimizers.lowrank import LowRankLayout

    layout = LowRankLayout(policy.param_shapes(), rank)
    net = policy.lockstep(slots, layout)
    net.set_theta(policy.get_flat())
    for k in range(slots):
        z = rng.standard_normal(layout.noise_dim).astype(np.float32)
        net.load(k, 0.0 if k == slots - 1 else 0.05 * (-1) ** k, z)
    observations = [policy.lockstep_input(o) for o in probe_observations(observation_space, rng)]
    rows = [observations[k % len(observations)] for k in range(slots)]
    x = torch.from_numpy(np.stack(rows).astype(np.float32))
    if x.dim() == 4:
        x = x.contiguous(memory_format=torch.channels_last)
    return [net.forward(x).numpy().copy()]


def machine() -> str:
    """The CPU, the widest SIMD that numpy found, torch's kernels (if torch is loaded) and the
    variables of NUMERIC_VARIABLES that are set, in a few words."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    words = [cpu]
    try:
        from numpy._core._multiarray_umath import __cpu_features__ as features
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_features__ as features
    simd = next(
        (
            f
            for f in ("AVX512_SPR", "AVX512_ICL", "X86_V4", "AVX512_SKX", "X86_V3", "AVX2", "X86_V2", "SSE42")
            if features.get(f)
        ),
        "",
    )
    if simd:
        words.append(f"numpy {simd}")
    torch = sys.modules.get("torch")
    if torch is not None:
        words.append(f"torch {torch.backends.cpu.get_cpu_capability()}")
    words += [f"{name}={os.environ[name]}" for name in NUMERIC_VARIABLES if name in os.environ]
    return ", ".join(words)


def fingerprint(policy=None, observation_space=None, lockstep: tuple[int, int] | None = None) -> Numerics:
    """This process's numeric fingerprint: numpy's part always, the policy's given a fresh
    `policy` and its `observation_space`, lockstep's given (slots, rank)."""
    rng = np.random.default_rng(PROBE_SEED)
    parts = [("numpy", _hash(numpy_probe(rng)))]
    if policy is not None:
        outputs = policy_probe(policy, observation_space, rng)
        if outputs is not None:
            parts.append(("policy", _hash(outputs)))
            if lockstep is not None:
                parts.append(("lockstep", _hash(lockstep_probe(policy, observation_space, *lockstep, rng))))
    return Numerics(tuple(parts), machine())


def mismatch_line(workers: Sequence[tuple[str, str, Numerics | None]]) -> str | None:
    """One line naming the nodes whose workers disagree and what differs, or None when all agree.
    `workers`: (node id, worker name, its Numerics or None: not fingerprinted) of each."""
    groups: dict[str, list[tuple[str, str]]] = {}
    numerics: dict[str, Numerics] = {}
    for node, name, n in workers:
        if n is not None:
            groups.setdefault(n.digest, []).append((node, name))
            numerics[n.digest] = n
    if len(groups) < 2:
        return None
    digests = sorted(groups, key=lambda d: -len(groups[d]))  # the largest group first
    first = numerics[digests[0]]
    sides = []
    for d in digests:
        nodes = sorted({node[:12] for node, _ in groups[d]})
        names = ", ".join(name for _, name in groups[d])
        sides.append(f"node {', '.join(nodes)} ({names}; {numerics[d].machine})")
    differ = sorted({part for d in digests[1:] for part in numerics[d].differing(first)})
    return f"workers compute different numbers: {' against '.join(sides)} differ in {', '.join(differ)}"
