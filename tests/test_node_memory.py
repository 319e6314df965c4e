"""The node-memory figure: every process of the run by its USS, the store's shared pages once."""

import mmap
import os
import subprocess
import sys
import tempfile
import time

import pytest

from es_ray.bench.node_memory import MIB, NodeMemory, ideal_thetas

CHILD = """
import mmap, os, sys, time
fd = os.open(sys.argv[1], os.O_RDWR)
shared = mmap.mmap(fd, 0)                    # the parent's file: its pages are the store's
private = bytearray(48 * 2**20)              # 48 MiB of its own
for i in range(0, len(private), 4096):
    private[i] = 1
print("ready", flush=True)
time.sleep(30)
"""


def test_a_shared_page_counts_once_and_another_s_file_not_at_all():
    fd, path = tempfile.mkstemp(dir="/dev/shm")
    other_fd, other = tempfile.mkstemp(dir="/dev/shm")  # on /dev/shm, mapped by no process of the run
    child = None
    try:
        os.ftruncate(fd, 128 * MIB)
        os.write(other_fd, b"x" * 32 * MIB)
        shared = mmap.mmap(fd, 128 * MIB)
        for i in range(0, 64 * MIB, 4096):  # half the file written: only that half is allocated
            shared[i] = 1
        child = subprocess.Popen([sys.executable, "-c", CHILD, path], stdout=subprocess.PIPE, text=True)
        assert child.stdout.readline().strip() == "ready"
        now = NodeMemory().sample()
        assert now.store == 64 * MIB  # mapped by both processes, counted once, in the store
        assert 48 * MIB <= now.uss[child.pid] < 64 * MIB  # its own pages, none of the file's
        assert now.roles[os.getpid()] != "gone"
        with NodeMemory(every_s=0.01) as sampler:
            time.sleep(0.3)
        assert sampler.samples >= 2 and sampler.peak_bytes >= now.store + now.uss[child.pid]
        assert sampler.by_role()["object store"] == 64 * MIB
        shared.close()
    finally:
        if child is not None:
            child.kill()
            child.wait()
        for f, p in ((fd, path), (other_fd, other)):
            os.close(f)
            os.unlink(p)


@pytest.mark.unit
def test_the_ideal_counts_driver_store_search_state_workers_and_dispatchers():
    assert ideal_thetas(1) == 3  # the driver's θ, θ_t in the store, one candidate buffer
    assert ideal_thetas(2, search_state=2.0) == 6  # Adam's two moments
    assert ideal_thetas(2, node_dispatchers=1) == 5  # θ on the node: the dispatcher's θ
