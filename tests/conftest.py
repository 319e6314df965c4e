import pytest


@pytest.fixture(scope="module")
def ray_local():
    """A local Ray instance for one test module, shut down after it. 4 logical CPUs so that
    tests can run 3 training workers and an evaluation worker on a 2-core machine."""
    import ray

    ray.init(num_cpus=4, include_dashboard=False, logging_level="WARNING")
    yield ray
    ray.shutdown()
