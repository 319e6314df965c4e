"""An es_ray plug-in package, outside es_ray: the Cross-Entropy Method (cem.py), a small torch
network (policy.py), a gymnasium environment (envs.py) and a black-box objective (objective.py).
Installed, its entry points (pyproject.toml) make `cem`, `tiny_mlp` and `shifted_rastrigin`
names that any es_ray config can use; on a path, `package.module:Attribute` works the same."""
