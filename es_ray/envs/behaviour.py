"""Behaviour characterisations: what an episode did, as a short float vector, for novelty search
(es_ray.optimizers.novelty). Workers compute one at the end of an episode from the function the
strategy names (es_ray.registry.BEHAVIOURS); it travels back with the episode's score.

Conti et al. (2018) characterise an Atari episode by the emulator's RAM at its end (128 bytes);
for other environments the final observation is the default. A function takes the environment
and the episode's last observation and returns a 1-D float32 array of a fixed length.
"""

from __future__ import annotations

import numpy as np

from es_ray.envs.make import is_atari


def final_ram(env, last_obs) -> np.ndarray:
    """The Atari emulator's 128 bytes of RAM at the end of the episode."""
    return np.asarray(env.unwrapped.ale.getRAM(), dtype=np.float32)


def final_observation(env, last_obs) -> np.ndarray:
    """The episode's last observation, flattened."""
    return np.asarray(last_obs, dtype=np.float32).ravel()


def check_behaviour(obj) -> None:
    """What a behaviour plug-in must be (es_ray.registry's validator): `f(env, last_obs)`."""
    if not callable(obj):
        raise TypeError(f"{obj!r} is not callable as behaviour(env, last_obs) -> a float32 vector")


def resolve(name: str, env_id: str) -> str:
    """`auto` is `ram` on ALE ids, `final_obs` elsewhere."""
    if name != "auto":
        return name
    return "ram" if is_atari(env_id) else "final_obs"
