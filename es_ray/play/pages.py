"""Letting go of a mapped object-store buffer's pages once a task (or a part of it) is done with them.

A worker maps each generation's search state (θ_t) from the node's object store, zero-copy.
Dropping the reference does not unmap it: the store's arena stays mapped in the worker, and
every page of it that the worker ever read stays in its page tables. The store puts the next
generation's θ_t elsewhere in the arena, so a worker came to hold the pages of two θ_t's and
more, each counted in its PSS (and RSS) though it reads only one. `release` drops this
process's page-table entries of an array's whole pages with madvise(MADV_DONTNEED): on a
shared mapping that touches nothing but this process's view (the store keeps the bytes; a
later read maps them again). On private memory MADV_DONTNEED would discard the data, so only
arrays lying wholly in a shared mapping (/proc/self/maps: 's') are released. After a task a
worker releases the whole mapping that holds θ_t (`release_mappings`): the arena, with the
pages of everything else it touched there, such as the θ₀ that training worker 0 returns.
"""

from __future__ import annotations

import ctypes
import dataclasses
import mmap

import numpy as np

MADV_DONTNEED = 4  # Linux
MIN_BYTES = 1 << 20  # smaller arrays are not worth a look at /proc/self/maps


def shared_ranges() -> list[tuple[int, int]]:
    """(start, end) of this process's shared mappings."""
    ranges = []
    try:
        with open("/proc/self/maps") as f:
            for line in f:
                span, perms = line.split(None, 2)[:2]
                if perms[3] == "s":
                    lo, hi = span.split("-")
                    ranges.append((int(lo, 16), int(hi, 16)))
    except OSError:  # not Linux: nothing is released
        return []
    return ranges


def arrays_of(value) -> list[np.ndarray]:
    """The numpy arrays in a search state: its fields, tuples, lists and dicts, recursively."""
    if isinstance(value, np.ndarray):
        return [value]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return [a for f in dataclasses.fields(value) for a in arrays_of(getattr(value, f.name))]
    if isinstance(value, (tuple, list)):
        return [a for v in value for a in arrays_of(v)]
    if isinstance(value, dict):
        return [a for v in value.values() for a in arrays_of(v)]
    return []


def _in_shared_mapping(a: np.ndarray, ranges) -> bool:
    start = a.__array_interface__["data"][0]
    return any(lo <= start and start + a.nbytes <= hi for lo, hi in ranges)


def _madvise_span(start: int, end: int, libc) -> int:
    """MADV_DONTNEED on the pages wholly inside [start, end); the bytes of them."""
    page = mmap.PAGESIZE
    lo, hi = -(-start // page) * page, end // page * page
    if hi > lo and libc.madvise(ctypes.c_void_p(lo), ctypes.c_size_t(hi - lo), MADV_DONTNEED) == 0:
        return hi - lo
    return 0


def _madvise(a: np.ndarray, libc) -> int:
    """MADV_DONTNEED on the pages wholly inside `a`; the bytes of them."""
    start = a.__array_interface__["data"][0]
    return _madvise_span(start, start + a.nbytes, libc)


def _mapped_views(value) -> list[np.ndarray]:
    """The large arrays in `value` that are views of memory they do not own (a mapped object)."""
    return [a for a in arrays_of(value) if a.nbytes >= MIN_BYTES and not a.flags.owndata]


class Releaser:
    """`release(lo, hi)` lets go of `array[lo:hi]`'s whole pages, for a reader that is done with
    them part by part (a candidate written a block at a time); a no-op unless `array` lies in a
    shared mapping."""

    def __init__(self, array: np.ndarray):
        self.array = array if _in_shared_mapping(array, shared_ranges()) else None
        self._libc = ctypes.CDLL(None, use_errno=True) if self.array is not None else None

    def __call__(self, lo: int, hi: int) -> None:
        if self.array is not None:
            _madvise(self.array[lo:hi], self._libc)


def release(value) -> int:
    """Drop this process's mapping of the whole pages of each large array in `value` that lies
    in a shared mapping; the bytes released."""
    arrays = _mapped_views(value)
    if not arrays:
        return 0
    ranges = shared_ranges()
    libc = ctypes.CDLL(None, use_errno=True)
    # private memory (or a mapping that does not hold the array whole): never
    return sum(_madvise(a, libc) for a in arrays if _in_shared_mapping(a, ranges))


def release_mappings(value) -> int:
    """Drop this process's page-table entries of every page of the shared mappings that hold
    `value`'s large arrays: the store's arena, so that the pages of whatever else this worker
    ever read or wrote there go too (the θ₀ it returned as worker 0, a table's slices, an
    earlier θ_t). Data-safe for any of them: on a shared mapping MADV_DONTNEED keeps the bytes,
    and a later read or write maps the page again. The number of mappings released."""
    arrays = _mapped_views(value)
    if not arrays:
        return 0
    ranges = shared_ranges()
    held = {(lo, hi) for a in arrays for lo, hi in ranges if _in_shared_mapping(a, [(lo, hi)])}
    libc = ctypes.CDLL(None, use_errno=True)
    return sum(_madvise_span(lo, hi, libc) > 0 for lo, hi in held)


def write_candidate(search, noise, perturbation, out: np.ndarray) -> np.ndarray:
    """`search.write` of the candidate into `out`; for an isotropic search (θ_t + σε), θ_t's
    pages let go of as they are read, so that the worker holds its candidate and one block of
    θ_t at a time, not both whole (the other searches write as before). The table's slice ε
    (a shared table's, in the node's store) is let go of once read, too: every candidate reads
    another d entries of the table, and without this a worker came to hold all of its pages."""
    from es_ray.optimizers.noise import NoiseTable
    from es_ray.optimizers.search import IsotropicSearch

    # a table's slice (not a low-rank table's: its slices are small) is read with θ_t, block by block
    table = type(noise) is NoiseTable and perturbation.sign != 0 and noise.dim * 4 >= MIN_BYTES
    if isinstance(search, IsotropicSearch) and search.mean.nbytes >= MIN_BYTES:  # a small θ: not worth a syscall
        theta_read = Releaser(search.mean)
        if not table:
            return search.write(noise, perturbation, out=out, read=theta_read)
        at, eps_read = perturbation.index, Releaser(noise.table)

        def read(lo: int, hi: int) -> None:
            theta_read(lo, hi)
            eps_read(at + lo, at + hi)

        return search.write(noise, perturbation, out=out, read=read)
    written = search.write(noise, perturbation, out=out)
    if table:
        release(noise.get(perturbation.index))
    return written
