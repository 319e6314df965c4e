"""Waiting for the object store to free a θ before the next is put (es_ray.runtime.store_free):
an object whose last reference went is seen freed within the bound; one still referenced, by
this process or by an actor that maps it, is seen held until the bound, which the wait then
returns at; small objects, and a store that cannot be read, are never waited for."""

import time

import numpy as np
import pytest

from es_ray.runtime.store_free import MIN_BYTES, StoreGauge, inert

BIG = np.ones(4 * MIN_BYTES // 4, dtype=np.float32)  # 4 × the size worth waiting for


def test_an_object_let_go_of_is_seen_freed(ray_local):
    store = StoreGauge()
    ref = ray_local.put(BIG)
    gone = store.release(ref, BIG.nbytes)
    assert gone.held()
    del ref
    assert gone.wait(bound_s=10.0)
    assert not gone.held()


def test_an_object_still_referenced_is_waited_for_until_the_bound(ray_local):
    store = StoreGauge()
    ref = ray_local.put(BIG)
    gone = store.release(ref, BIG.nbytes)
    t0 = time.monotonic()
    assert not gone.wait(bound_s=0.5)
    assert time.monotonic() - t0 >= 0.5
    np.testing.assert_array_equal(ray_local.get(ref), BIG)  # watching it kept it whole
    del ref
    assert gone.wait(bound_s=10.0)


def test_a_borrowed_copy_keeps_it_held(ray_local):
    """A worker that still maps θ_t (a borrower) keeps it in the store: the wait sees that."""

    @ray_local.remote(num_cpus=0)
    class Holder:
        def keep(self, refs):
            import ray

            self.kept = ray.get(refs[0])  # a zero-copy view of the stored array
            return True

        def drop(self):
            self.kept = None
            return True

    holder = Holder.remote()
    store = StoreGauge()
    ref = ray_local.put(BIG)
    ray_local.get(holder.keep.remote([ref]))
    gone = store.release(ref, BIG.nbytes)
    del ref
    assert not gone.wait(bound_s=1.5)
    ray_local.get(holder.drop.remote())
    assert gone.wait(bound_s=10.0)
    ray_local.kill(holder)


@pytest.mark.unit
def test_small_objects_nothing_and_an_unreadable_store_are_not_waited_for():
    store = StoreGauge()
    assert store.release(None, 10**9).wait(bound_s=0.0)
    assert not inert().held()

    class NotARef:
        pass

    assert store.release(NotARef(), 10**9).gauge is None
    store._readable = False  # Ray's internals moved: the gauge reads nothing, and nothing waits
    assert store.used() is None
    assert inert().wait(bound_s=0.0)
