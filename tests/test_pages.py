"""es_ray.runtime.pages: a task's mapped search state lets go of its pages, never of the data,
and private memory is never touched."""

import mmap
from dataclasses import dataclass

import numpy as np
import pytest

from es_ray.runtime.pages import release


def rss_kib() -> int:
    with open("/proc/self/smaps_rollup") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("Rss:"))


@dataclass(frozen=True)
class Search:
    mean: np.ndarray
    sigma: float


@pytest.mark.unit
def test_a_shared_mapping_loses_its_pages_and_keeps_its_bytes():
    n = 16 << 20  # 64 MiB of float32, as a mapped θ_t
    store = mmap.mmap(-1, n * 4, flags=mmap.MAP_SHARED)  # shared memory, as the object store's arena
    theta = np.frombuffer(store, dtype=np.float32)
    theta[:] = np.arange(n, dtype=np.float32)
    before = rss_kib()
    released = release(Search(theta[1:], 0.1))  # an unaligned view: only its whole pages go
    after = rss_kib()
    assert released >= (n * 4 - 2 * mmap.PAGESIZE) and before - after > 60 * 1024, (before, after, released)
    assert theta[12345] == 12345 and np.array_equal(theta[:1000], np.arange(1000, dtype=np.float32))
    del theta
    store.close()


@pytest.mark.unit
def test_private_memory_is_never_released():
    private = np.arange(16 << 20, dtype=np.float32)
    view = private[3:]  # owns no data, but lies in private memory: MADV_DONTNEED would zero it
    assert release(Search(view, 0.1)) == 0
    assert view[12345] == 12348 and private.sum(dtype=np.float64) == float(np.arange(16 << 20, dtype=np.float64).sum())
