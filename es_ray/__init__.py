"""es_ray: Canonical and OpenAI Evolution Strategies on Ray, after Chrabaszcz, Loshchilov &
Hutter (IJCAI 2018), and the strategies that followed them.

The package is layered; a module imports only from its own layer or below (checked by
`lint-imports`, configured in pyproject.toml):

    run, evaluate, tune, compare, plot          the commands' python -m forms (python -m es_ray.run)
    commands                                    the es-ray command: train, evaluate, tune, compare, plot, bench
    bench                                       the benchmark (es-ray bench)
    api                                         the Python API: train, evaluate, load_policy
    cli                                         what the commands share: one-line errors
    runtime | analysis                          all Ray code | reading results
    runs                                        what a run leaves on disk, when it stops
    play                                        playing episodes, driver-worker messages
    policies                                    networks in one flat buffer, policy state
    envs | optimizers | objectives              environments | strategies, noise table | black boxes
    config                                      YAML into frozen dataclasses
    registry                                    every plug-in by name
    extras                                      the install's extras, and the line naming a missing one
    errors | seeding                            the error of bad input | random streams
"""

__version__ = "0.3.0"

__all__ = [
    "train",
    "evaluate",
    "load_policy",
    "Run",
    "TrainedPolicy",
    "KeptActors",
    "ConfigError",
    "CallbackError",
    "__version__",
]

_API = {
    "train": "es_ray.api",
    "evaluate": "es_ray.api",
    "load_policy": "es_ray.api",
    "Run": "es_ray.api",
    "TrainedPolicy": "es_ray.api",
    "KeptActors": "es_ray.runtime.kept",
    "ConfigError": "es_ray.errors",
    "CallbackError": "es_ray.runtime.launch",
}


def __getattr__(name: str):
    """The Python API, imported on first use (so that `import es_ray` does not import Ray and
    torch)."""
    import importlib

    if name in _API:
        return getattr(importlib.import_module(_API[name]), name)
    raise AttributeError(f"module 'es_ray' has no attribute {name!r}")
