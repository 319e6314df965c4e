"""Environments: gymnasium ids pass through; ALE ids get an Atari pipeline, chosen by
`env.preprocessing`: `paper` (the published code's wrappers, `paper_atari`) or `gymnasium`
(gymnasium's AtariPreprocessing, below)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from .config import ConfigError, EnvConfig
from .paper_atari import FastPaperStep, make_paper_env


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
    """Frames of the episode `env` just played in `steps` agent steps. The paper pipeline asks
    the emulator (every frame since its reset: the no-ops and the FIRE steps count too);
    the gymnasium pipeline counts agent steps × frame skip, as before; other envs, steps."""
    if is_atari(cfg.id) and cfg.preprocessing == "paper":
        return int(env.unwrapped.ale.getEpisodeFrameNumber())
    return steps * frames_per_step(cfg)


def make_env(cfg: EnvConfig, render_mode: str | None = None) -> gym.Env:
    """A `gymnasium.Env` for `cfg.id`, capped at `cfg.max_episode_steps` agent steps."""
    _register(cfg.id)
    if not is_atari(cfg.id):
        return gym.make(cfg.id, max_episode_steps=cfg.max_episode_steps, render_mode=render_mode)
    if cfg.preprocessing == "paper":
        return make_paper_env(
            cfg.id, frames_per_step(cfg), cfg.noop_max, cfg.max_episode_steps, cfg.sticky_actions, render_mode
        )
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
        frame_skip=frames_per_step(cfg),
        screen_size=84,
        terminal_on_life_loss=False,
        grayscale_obs=True,
        scale_obs=False,
    )
    env = gym.wrappers.FrameStackObservation(env, 4)
    return gym.wrappers.TimeLimit(env, max_episode_steps=cfg.max_episode_steps)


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


def make_fast_env(cfg: EnvConfig, fast: bool = True) -> gym.Env:
    """`make_env`, with the faster Atari step when `fast` (what workers play with)."""
    env = make_env(cfg)
    if not (fast and is_atari(cfg.id)):
        return env
    if cfg.preprocessing == "paper":
        return FastPaperStep(env, frames_per_step(cfg), cfg.noop_max, cfg.max_episode_steps)
    return FastAtariStep(env)
