"""Policy state besides θ: the one channel for what a policy needs to act but ES does not search.

A policy declares its state (as the OpenAI starter's policies declare `needs_ob_stat`), in two
kinds that share one channel:

- fixed when a run starts: `Policy.initial_state(env, rng)`, made once by the driver from
  the environment (the Nature network's virtual-batch-norm reference batch);
- accumulated from episodes: `Policy.statistic`, an `EpisodeStatistic`. Each training
  episode records one statistic, which travels back with the episode's `Score`; the driver
  merges a generation's statistics **in offspring order** (so the result never depends on
  which worker played which episode) and folds the total into the state, which every episode of
  the next generation uses (a running observation mean and variance).

A state is a `dict[str, np.ndarray]`. The driver puts it in the object store once per change
(workers install it when a task names a state they have not installed yet), checkpoints it,
and saves it beside `theta.npy`; `es_ray.evaluate` hands it to its workers with θ. On disk it
is one `policy_state.npz`, loaded with allow_pickle=False.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Protocol

import numpy as np

PolicyState = dict[str, np.ndarray]
STATE_FILE = "policy_state.npz"
LEGACY_REFERENCE_FILE = "reference_batch.npy"  # what runs before the state channel saved


class Recorder(Protocol):
    """What one training episode records, one observation at a time."""

    def observe(self, obs: np.ndarray) -> None: ...

    def result(self) -> dict[str, np.ndarray] | None:
        """What the episode adds to the state; None when it adds nothing."""
        ...


class EpisodeStatistic(Protocol):
    """A statistic accumulated from training episodes into the policy's state."""

    def recorder(self, seed: int) -> Recorder:
        """A fresh recorder for the episode that starts from `seed` (any sampling it does is
        drawn from the seed, so an episode records the same thing on every worker)."""
        ...

    def merge(self, statistics: Sequence[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
        """One statistic for all of them, combined in the order given."""
        ...

    def fold(self, state: PolicyState, total: dict[str, np.ndarray]) -> PolicyState:
        """The state the next generation uses: `state` with a generation's `total` added."""
        ...


def advance(statistic: EpisodeStatistic | None, state: PolicyState, scores: Sequence) -> PolicyState:
    """The state after a generation whose training episodes returned `scores`, which are in
    offspring order. Unchanged (the same object) when the policy accumulates nothing."""
    if statistic is None:
        return state
    recorded = [s.statistic for s in scores if s.statistic is not None]
    if not recorded:
        return state
    return statistic.fold(state, statistic.merge(recorded))


def same_state(a: Mapping[str, np.ndarray], b: Mapping[str, np.ndarray]) -> bool:
    """Equal names, dtypes and bytes (what bit-identical means for a state)."""
    return a.keys() == b.keys() and all(
        np.asarray(a[k]).dtype == np.asarray(b[k]).dtype and np.array_equal(a[k], b[k]) for k in a
    )


def describe(state: Mapping[str, np.ndarray]) -> dict:
    """Each entry's shape and dtype, as a checkpoint's manifest records them."""
    return {k: {"shape": list(np.shape(v)), "dtype": str(np.asarray(v).dtype)} for k, v in sorted(state.items())}


def save(path: str | Path, state: Mapping[str, np.ndarray]) -> None:
    """Write `state` to `path` (an .npz) through a temporary name: a reader never sees half a file."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp.npz")
    np.savez(tmp, **{k: np.asarray(v) for k, v in state.items()})
    tmp.replace(path)


def load(path: str | Path, expected: Mapping | None = None) -> PolicyState:
    """Read a state written by `save`; with `expected` (from `describe`) check names, shapes
    and dtypes, raising ValueError on a mismatch."""
    with np.load(path, allow_pickle=False) as z:
        state = {k: z[k] for k in z.files}
    if expected is not None and describe(state) != dict(expected):
        raise ValueError(f"{path}: entries {describe(state)}, expected {dict(expected)}")
    return state


def load_run_state(run_dir: str | Path) -> PolicyState:
    """The state saved in a run directory (or by an es_ray from before this channel: its VBN
    reference batch alone); empty when the policy has none."""
    run_dir = Path(run_dir)
    if (run_dir / STATE_FILE).is_file():
        return load(run_dir / STATE_FILE)
    if (run_dir / LEGACY_REFERENCE_FILE).is_file():
        return {"reference_batch": np.load(run_dir / LEGACY_REFERENCE_FILE, allow_pickle=False)}
    return {}
