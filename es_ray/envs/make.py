"""Environments: gymnasium ids pass through (MuJoCo ones included, from the `mujoco` package);
ALE ids get an Atari pipeline, chosen by `env.preprocessing`: `paper` (the published code's
wrappers, `paper_atari`) or `gymnasium` (gymnasium's AtariPreprocessing, `gymnasium_atari`)."""

from __future__ import annotations

import importlib
import warnings

import gymnasium as gym

from es_ray.config import EnvConfig
from es_ray.errors import ConfigError
from es_ray.extras import require
from es_ray.registry import ATARI_PIPELINES


def is_atari(env_id: str) -> bool:
    return env_id.startswith("ALE/")


def _register_ale(env_id: str) -> None:
    require("atari", "env.id", repr(env_id))
    import ale_py  # the ROMs ship inside ale-py

    ale_py.ALEInterface.setLoggerMode(ale_py.LoggerMode.Error)  # no banner from every worker
    gym.register_envs(ale_py)


# gymnasium's own MuJoCo model files use an attribute that MuJoCo 3.3+ deprecates; MuJoCo
# prints that to stderr and appends it to MUJOCO_LOG.TXT in the working directory, from every
# worker. Other MuJoCo warnings go on as Python warnings.
_MUJOCO_MODEL_DEPRECATION = "compiler attribute 'settotalmass' is deprecated"


def _mujoco_warning(message: str) -> None:
    if _MUJOCO_MODEL_DEPRECATION not in message:
        warnings.warn(f"MuJoCo: {message}", RuntimeWarning, stacklevel=2)


def _quiet_mujoco(env_id: str) -> None:
    entry = getattr(gym.envs.registry.get(env_id), "entry_point", "")
    if isinstance(entry, str) and entry.startswith("gymnasium.envs.mujoco"):
        require("mujoco", "env.id", repr(env_id))
        import mujoco

        mujoco.set_mju_user_warning(_mujoco_warning)


def _register(env_id: str) -> None:
    if is_atari(env_id):
        _register_ale(env_id)
    elif env_id in gym.envs.registry:
        _quiet_mujoco(env_id)
    elif env_id.startswith("es_ray/"):
        from es_ray.envs import testing as testing_envs

        testing_envs.register()


def _import(module: str, key: str) -> object:
    try:
        return importlib.import_module(module)
    except Exception as exc:  # an ImportError, or whatever the module's own import raised
        raise ConfigError(key, f"cannot import {module!r}: {type(exc).__name__}: {exc}", _IMPORTABLE) from None


_IMPORTABLE = "a module importable where the run's processes run"


def _prepare(cfg: EnvConfig) -> None:
    """Import what the config names before an env is made: `env.imports` (they register ids)
    and the module of a `module:EnvName-v0` id (gymnasium's own form)."""
    for module in cfg.imports:
        _import(module, "env.imports")
    if cfg.make is None and ":" in cfg.id:
        _import(cfg.id.split(":", 1)[0], "env.id")
    _register(cfg.id.split(":", 1)[-1] if cfg.make is None else cfg.id)


def _maker(cfg: EnvConfig):
    """The `env.make` callable."""
    module, _, name = cfg.make.partition(":")
    if not (module and name):
        raise ConfigError("env.make", f"{cfg.make!r} is not package.module:function", "package.module:function")
    made = getattr(_import(module, "env.make"), name, None)
    if not callable(made):
        raise ConfigError("env.make", f"module {module!r} has no callable {name!r}", "package.module:function")
    return made


def check_env(cfg: EnvConfig) -> None:
    """What the config names can be made (before Ray starts): its modules import, `env.make`
    is a callable, or `env.id` is a registered gymnasium id."""
    _prepare(cfg)
    if cfg.make is not None:
        _maker(cfg)
        return
    env_id = cfg.id.split(":", 1)[-1]
    if env_id not in gym.envs.registry:
        raise ConfigError(
            "env.id",
            f"unknown environment {cfg.id!r}",
            "a registered gymnasium id, e.g. CartPole-v1, ALE/Pong-v5, package.module:MyEnv-v0, or env.imports "
            "naming the module that registers it, or env.make",
        )


def paper_frame_skip(env_id: str) -> int:
    """4, or 3 for SpaceInvaders (whose laser blinks with period 4 and vanishes at skip 4)."""
    return 3 if "SpaceInvaders" in env_id else 4


def frames_per_step(cfg: EnvConfig) -> int:
    if not is_atari(cfg.id):
        return 1
    return cfg.frame_skip or paper_frame_skip(cfg.id)


def episode_frames(cfg: EnvConfig, env: gym.Env, steps: int) -> int:
    """Frames of the episode `env` just played in `steps` agent steps, as its Atari pipeline
    counts them (the paper pipeline asks the emulator, so its no-ops and FIRE steps count; the
    gymnasium pipeline counts agent steps × frame skip); other envs, agent steps."""
    if not is_atari(cfg.id):
        return steps
    return ATARI_PIPELINES.get(cfg.preprocessing).episode_frames(env, steps, frames_per_step(cfg))


def make_env(cfg: EnvConfig, render_mode: str | None = None) -> gym.Env:
    """A `gymnasium.Env` for `cfg.id`, capped at `cfg.max_episode_steps` agent steps; for ALE ids
    the pipeline that `cfg.preprocessing` names (es_ray.registry.ATARI_PIPELINES)."""
    _prepare(cfg)
    if cfg.make is not None:
        env = _maker(cfg)(**cfg.kwargs)
        if not isinstance(env, gym.Env):
            raise ConfigError("env.make", f"{cfg.make} returned {type(env).__name__}", "a gymnasium.Env")
        if render_mode is not None and env.render_mode != render_mode:
            raise ConfigError("env.make", f"{cfg.make} made render_mode {env.render_mode!r}", f"{render_mode!r}")
        return gym.wrappers.TimeLimit(env, max_episode_steps=cfg.max_episode_steps)
    if not is_atari(cfg.id):
        # render_mode only when asked: an env of a user's may not take the keyword at all
        rendering = {} if render_mode is None else {"render_mode": render_mode}
        return gym.make(cfg.id, max_episode_steps=cfg.max_episode_steps, **rendering, **cfg.kwargs)
    return ATARI_PIPELINES.get(cfg.preprocessing).make(cfg, frames_per_step(cfg), render_mode)


def make_fast_env(cfg: EnvConfig, fast: bool = True) -> gym.Env:
    """`make_env`, with its Atari pipeline's faster step when `fast` (what workers play with)."""
    env = make_env(cfg)
    if not (fast and is_atari(cfg.id)):
        return env
    return ATARI_PIPELINES.get(cfg.preprocessing).make_fast(env, cfg, frames_per_step(cfg))
