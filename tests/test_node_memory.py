"""The node-memory figure: every process of the run by its USS, the store's shared pages once."""

import mmap
import os
import signal
import subprocess
import sys
import tempfile
import time

import pytest

from es_ray.bench.node_memory import MIB, NodeMemory, ideal_thetas

CHILD = """
import mmap, os, subprocess, sys, time
fd = os.open(sys.argv[1], os.O_RDWR)
shared = mmap.mmap(fd, 0)                    # the test's file: its pages are the store's
for i in range(0, 64 * 2**20, 4096):         # its written half read: mapped here too
    shared[i]
private = bytearray(48 * 2**20)              # 48 MiB of its own
for i in range(0, len(private), 4096):
    private[i] = 1
if len(sys.argv) > 2:                        # and a child of its own that maps the file as well
    child = subprocess.Popen([sys.executable, "-c", sys.argv[2], sys.argv[1]], stdout=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "ready"
    print(child.pid, flush=True)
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
        # the run: a process and its child, both mapping the file (this test process, whose
        # descendants may hold a Ray of the suite's, is not the run's root)
        child = subprocess.Popen(
            [sys.executable, "-c", CHILD, path, CHILD], stdout=subprocess.PIPE, text=True, start_new_session=True
        )
        grandchild = int(child.stdout.readline())
        assert child.stdout.readline().strip() == "ready"
        now = NodeMemory(root=child.pid).sample()
        assert set(now.uss) == {child.pid, grandchild}
        assert now.store == 64 * MIB  # mapped by both processes, counted once, in the store
        for pid in (child.pid, grandchild):
            assert 48 * MIB <= now.uss[pid] < 64 * MIB  # its own pages, none of the file's
        with NodeMemory(root=child.pid, every_s=0.01) as sampler:
            time.sleep(0.3)
        assert sampler.samples >= 2 and sampler.peak_bytes >= now.store + 96 * MIB
        assert sampler.by_role()["object store"] == 64 * MIB
        shared.close()
    finally:
        if child is not None:
            os.killpg(child.pid, signal.SIGKILL)  # with its child
            child.wait()
        for f, p in ((fd, path), (other_fd, other)):
            os.close(f)
            os.unlink(p)


@pytest.mark.unit
def test_the_ideal_counts_driver_store_search_state_workers_and_dispatchers():
    assert ideal_thetas(1) == 3  # the driver's θ, θ_t in the store, one candidate buffer
    assert ideal_thetas(2, search_state=2.0) == 6  # Adam's two moments
    assert ideal_thetas(2, node_dispatchers=1) == 5  # θ on the node: the dispatcher's θ


@pytest.mark.slow
@pytest.mark.parametrize("theta", ["driver", "node"])
def test_the_store_holds_one_theta_t_from_the_second_generation_on(no_ray, tmp_path, theta):
    """Ray frees an object some time after its last reference goes (0.7 s after the owner's,
    measured): a θ put in that time found the last one still there, and the store's file kept
    both, θ_t beside θ_{t+1} (in about one run in three with θ on the driver) and, with θ on the
    node, θ₀ beside the driver's search state from start-up. Each put of a θ now waits (bounded)
    for the last one's room (es_ray.runtime.store_free): the blocks read at the end of every
    generation hold one θ, from the first."""
    stores = _store_per_generation(tmp_path / "run", theta)
    assert len(stores) >= 4  # the rows of the generations that do not stop the run
    assert max(stores) <= 1.1, f"the store held more than one θ: {stores}"


THETA_DIM = 20_000_000


def _store_per_generation(out, theta: str) -> list[float]:
    """A 5-generation sphere run's object-store blocks after each generation, in θ's."""
    import ray

    from es_ray.api import train

    dim = THETA_DIM
    sampler = NodeMemory()
    stores: list[int] = []
    sets = {
        "seed": 0,
        "objective.function": "sphere",
        "objective.dim": dim,
        "objective.theta0": 0.5,
        "optimizer.name": "canonical",
        "optimizer.lam": 4,
        "optimizer.mu": 2,
        "optimizer.sigma": 0.01,
        "noise.source": "counter",
        "workers.num": 1,
        "workers.theta": theta,
        "workers.dispatch": "direct" if theta == "driver" else "per_node",
        "eval.episodes": 0,
        "checkpoint.every": None,
        "stop.generations": 5,
        "stop.eval_return": None,
        "stop.time_s": None,
    }
    try:
        train(
            config=None,
            out=out,
            overrides=sets,
            echo=lambda *_: None,
            callbacks=[lambda row: stores.append(sampler.sample().store)],
        )
    finally:
        ray.shutdown()
    return [s / (dim * 4) for s in stores]
