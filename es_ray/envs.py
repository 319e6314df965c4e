"""Environments: gymnasium ids pass through (MuJoCo ones included, from the `mujoco` package);
ALE ids get an Atari pipeline, chosen by `env.preprocessing`: `paper` (the published code's
wrappers, `paper_atari`) or `gymnasium` (gymnasium's AtariPreprocessing, below)."""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING

import gymnasium as gym
import numpy as np

from .errors import ConfigError
from .registry import ATARI_PIPELINES

if TYPE_CHECKING:  # the config schema is only a type here: config imports this module to check ids
    from .config import EnvConfig


def is_atari(env_id: str) -> bool:
    return env_id.startswith("ALE/")


def _register_ale() -> None:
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
        import mujoco

        mujoco.set_mju_user_warning(_mujoco_warning)


def _register(env_id: str) -> None:
    if is_atari(env_id):
        _register_ale()
    elif env_id in gym.envs.registry:
        _quiet_mujoco(env_id)
    elif env_id.startswith("es_ray/"):
        from . import testing_envs

        testing_envs.register()


def check_env_id(env_id: str) -> None:
    _register(env_id)
    if env_id not in gym.envs.registry:
        raise ConfigError(
            "env.id",
            f"unknown environment {env_id!r}",
            "a registered gymnasium id, e.g. CartPole-v1, Acrobot-v1, ALE/Pong-v5",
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
    _register(cfg.id)
    if not is_atari(cfg.id):
        return gym.make(cfg.id, max_episode_steps=cfg.max_episode_steps, render_mode=render_mode)
    return ATARI_PIPELINES.get(cfg.preprocessing).make(cfg, frames_per_step(cfg), render_mode)


def make_fast_env(cfg: EnvConfig, fast: bool = True) -> gym.Env:
    """`make_env`, with its Atari pipeline's faster step when `fast` (what workers play with)."""
    env = make_env(cfg)
    if not (fast and is_atari(cfg.id)):
        return env
    return ATARI_PIPELINES.get(cfg.preprocessing).make_fast(env, cfg, frames_per_step(cfg))


class GymnasiumPipeline:
    """`env.preprocessing: gymnasium`: gymnasium's AtariPreprocessing and a 4-frame stack."""

    @staticmethod
    def make(cfg: EnvConfig, skip: int, render_mode: str | None) -> gym.Env:
        # Emulator frames one at a time: AtariPreprocessing does the skipping, the max over the
        # last two frames, grayscale and resize; an episode spans all lives (no life-loss terminal).
        env = gym.make(
            cfg.id,
            frameskip=1,
            repeat_action_probability=cfg.sticky_actions,
            max_episode_steps=None,
            render_mode=render_mode,
        )
        env = gym.wrappers.AtariPreprocessing(
            env,
            noop_max=cfg.noop_max,
            frame_skip=skip,
            screen_size=84,
            terminal_on_life_loss=False,
            grayscale_obs=True,
            scale_obs=False,
        )
        env = gym.wrappers.FrameStackObservation(env, 4)
        return gym.wrappers.TimeLimit(env, max_episode_steps=cfg.max_episode_steps)

    @staticmethod
    def make_fast(env: gym.Env, cfg: EnvConfig, skip: int) -> gym.Env:
        return FastAtariStep(env)

    @staticmethod
    def episode_frames(env: gym.Env, steps: int, skip: int) -> int:
        return steps * skip


class FastAtariStep(gym.Wrapper):
    """For `preprocessing: gymnasium`: the same observations, rewards and flags as `make_env`'s
    Atari stack, with less work per step. `reset` (seeding, random no-ops) goes through the
    gymnasium wrappers unchanged, while `step` drives the emulator directly: gymnasium's
    AtariEnv copies a full RGB screen on every emulator frame, of which AtariPreprocessing
    keeps two grayscale ones. The frame skip, the two-frame max and the resize reuse
    AtariPreprocessing's own buffers and `_get_obs`, so the output is the library's. The
    observation returned is an internal buffer, valid until the next call (copy it to keep
    it). Tests keep it equal to the stack.
    """

    def __init__(self, env: gym.Env):
        super().__init__(env)
        pre = env
        while not isinstance(pre, gym.wrappers.AtariPreprocessing):
            pre = pre.env
        self.pre, self.ale = pre, env.unwrapped.ale
        self.action_set = env.unwrapped._action_set
        self.skip = pre.frame_skip
        self.max_steps = env._max_episode_steps if isinstance(env, gym.wrappers.TimeLimit) else None
        self.stack = np.zeros(env.observation_space.shape, dtype=np.uint8)
        self.t = 0

    def reset(self, *, seed: int | None = None, options=None):
        # Through the wrappers: AtariEnv reloads the ROM to seed the emulator (≈0.1 s, ~90 % of it
        # ALE building colour-averaging tables it never reads here; README). Skipping
        # the reload was measured equal on five games but not on BeamRider, and restoring a state
        # cloned after one reload equal on seven but not on Qbert, so the reload stays.
        obs, info = self.env.reset(seed=seed, options=options)
        self.stack[:] = obs
        self.t = 0
        return self.stack, info

    def step(self, action):
        ale, pre, skip = self.ale, self.pre, self.skip
        ale_action = self.action_set[action]
        reward, terminated, truncated = 0.0, False, False
        for t in range(skip):
            reward += ale.act(ale_action, 1.0)
            terminated = ale.game_over(with_truncation=False)
            truncated = ale.game_truncated()
            pre.game_over = terminated
            if terminated or truncated:
                break
            if t == skip - 2:
                ale.getScreenGrayscale(pre.obs_buffer[1])
            elif t == skip - 1:
                ale.getScreenGrayscale(pre.obs_buffer[0])
        self.stack[:-1] = self.stack[1:]
        self.stack[-1] = pre._get_obs()
        self.t += 1
        if self.max_steps is not None and self.t >= self.max_steps:
            truncated = True
        return self.stack, reward, terminated, truncated, {}
