"""Letting go of a mapped object-store buffer's pages once a task is done with them.

A worker maps each generation's search state (θ_t) from the node's object store, zero-copy.
Dropping the reference does not unmap it: the store's arena stays mapped in the worker, and
every page of it that the worker ever read stays in its page tables. The store puts the next
generation's θ_t elsewhere in the arena, so a worker came to hold the pages of two θ_t's and
more, each counted in its PSS (and RSS) though it reads only one. `release` drops this
process's page-table entries of an array's whole pages with madvise(MADV_DONTNEED): on a
shared mapping that touches nothing but this process's view (the store keeps the bytes; a
later read maps them again). On private memory MADV_DONTNEED would discard the data, so only
arrays lying wholly in a shared mapping (/proc/self/maps: 's') are released.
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


def release(value) -> int:
    """Drop this process's mapping of the whole pages of each large array in `value` that lies
    in a shared mapping; the bytes released."""
    arrays = [a for a in arrays_of(value) if a.nbytes >= MIN_BYTES and not a.flags.owndata]
    if not arrays:
        return 0
    ranges = shared_ranges()
    libc = ctypes.CDLL(None, use_errno=True)
    page, released = mmap.PAGESIZE, 0
    for a in arrays:
        start = a.__array_interface__["data"][0]
        end = start + a.nbytes
        if not any(lo <= start and end <= hi for lo, hi in ranges):
            continue  # private memory (or a mapping that does not hold it whole): never
        lo, hi = -(-start // page) * page, end // page * page  # the pages wholly inside it
        if hi > lo and libc.madvise(ctypes.c_void_p(lo), ctypes.c_size_t(hi - lo), MADV_DONTNEED) == 0:
            released += hi - lo
    return released
