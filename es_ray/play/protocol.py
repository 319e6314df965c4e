"""Messages between the driver and its workers: small, frozen, typed.

Only noise indices, signs, seeds and scores travel; θ goes once per generation as an
ObjectRef held in `Task.search` (never a parameter vector per offspring, never one back), the
policy state once per change as an ObjectRef held in `Task.policy_state`. With `workers.theta:
node` θ does not travel at all: the driver's batches name `NodeTheta`, and each node's
dispatcher puts its own θ_t, moved by the driver's step plan (es_ray.optimizers.plan). A
training episode returns its policy statistic (O(observation size), never O(d)) with its score.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from es_ray.errors import RunError
from es_ray.optimizers.noise import Perturbation


@dataclass(frozen=True)
class Offspring:
    id: int  # position in the generation, 0 .. λ−1 (evaluation episodes: 0 .. episodes−1)
    perturbation: Perturbation
    env_seed: int


def lockstep_group(offspring_id: int, k: int) -> int:
    """The lockstep batch an offspring plays in: ids K·g … K·g + K − 1 are batch g. The dealer
    never splits one (es_ray.runtime.dealing.group_of), a language model plays one as one
    batched `generate` (es_ray.play.language)."""
    return offspring_id // k


@dataclass(frozen=True)
class Task:
    generation: int
    search: Any  # ray.ObjectRef to the generation's search state (θ_t and its scale), put once
    offspring: tuple[Offspring, ...]
    policy_state: Any = None  # ray.ObjectRef to the policy state (es_ray.policies.state), or None: none
    training: bool = True  # training episodes record the policy's statistic; evaluation ones never
    behaviour: str | None = None  # es_ray.registry.BEHAVIOURS name: each episode returns its behaviour


@dataclass(frozen=True)
class NodeTheta:
    """In a `NodeBatch`'s `search`: the search state of `generation` that the node's dispatcher
    holds itself (`workers.theta: node`), put on its own node, in place of the driver's."""

    generation: int


@dataclass(frozen=True)
class NodeHeld:
    """A node dispatcher's answer to `hold` and `advance`: the generation its θ is at, θ's
    checksum (es_ray.optimizers.replica.theta_checksum) and, inside a list so that Ray hands it
    over unresolved, the ref of the search state it put for its workers."""

    generation: int
    checksum: int
    search: list
    apply_s: float = 0.0  # what applying the plan took there (0 for `hold`)


@dataclass(frozen=True)
class Score:
    id: int
    ret: float  # undiscounted episode return
    steps: int  # agent steps
    frames: int  # emulator frames on Atari (envs.episode_frames), else agent steps
    statistic: dict | None = None  # what the episode recorded for the policy state (training only)
    behaviour: Any = None  # a short float32 vector, when the task names a behaviour (novelty search)
    error: str | None = None  # an objective's candidate that failed: what went wrong (ret is NaN)


@dataclass(frozen=True)
class TaskResult:
    generation: int
    worker: int
    scores: tuple[Score, ...]
    play_s: float = 0.0  # the worker's time on the task (es_ray.runtime.dealing.Pace)


@dataclass(frozen=True)
class NodeBatch:
    """Offspring for a node dispatcher (es_ray.runtime.node_dispatch), with what its tasks
    carry (as `Task`), the size of the chunks to cut them into (`chunk_size`), whether the
    driver has more to hand out this generation (`more`), and the dispatcher's changes of
    members: `joined` = (pool index, Worker handle) pairs, `left` = pool indices."""

    generation: int
    search: Any
    offspring: tuple[Offspring, ...]
    policy_state: Any = None
    training: bool = True
    behaviour: str | None = None
    chunk_size: int | None = None
    more: bool = False
    joined: tuple[tuple[int, Any], ...] = ()
    left: tuple[int, ...] = ()
    in_flight: int = 1  # chunks each worker holds at once (es_ray.runtime.dealing.Pace)
    group_size: int = 1  # offspring ids in groups of this many are dealt whole (dealing.group_of)


@dataclass(frozen=True)
class NodeReport:
    """A node dispatcher's answer: the scores finished since its last one, offspring it hands
    back (no worker left on the node to play them), its members lost meanwhile (pool index,
    what happened) and the tasks it sent to workers meanwhile."""

    scores: tuple[Score, ...]
    returned: tuple[Offspring, ...] = ()
    lost: tuple[tuple[int, str], ...] = ()
    requests: int = 0
    play_s: float = 0.0  # the workers' time on the tasks of these scores
    round_trip_s: float | None = None  # the mean wait of a chunk sent to an idle worker, besides its play
    dead: tuple = ()  # a relay's: the keys of its node dispatchers that died (their workers are in `lost`)


@dataclass(frozen=True)
class RelayChild:
    """One of a relay's node dispatchers: its key (node id, group), its workers (pool indices),
    its handle, and the workers that joined it (pool index, Worker handle) or left it since the
    driver last told this relay."""

    key: tuple
    members: tuple[int, ...]
    handle: Any
    joined: tuple[tuple[int, Any], ...] = ()
    left: tuple[int, ...] = ()


@dataclass(frozen=True)
class RelayBatch:
    """Offspring for a relay (es_ray.runtime.node_dispatch.Relay): `batch` as a node
    dispatcher would get it (its offspring, chunk size, `more`, what its tasks carry), the
    relay's node dispatchers (`children`) and which dealing it belongs to (`deal`: one number
    each call of the pool's `dispatch`)."""

    batch: NodeBatch
    children: tuple[RelayChild, ...]
    deal: int


@dataclass(frozen=True, eq=False)
class PolicyFacts:
    """What the driver needs of a run's policy, made once per run: θ₀, the parameter shapes (the
    low-rank noise reads them), the statistic the policy declares (es_ray.policies.state) and,
    for a new run, the policy state it starts from (None on a resume: the checkpoint holds it).
    Training worker 0 makes them (es_ray.play.players.policy_facts), so that the driver needs
    no torch; θ₀ crosses the wire this once."""

    theta0: np.ndarray | None  # None once the driver's strategy holds it
    param_shapes: tuple[tuple[int, ...], ...]
    statistic: Any = None  # an es_ray.policies.state.EpisodeStatistic, or None
    fresh_state: dict | None = None

    @property
    def num_params(self) -> int:
        return int(self.theta0.size)


@dataclass(frozen=True)
class WorkerInfo:
    worker: int
    node_id: str
    pid: int
    numerics: Any = None  # its es_ray.play.numerics.Numerics, made once as it starts

    def record(self) -> dict:
        """What run.json says of the worker."""
        numerics = self.numerics
        if numerics is not None:
            numerics = {"digest": numerics.digest, "parts": dict(numerics.parts), "machine": numerics.machine}
        return {"worker": self.worker, "node_id": self.node_id, "pid": self.pid, "numerics": numerics}


class EpisodeError(RunError):
    """An environment kept raising after its retries; carries the env id and the cause. Raised
    in a worker, it reaches the driver inside Ray's RayTaskError (es_ray.runtime.pool)."""
