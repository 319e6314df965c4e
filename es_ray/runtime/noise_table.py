"""The shared noise table of a run, placed in Ray's object store once: every worker on a node
maps the same copy (zero-copy numpy views), and offspring are only ever named by an index into
it.

Making the default 1 GB table takes about 3 s of one core, so it is made in a background thread
(numpy's generator releases the GIL while it fills a block) from the moment the run is
configured: under `python -m es_ray.run` it overlaps Ray's own start, and inside a Tune trial's
driver the workers' start. `put` waits for it, places it and lets go of the local array.
"""

from __future__ import annotations

import threading

import numpy as np
import ray

from es_ray.config import Config, noise_seed
from es_ray.optimizers.noise import make_table

__all__ = ["NoiseTableMaker", "noise_seed"]


class NoiseTableMaker:
    """`noise.size` float32 entries from `noise_seed`, made in a thread started here."""

    def __init__(self, config: Config):
        self.size, self.seed = config.noise.size, noise_seed(config)
        self._table: np.ndarray | None = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._make, name="es_ray noise table", daemon=True)
        self._thread.start()

    def _make(self) -> None:
        try:
            self._table = make_table(self.size, self.seed)
        except BaseException as exc:  # MemoryError above all: raised again by put, in the caller's thread
            self._error = exc

    def put(self) -> ray.ObjectRef:
        """Wait for the table, put it in the object store and drop the local copy: the ref is
        all that is handed on, so no process holds a second one."""
        self._thread.join()
        if self._error is not None:
            raise self._error
        ref = ray.put(self._table)
        self._table = None
        return ref
