"""Putting a θ-sized object where the last one was: wait, a bounded time, for this node's object
store to free the object this process has just let go of, so that the new one takes its place
in the store's file instead of growing it by a θ for the rest of the run.

    store = StoreGauge()                       # once, by the process that puts θ
    gone = store.release(search_ref, nbytes)   # before the last reference goes
    search_ref = None                          # ... the step, which takes a while
    gone.wait()                                # then, before ray.put(θ_{t+1})

Ray frees an object some time after its last reference goes: the owner hears from its
borrowers, then the node frees it in batches (measured here: 0.7 s after the owner's last
reference, 7 ms after a borrower's). A θ_{t+1} put in that time finds θ_t still there, and the
store's file keeps the room of both. The gauge reads the bytes this node's store holds from its
raylet (one local RPC, about 6 ms); the object counts as freed once they have dropped by half
its size below what they were when it was let go of.

The wait is bounded (`bound_s`) and only for objects large enough to matter (`min_bytes`): a
borrower that keeps θ_t longer (a worker still mapping it) costs a θ of store, never a hang; a
store that cannot be read (another Ray's internals) is not waited for.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import ray

MIN_BYTES = 8 << 20  # below this a θ's second copy costs less than the wait would
BOUND_S = 2.0  # Ray frees within about a second when nothing else holds the object


class StoreGauge:
    """The bytes held by this process's node's object store, read from its raylet."""

    def __init__(self):
        self._stub = None
        self._readable = True

    def used(self) -> int | None:
        """The store's bytes in use now; None where they cannot be read."""
        if not self._readable:
            return None
        try:
            from ray.core.generated import node_manager_pb2

            if self._stub is None:
                self._stub = self._connect()
            request = node_manager_pb2.GetNodeStatsRequest(include_memory_info=False)
            return int(self._stub.GetNodeStats(request, timeout=5.0).store_stats.object_store_bytes_used)
        except Exception:  # noqa: BLE001  (Ray's internals moved, or the raylet is gone: do not wait)
            self._readable = False
            return None

    @staticmethod
    def _connect():
        from ray._private.grpc_utils import init_grpc_channel
        from ray.core.generated import node_manager_pb2_grpc

        here = ray.get_runtime_context().get_node_id()
        node = next(n for n in ray.nodes() if n["NodeID"] == here)
        channel = init_grpc_channel(f"{node['NodeManagerAddress']}:{node['NodeManagerPort']}")
        return node_manager_pb2_grpc.NodeManagerServiceStub(channel)

    def release(self, ref, nbytes: int, min_bytes: int = MIN_BYTES) -> Released:
        """Watch `ref` (an ObjectRef, or None: nothing to wait for), of about `nbytes` bytes,
        whose last reference in this process is about to go."""
        if not isinstance(ref, ray.ObjectRef) or nbytes < min_bytes:
            return inert()
        used = self.used()
        return Released(None if used is None else self, nbytes, used)


@dataclass(frozen=True)
class Released:
    """An object let go of, watched until the store's bytes drop by half its size below
    `used_then`. Inert (every wait returns at once) without a gauge."""

    gauge: StoreGauge | None
    nbytes: int
    used_then: int | None

    def held(self) -> bool:
        """Whether the store still seems to hold the object."""
        if self.gauge is None or self.used_then is None:
            return False
        used = self.gauge.used()
        return used is not None and used > self.used_then - self.nbytes // 2

    def wait(self, bound_s: float = BOUND_S, poll_s: float = 0.01) -> bool:
        """Wait until the store has freed the object, at most `bound_s` s: True once it is
        freed (or was not watched), False when it is still held at the bound."""
        deadline = time.monotonic() + bound_s
        while self.held():
            if time.monotonic() >= deadline:
                return False
            time.sleep(poll_s)
        return True


def inert() -> Released:
    """Nothing to wait for."""
    return Released(None, 0, None)
