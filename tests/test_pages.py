"""es_ray.play.pages: a task's mapped search state lets go of its pages, never of the data,
and private memory is never touched."""

import mmap
from dataclasses import dataclass

import numpy as np
import pytest

from es_ray.play.pages import release, release_mappings


def rss_kib() -> int:
    with open("/proc/self/smaps_rollup") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("Rss:"))


def resident_kib(array: np.ndarray) -> int:
    """The resident KiB of the mapping that holds `array`, in this process (/proc/self/smaps)."""
    start = array.__array_interface__["data"][0]
    inside = False
    with open("/proc/self/smaps") as f:
        for line in f:
            head = line.split()[0]
            if "-" in head and ":" not in head:
                lo, hi = (int(x, 16) for x in head.split("-"))
                inside = lo <= start < hi
            elif inside and head == "Rss:":
                return int(line.split()[1])
    raise AssertionError("no mapping holds the array")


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
def test_after_a_task_the_whole_arena_holding_theta_lets_go_of_its_pages():
    """The pages of other objects in the store's mapping (one this worker wrote, as worker 0
    returns θ₀) go with θ_t's; the bytes stay; an array in private memory releases nothing."""
    n = 8 << 20  # 32 MiB of float32 each: θ_t, and an object written earlier in the same arena
    store = mmap.mmap(-1, 2 * n * 4, flags=mmap.MAP_SHARED)
    arena = np.frombuffer(store, dtype=np.float32)
    theta, written = arena[:n], arena[n:]
    theta[:] = 1.5
    written[:] = np.arange(n, dtype=np.float32)
    assert resident_kib(theta) >= 64 * 1024
    assert release_mappings(Search(theta, 0.1)) == 1
    assert resident_kib(theta) == 0
    assert theta[n // 2] == 1.5 and written[12345] == 12345  # read back: the bytes are kept
    private = np.ones(n, dtype=np.float32)
    assert release_mappings(Search(private[1:], 0.1)) == 0 and private[1:].sum() == n - 1
    del arena, theta, written
    store.close()


@pytest.mark.unit
def test_private_memory_is_never_released():
    private = np.arange(16 << 20, dtype=np.float32)
    view = private[3:]  # owns no data, but lies in private memory: MADV_DONTNEED would zero it
    assert release(Search(view, 0.1)) == 0
    assert view[12345] == 12348 and private.sum(dtype=np.float64) == float(np.arange(16 << 20, dtype=np.float64).sum())


@pytest.mark.unit
@pytest.mark.parametrize("source", ["table", "counter", "lowrank"])
def test_a_candidate_written_block_by_block_is_the_same_bits_and_reads_all_of_theta(source):
    """With `read`, θ is added THETA_BLOCK entries at a time and each block is reported once
    read: the candidate is bit for bit the one written whole, and the blocks cover θ."""
    from es_ray.optimizers.counter_noise import CounterNoise
    from es_ray.optimizers.lowrank import LowRankLayout, LowRankNoise
    from es_ray.optimizers.noise import THETA_BLOCK, NoiseTable, Perturbation
    from es_ray.optimizers.search import IsotropicSearch

    shapes = [(3 * THETA_BLOCK // 2,), (40, 50), (7,)]
    d = sum(int(np.prod(s)) for s in shapes)
    table = np.random.default_rng(1).standard_normal(2 * d).astype(np.float32)
    noise = {
        "table": lambda: NoiseTable(table, d),
        "counter": lambda: CounterNoise(5, shapes),
        "lowrank": lambda: LowRankNoise(table, LowRankLayout(shapes, 2)),
    }[source]()
    search = IsotropicSearch(np.random.default_rng(2).standard_normal(d).astype(np.float32), 0.1)
    for p in (Perturbation(11, 1), Perturbation(11, -1), Perturbation(0, 0)):
        whole, blocks, seen = np.empty(d, np.float32), np.empty(d, np.float32), []
        search.write(noise, p, out=whole)
        search.write(noise, p, out=blocks, read=lambda lo, hi, seen=seen: seen.append((lo, hi)))
        assert whole.tobytes() == blocks.tobytes()
        covered = np.zeros(d, dtype=int)
        for lo, hi in seen:
            covered[lo:hi] += 1
            assert hi - lo <= THETA_BLOCK
        assert (covered == 1).all() and len(seen) >= 2


@pytest.mark.unit
def test_a_candidate_lets_go_of_the_shared_tables_slice_and_is_the_same_bits():
    """A worker reads another slice of the table for every candidate: once the candidate is
    written, the slice's pages are let go of (the table keeps its bytes)."""
    from es_ray.optimizers.noise import NoiseTable, Perturbation
    from es_ray.optimizers.search import IsotropicSearch
    from es_ray.play.pages import write_candidate

    d, n = 4 << 20, 12 << 20  # θ of 16 MiB, a table of 48 MiB in shared memory
    store = mmap.mmap(-1, n * 4, flags=mmap.MAP_SHARED)
    table = np.frombuffer(store, dtype=np.float32)
    table[:] = np.random.default_rng(0).standard_normal(n, dtype=np.float32)
    noise = NoiseTable(table, d)
    search = IsotropicSearch(np.random.default_rng(1).standard_normal(d).astype(np.float32), 0.1)  # private
    private = NoiseTable(np.array(table), d)  # the same table in private memory, for the expected bits
    out, expected = np.empty(d, np.float32), np.empty(d, np.float32)
    before = resident_kib(table)  # the whole table: it was just written
    for index in (0, d, 2 * d):  # three slices: the whole table read
        write_candidate(search, noise, Perturbation(index, -1), out)
        search.write(private, Perturbation(index, -1), out=expected)
        assert out.tobytes() == expected.tobytes()
    after = resident_kib(table)
    assert before >= 48 * 1024 and after <= 2 * mmap.PAGESIZE // 1024, (before, after)  # pages at the seams
    assert np.array_equal(table[d - 5 : d + 5], private.table[d - 5 : d + 5])  # and its bytes are kept
    write_candidate(search, noise, Perturbation(0, 0), out)  # θ itself reads no table
    assert out.tobytes() == search.mean.tobytes()
    del table, noise
    store.close()
