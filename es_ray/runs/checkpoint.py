"""Checkpoints: `<run>/checkpoints/gen_<N>/`, written atomically, verified on load.

A checkpoint holds everything needed to continue bit-identically: θ, the optimizer state,
the state of the run's noise-index RNG, the counters, the policy state (es_ray.policies.state:
the VBN reference batch, running observation statistics) and the resolved config. Only
.npy/.npz/.json/.yaml are written; loading uses allow_pickle=False and checks every file
against the SHA-256 and shape recorded in `manifest.json`.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from es_ray.config import Config, config_from_dict, dump_yaml
from es_ray.policies import state as policy_state

MANIFEST = "manifest.json"


class CheckpointError(RuntimeError):
    pass


@dataclass
class Checkpoint:
    generation: int  # generations completed; the next one to run
    frames: int
    episodes: int
    time_s: float
    theta: np.ndarray
    optimizer: dict
    rng_state: dict
    config: Config
    policy_state: dict = field(default_factory=dict)  # name -> array
    mark: str | None = None  # e.g. "1h/1B frames", the paper's early-comparison point


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def save(run_dir: str | Path, ckpt: Checkpoint) -> Path:
    """Write into a temporary directory, fsync, then rename: a crash leaves no half checkpoint."""
    root = Path(run_dir) / "checkpoints"
    root.mkdir(parents=True, exist_ok=True)
    final = root / f"gen_{ckpt.generation:06d}"
    tmp = root / f".tmp-gen_{ckpt.generation:06d}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        return _write(tmp, final, ckpt)
    except BaseException:  # a full disk, an I/O error: the half-written one goes, the older ones stay
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _write(tmp: Path, final: Path, ckpt: Checkpoint) -> Path:
    np.save(tmp / "theta.npy", ckpt.theta)
    arrays = {k: np.asarray(v) for k, v in ckpt.optimizer.items()}
    np.savez(tmp / "optimizer.npz", **arrays)
    if ckpt.policy_state:
        policy_state.save(tmp / policy_state.STATE_FILE, ckpt.policy_state)
    (tmp / "config.yaml").write_text(dump_yaml(ckpt.config))
    (tmp / "state.json").write_text(
        json.dumps(
            {
                "generation": ckpt.generation,
                "frames": ckpt.frames,
                "episodes": ckpt.episodes,
                "time_s": ckpt.time_s,
                "rng_state": ckpt.rng_state,
                "mark": ckpt.mark,
            },
            indent=2,
        )
    )
    files = {p.name: {"sha256": _sha256(p), "bytes": p.stat().st_size} for p in sorted(tmp.iterdir())}
    manifest = {
        "files": files,
        "theta_shape": list(ckpt.theta.shape),
        "policy_state": policy_state.describe(ckpt.policy_state),
    }
    (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2))
    for p in tmp.iterdir():
        with open(p, "rb") as f:
            os.fsync(f.fileno())
    if final.exists():  # a rerun of the same generation after resume: replace it whole
        shutil.rmtree(final)
    os.rename(tmp, final)
    return final


def load(path: str | Path) -> Checkpoint:
    path = Path(path)
    try:
        manifest = json.loads((path / MANIFEST).read_text())
        for name, recorded in manifest["files"].items():
            if _sha256(path / name) != recorded["sha256"]:
                raise CheckpointError(f"{path / name}: checksum mismatch (file corrupt or changed)")
        meta = json.loads((path / "state.json").read_text())
        theta = np.load(path / "theta.npy", allow_pickle=False)
        if list(theta.shape) != manifest["theta_shape"] or theta.dtype != np.float32:
            raise CheckpointError(f"{path / 'theta.npy'}: shape {theta.shape}, expected {manifest['theta_shape']}")
        with np.load(path / "optimizer.npz", allow_pickle=False) as z:
            optimizer = {k: (z[k] if z[k].ndim else z[k].item()) for k in z.files}
        state: dict = {}
        if manifest.get("policy_state"):
            state = policy_state.load(path / policy_state.STATE_FILE, expected=manifest["policy_state"])
        elif manifest.get("reference_shape") is not None:  # written before the policy-state channel
            reference = np.load(path / policy_state.LEGACY_REFERENCE_FILE, allow_pickle=False)
            if list(reference.shape) != manifest["reference_shape"]:
                raise CheckpointError(f"{path / 'reference_batch.npy'}: wrong shape {reference.shape}")
            state = {"reference_batch": reference}
        config = config_from_dict(yaml.safe_load((path / "config.yaml").read_text()), saved=True)
    except CheckpointError:
        raise
    except (OSError, ValueError, KeyError, TypeError, yaml.YAMLError) as exc:
        raise CheckpointError(f"{path}: unreadable checkpoint ({type(exc).__name__}: {exc})") from None
    return Checkpoint(
        meta["generation"],
        meta["frames"],
        meta["episodes"],
        meta["time_s"],
        theta,
        optimizer,
        meta["rng_state"],
        config,
        state,
        meta.get("mark"),
    )


def list_checkpoints(run_dir: str | Path) -> list[Path]:
    """Completed checkpoints, oldest first (temporary directories are ignored)."""
    root = Path(run_dir) / "checkpoints"
    return sorted(p for p in root.glob("gen_*") if p.is_dir()) if root.is_dir() else []


def latest_valid(run_dir: str | Path, warn=print) -> Checkpoint | None:
    """The newest checkpoint that loads and verifies; each one skipped is reported."""
    for path in reversed(list_checkpoints(run_dir)):
        try:
            return load(path)
        except CheckpointError as exc:
            warn(f"warning: skipping corrupt checkpoint: {exc}")
    return None


def is_marked(path: Path) -> bool:
    """Whether the checkpoint is the paper's 1-hour / 1-billion-frame one."""
    try:
        return bool(json.loads((path / "state.json").read_text()).get("mark"))
    except (OSError, ValueError):
        return False


def prune(run_dir: str | Path, keep: int | None) -> None:
    """Keep the newest `keep` checkpoints and every marked one (the paper's 1-hour point)."""
    if keep is None:
        return
    for path in list_checkpoints(run_dir)[:-keep]:
        if not is_marked(path):
            shutil.rmtree(path, ignore_errors=True)
