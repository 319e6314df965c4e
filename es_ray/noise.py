"""Moved: the noise table is `es_ray.optimizers.noise` since es_ray 0.2 (import it as
`from es_ray.optimizers import NoiseTable, make_table, Perturbation`). This alias keeps old
code working, with a DeprecationWarning; it will be removed in es_ray 0.3."""

import warnings

from es_ray.optimizers.noise import NoiseTable, Perturbation, make_table  # noqa: F401

warnings.warn(
    "es_ray.noise moved to es_ray.optimizers.noise (from es_ray.optimizers import NoiseTable, make_table)",
    DeprecationWarning,
    stacklevel=2,
)
