"""Finding the θ to evaluate: a run directory (its final θ, else its newest valid
checkpoint) or one checkpoint directory; with the config and the policy state it needs."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from es_ray.config import Config, ConfigError, load_config
from es_ray.policies.state import load_run_state
from es_ray.runs import checkpoint as ckpt


@dataclass
class PolicySource:
    label: str  # the path that the θ came from
    config: Config
    theta: np.ndarray
    policy_state: dict  # es_ray.policies.state: what the policy needs besides θ (may be empty)


def load_source(path: str | Path, warn=print) -> PolicySource:
    p = Path(path)
    allowed = "a run directory (with theta.npy or checkpoints/) or a checkpoints/gen_<N> directory"
    if (p / ckpt.MANIFEST).is_file():
        try:
            c = ckpt.load(p)
        except ckpt.CheckpointError as exc:
            raise ConfigError("checkpoint", str(exc), allowed) from None
        return PolicySource(str(p), c.config, c.theta, c.policy_state)
    if not (p / "config.yaml").is_file():
        raise ConfigError("path", f"{str(p)!r} is neither a run directory nor a checkpoint", allowed)
    if (p / "theta.npy").is_file():
        theta = np.load(p / "theta.npy", allow_pickle=False)
        config = load_config(p / "config.yaml", saved=True)
        return PolicySource(str(p / "theta.npy"), config, theta, load_run_state(p))
    c = ckpt.latest_valid(p, warn=warn)
    if c is None:
        raise ConfigError("path", f"{str(p)!r} has no theta.npy and no valid checkpoint", allowed)
    return PolicySource(str(p / "checkpoints" / f"gen_{c.generation:06d}"), c.config, c.theta, c.policy_state)
