"""es_ray: Canonical and OpenAI Evolution Strategies on Ray, after Chrabaszcz, Loshchilov &
Hutter (IJCAI 2018), and the strategies that followed them.

The package is layered; a module imports only from its own layer or below (checked by
`lint-imports`, configured in pyproject.toml):

    run, evaluate, tune, compare, plot, bench   the commands (python -m es_ray.<command>)
    cli                                         what the commands share: one-line errors
    runtime | analysis                          all Ray code | reading results
    runs                                        what a run leaves on disk, when it stops
    play                                        playing episodes, driver-worker messages
    policies                                    networks in one flat buffer, policy state
    envs | optimizers                           environments | strategies and the noise table
    config                                      YAML into frozen dataclasses
    registry                                    every plug-in by name
    errors | seeding                            the error of bad input | random streams
"""

__version__ = "0.2.0"
