"""Environments: gymnasium ids pass through; ALE ids get the paper's Atari pipeline."""
from __future__ import annotations

import gymnasium as gym

from .config import ConfigError, EnvConfig


def is_atari(env_id: str) -> bool:
    return env_id.startswith("ALE/")


def _register_ale() -> None:
    import ale_py  # the ROMs ship inside ale-py

    ale_py.ALEInterface.setLoggerMode(ale_py.LoggerMode.Error)  # no banner from every worker
    gym.register_envs(ale_py)


def _register(env_id: str) -> None:
    if is_atari(env_id):
        _register_ale()
    elif env_id.startswith("es_ray/"):
        from . import testing_envs

        testing_envs.register()


def check_env_id(env_id: str) -> None:
    _register(env_id)
    if env_id not in gym.envs.registry:
        raise ConfigError("env.id", f"unknown environment {env_id!r}",
                          "a registered gymnasium id, e.g. CartPole-v1, Acrobot-v1, ALE/Pong-v5")


def paper_frame_skip(env_id: str) -> int:
    """4, or 3 for SpaceInvaders (whose laser blinks with period 4 and vanishes at skip 4)."""
    return 3 if "SpaceInvaders" in env_id else 4


def frames_per_step(cfg: EnvConfig) -> int:
    if not is_atari(cfg.id):
        return 1
    return cfg.frame_skip or paper_frame_skip(cfg.id)


def make_env(cfg: EnvConfig, render_mode: str | None = None) -> gym.Env:
    """A `gymnasium.Env` for `cfg.id`, capped at `cfg.max_episode_steps` agent steps."""
    _register(cfg.id)
    if not is_atari(cfg.id):
        return gym.make(cfg.id, max_episode_steps=cfg.max_episode_steps, render_mode=render_mode)
    # Emulator frames one at a time: AtariPreprocessing does the skipping, the max over the
    # last two frames, grayscale and resize; an episode spans all lives (no life-loss terminal).
    env = gym.make(cfg.id, frameskip=1, repeat_action_probability=cfg.sticky_actions,
                   max_episode_steps=None, render_mode=render_mode)
    env = gym.wrappers.AtariPreprocessing(env, noop_max=cfg.noop_max, frame_skip=frames_per_step(cfg),
                                          screen_size=84, terminal_on_life_loss=False,
                                          grayscale_obs=True, scale_obs=False)
    env = gym.wrappers.FrameStackObservation(env, 4)
    return gym.wrappers.TimeLimit(env, max_episode_steps=cfg.max_episode_steps)
